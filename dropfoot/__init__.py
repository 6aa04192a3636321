"""dropfoot: simulate, identify, tune and deploy the control of a hybrid FES + PAM ankle-foot
orthosis (Hodgins & Freeman).

The public API (:mod:`dropfoot.api`)::

    import dropfoot
    run = dropfoot.simulate(dropfoot.Scenario("hybrid", cycles=2))
    run.summary["J"]; run.cycles; run.timeseries; run.write("out/run")

``simulate``, ``evaluate``, ``optimize``, ``build_fmus``, ``validate_fmu``, ``clinic`` and
``identify`` (a patient's model from clinical tests), :class:`Scenario`,
:class:`Run`, and the parameter sets: :class:`ParameterSet`, ``load_parameter_set`` (a
built-in name or an ``.ssv`` file) and ``write_parameter_set``. They are loaded on first use,
so that the FMUs, which bundle only :mod:`dropfoot.model`, :mod:`dropfoot.control` and
:mod:`dropfoot.fmi`, never import the rest.

The layers, each importing only those below it (checked by import-linter in the tests):
``cli`` > ``studies`` | ``identification`` > ``sim`` > ``system`` | ``io`` > ``fmi`` >
``control`` > ``model``;
``cosim``, the co-simulation master, imports nothing from ``dropfoot``.
"""
from __future__ import annotations

from dropfoot._version import __version__

__all__ = ["__version__", "Scenario", "Run", "simulate", "evaluate", "optimize", "build_fmus",
           "validate_fmu", "ParameterSet", "load_parameter_set", "write_parameter_set",
           "identify", "clinic"]

_API = {"Run", "simulate", "evaluate", "optimize", "build_fmus", "validate_fmu", "ParameterSet",
        "load_parameter_set", "write_parameter_set", "identify", "clinic"}


def __getattr__(name: str) -> object:  # PEP 562: the API is imported on first use
    # (no typing import here: nothing may delay the CLI's entry point, see dropfoot.cli)
    if name == "Scenario":
        from dropfoot.system.scenario import Scenario

        return Scenario
    if name in _API:
        from dropfoot import api

        return getattr(api, name)
    raise AttributeError(f"module 'dropfoot' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
