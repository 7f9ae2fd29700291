"""Metrics (docs/metrics.md), time series and plots of recorded runs."""
