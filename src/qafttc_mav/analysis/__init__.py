"""Metrics (DESIGN section 4), time series and plots of recorded runs."""
