"""map-sim: a benchmark harness for end-to-end driving planners, built around MAP."""

__version__ = "0.1.0"
