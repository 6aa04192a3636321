"""dropfoot: model, co-simulate and control a hybrid FES + PAM ankle-foot orthosis.

The model equations live once in :mod:`dropfoot.equations`; the FMUs under ``fmus/``, the
monolithic reference simulator (:mod:`dropfoot.reference`) and, later, the optimiser and the MPC
all evaluate those same functions.
"""
from dropfoot._version import __version__

__all__ = ["__version__"]
