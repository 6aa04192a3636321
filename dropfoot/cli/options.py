"""Options shared by several commands."""
from __future__ import annotations

import argparse

__all__ = ["add_orthosis_options"]


def add_orthosis_options(p: argparse.ArgumentParser) -> None:
    """``--controller``, ``--set`` and ``--fmu-dir``: the orthosis a command wires, as
    ``dropfoot simulate`` runs it (also ``dropfoot export-ssp``)."""
    p.add_argument("--controller", default="hybrid", metavar="NAME|PATH.fmu",
                   help="hybrid, fes, pam or none (our controllers, Table 3 gains), or the path "
                        "of any FMU with the controller interface (default: hybrid)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a parameter: component.parameter=value in SI units "
                        "(repeatable; 'dropfoot params' lists them)")
    p.add_argument("--fmu-dir", default="build/fmus", metavar="DIR",
                   help="folder of the FMUs, built there if missing or stale "
                        "(default: build/fmus)")

