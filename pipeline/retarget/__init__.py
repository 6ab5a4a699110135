"""walklib retarget."""
