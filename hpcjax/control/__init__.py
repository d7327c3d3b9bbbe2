"""The knee controller: the finite-state impedance controller (FS-IC) as pure functions."""
