"""Corpus format, windows, synthetic world and source adapters (paper §IV-A)."""
