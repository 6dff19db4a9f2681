"""Observation synthesis: sensor-like BEV, clean map masks, CAN-bus status."""
