"""Training utilities (checkpointing, ...)."""
