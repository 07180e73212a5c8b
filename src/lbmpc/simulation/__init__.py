"""Closed loops: the runner and trajectories (CSV, NPZ), plants, flight health checks,
step-response metrics."""
