"""Reports: JSON, CSV and figures that people and other tools read."""
