"""Scaling out: the trial axis over devices (and processes), and grid sweeps."""
