"""The project version: the one place it is written (pyproject reads it, the FMU build stamps it)."""
__version__ = "0.1.0"
