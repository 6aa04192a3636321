"""Outputs: run folders, CSV/JSON writers, figures, progress reporting and generated docs."""
