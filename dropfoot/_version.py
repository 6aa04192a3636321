"""The project version, written in this one place (pyproject reads it, the FMU build stamps it)."""
__version__ = "0.1.0"
