"""Co-simulation of the plant FMUs: SSP system descriptions and a fixed-step fmpy master.

* :mod:`cosim.ssp` -- :class:`System`, :class:`Component`, :class:`Connection`; SSP 1.0
  ``.ssd`` writing and reading;
* :mod:`cosim.wiring` -- :func:`check`: every wiring problem, before anything is instantiated;
* :mod:`cosim.master` -- :class:`Master`: Jacobi / Gauss-Seidel, multi-rate, recording;
* :mod:`cosim.results` -- CSV with ``name [unit]`` headers;
* :mod:`cosim.plant` -- :func:`plant_system`: the plant FMUs wired per docs/interface.md;
* :mod:`cosim.orthosis` -- :func:`orthosis_system`: gait, any controller FMU and the plant;
* :mod:`cosim.errors` -- :class:`WiringError`, :class:`CosimError`;
* :mod:`cosim.contracts`, :mod:`cosim.controller_interface` -- the interface contract of each
  FMU role, checked on any FMU before it is plugged in;
* :mod:`cosim.ssp_archive` -- self-contained ``.ssp`` archives (the FMUs under ``resources/``);
* :mod:`cosim.libcosim` -- the same archive run in libcosim (optional ``libcosimpy``).

The master holds no physics: every equation lives in the FMUs.
"""
from cosim.errors import CosimError, WiringError
from cosim.master import ALGORITHMS, Master
from cosim.orthosis import controller_multiple, orthosis_system
from cosim.plant import plant_system
from cosim.results import read_csv, write_csv
from cosim.ssp import Component, Connection, Connector, System, read_ssd, write_ssd
from cosim.wiring import check

__all__ = ["ALGORITHMS", "Component", "Connection", "Connector", "CosimError", "Master",
           "System", "WiringError", "check", "controller_multiple", "orthosis_system", "plant_system", "read_csv", "read_ssd", "write_csv",
           "write_ssd"]
