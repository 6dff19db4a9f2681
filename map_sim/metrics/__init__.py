"""Metrics: a registry of pure functions over episode logs, and their aggregation."""
