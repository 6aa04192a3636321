"""The orthosis as a wired system of FMUs: the scenario (with its parameter set, read from and
written to SSP ``.ssv`` files here), the plant and orthosis wiring (one connection list), the
interface contract of each FMU role, and the SSP export."""
