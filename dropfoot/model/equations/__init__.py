"""The model equations, each written once over an operations namespace ``ops``.

Modules: :mod:`~dropfoot.model.equations.smooth` (regularised sgn, sqrt, max),
:mod:`~dropfoot.model.equations.muscle` (recruitment, activation, fatigue, FES torque),
:mod:`~dropfoot.model.equations.pam` (PAM geometry, force, friction, moment arm),
:mod:`~dropfoot.model.equations.pneumatics` (valve flow, pressure dynamics) and
:mod:`~dropfoot.model.equations.ankle` (rigid body). :mod:`dropfoot.model.subsystems` assembles
them into state-space subsystems.
"""
