"""The model equations, each written once over an operations namespace ``ops``.

Modules: :mod:`~dropfoot.equations.smooth` (regularised sgn, sqrt, max),
:mod:`~dropfoot.equations.muscle` (recruitment, activation, fatigue, FES torque),
:mod:`~dropfoot.equations.pam` (PAM geometry, force, friction, moment arm),
:mod:`~dropfoot.equations.pneumatics` (valve flow, pressure dynamics) and
:mod:`~dropfoot.equations.ankle` (rigid body). :mod:`dropfoot.subsystems` assembles them into
state-space subsystems.
"""
