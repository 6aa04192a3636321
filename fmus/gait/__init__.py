"""FMU scripts; see docs/interface.md."""
