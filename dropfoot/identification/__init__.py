"""Identification of a patient's model from clinical test data (Definition 1 of the paper).

* :mod:`~dropfoot.identification.data`: one CSV format per test and its strict reader.
* :mod:`~dropfoot.identification.fit`: generic bounded least squares with Jacobian confidence
  intervals, the moving-block bootstrap's pieces, the accuracy of eq. (22) and the
  fit/prediction split.
* :mod:`~dropfoot.identification.models`: the model side of each test, over the shared
  equations of :mod:`dropfoot.model.equations`.
* :mod:`~dropfoot.identification.procedure`: the tests fitted in the paper's order (tests 2-3
  until they settle), their confidence intervals (Jacobian or bootstrap), the closed-loop check
  of the identified set.
* :mod:`~dropfoot.identification.clinic`: a virtual clinic that runs the seven tests on a model.
* :mod:`~dropfoot.identification.report`: accuracy tables, confidence intervals, residual plots.

See ``docs/identification.md``.
"""
