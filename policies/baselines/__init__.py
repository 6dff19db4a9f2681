"""Calibration baselines: a privileged expert and constant velocity."""
