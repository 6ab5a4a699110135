"""walklib capture."""
