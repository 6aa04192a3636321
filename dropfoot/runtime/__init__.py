"""The device runtime (issue 14): hosts a controller FMU on the orthosis, behind a safety
supervisor that no controller can bypass (``docs/runtime.md``)."""

CLOCK_SCALES = (0.5, 1.0)
"""Device seconds per wall second a run may use (``--clock-scale``): not below 0.5, where a
25 ms period lasts 50 ms of wall time and the I/O board's 100 ms command timeout would be two
periods; not above 1, where the controller's 20 ms budget (wall time) would pass its period.
Below 1 the devices run slower than real time, as on a loaded machine."""
