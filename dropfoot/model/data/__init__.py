"""Data files shipped with the package (each with its provenance in its header)."""
