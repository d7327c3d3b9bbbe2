"""The simulator: the walker model, prescribed hips, contact, integration and one evaluation."""
