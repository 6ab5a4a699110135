"""walklib follow."""
