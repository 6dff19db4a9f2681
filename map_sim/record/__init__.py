"""Recorders: sinks that turn finished episodes into files for playback."""
