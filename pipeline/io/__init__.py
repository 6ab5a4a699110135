"""Readers of capture formats and the atomic, provenance-carrying artefact writers."""
