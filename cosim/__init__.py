"""Co-simulation of the plant FMUs: SSP system descriptions and a fixed-step fmpy master.

* :mod:`cosim.ssp` -- :class:`System`, :class:`Component`, :class:`Connection`; SSP 1.0
  ``.ssd`` writing and reading;
* :mod:`cosim.ssv` -- SSP 1.0 parameter values: ``ssv:ParameterSet`` inline and standalone
  ``.ssv`` files;
* :mod:`cosim.wiring` -- :func:`check`: every wiring problem, before anything is instantiated;
* :mod:`cosim.master` -- :class:`Master`: Jacobi / Gauss-Seidel, multi-rate, recording;
* :mod:`cosim.results` -- CSV with ``name [unit]`` headers;
* :mod:`cosim.errors` -- :class:`WiringError`, :class:`ParameterValuesError`,
  :class:`CosimError`;
* :mod:`cosim.interface` -- the variables of an FMU, read from its model description;
* :mod:`cosim.files` -- staged writes moved into place atomically;
* :mod:`cosim.ssp_archive` -- self-contained ``.ssp`` archives (the FMUs under ``resources/``);
* :mod:`cosim.libcosim` -- the same archive run in libcosim (optional ``libcosimpy``).

The master holds no physics (every equation lives in the FMUs) and imports nothing from
``dropfoot``: it runs any FMUs wired by any SSP description.
"""
from cosim.errors import CosimError, WiringError
from cosim.master import ALGORITHMS, Master
from cosim.results import read_csv, write_csv
from cosim.ssp import Component, Connection, Connector, System, read_ssd, write_ssd
from cosim.wiring import check

__all__ = ["ALGORITHMS", "Component", "Connection", "Connector", "CosimError", "Master",
           "System", "WiringError", "check", "read_csv", "read_ssd", "write_csv", "write_ssd"]
