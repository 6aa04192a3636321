"""The device runtime (issue 14): hosts a controller FMU on the orthosis, behind a safety
supervisor that no controller can bypass (``docs/runtime.md``)."""
