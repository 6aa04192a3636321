"""Model-predictive control of eq. (19): the optimal control problem over the shared plant
equations (:mod:`~dropfoot.control.mpc.ocp`), its real-time-iteration solver
(:mod:`~dropfoot.control.mpc.rti`), the extended Kalman filter that estimates the unmeasured
activation and fitness (:mod:`~dropfoot.control.mpc.estimator`) and the per-sample controller
that joins them (:mod:`~dropfoot.control.mpc.controller`), run by ``controller_mpc.fmu``.

Unlike the rest of :mod:`dropfoot.control` these modules need casadi (the prediction model is
the plant's casadi form); nothing outside this package imports them, so the other controller
FMUs still need numpy only. The interface spec (:mod:`~dropfoot.control.mpc.spec`) imports no
casadi.
"""
