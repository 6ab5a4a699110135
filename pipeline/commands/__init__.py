"""Thin click commands, one per stage: read inputs, load config, call library code, write outputs."""
