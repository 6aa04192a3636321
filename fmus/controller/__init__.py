"""Controller FMU scripts: hybrid, fes, pam, none; see docs/interface.md."""
