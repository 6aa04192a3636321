"""The orthosis as a wired system of FMUs: the plant and orthosis wiring (one connection list),
the interface contract of each FMU role, and the SSP export."""
