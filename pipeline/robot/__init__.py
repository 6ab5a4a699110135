"""walklib robot."""
