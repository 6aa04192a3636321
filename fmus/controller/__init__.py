"""Controller FMUs (hybrid, fes, pam, none) arrive with issue 3; see docs/interface.md."""
