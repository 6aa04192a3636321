"""FMI 2.0 support: the generic subsystem slave, its integrator, and the FMU builder."""
