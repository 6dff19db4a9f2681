"""Planners for map-sim. They depend on map_sim; map_sim reaches them only via entry points."""
