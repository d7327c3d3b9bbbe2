"""Gait features, the status and cost of each phase, and the safety bounds the learners reuse."""
