"""walklib human."""
