"""walklib: human walking motion capture -> a verified library of biped robot walking samples."""

__version__ = "0.1.0"
