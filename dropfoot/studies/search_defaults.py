"""Default settings of the studies' searches, in a module without heavy imports (the CLI shows
them in its help without loading pandas or scipy)."""
from __future__ import annotations

__all__ = ["STUDY_POPSIZE", "STUDY_MAXITER"]

STUDY_POPSIZE = 40
STUDY_MAXITER = 4
"""The optimiser's default search: differential evolution with a population of 40 per tuned
parameter (200 candidates per generation for the hybrid), 4 generations. Ten times the
population of the first study (4 x 4), affordable on the compiled engine with every candidate
scored over all the study's cycles (docs/results.md gives the wall times)."""
