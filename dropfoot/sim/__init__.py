"""Running the closed loop: the monolithic references, the co-simulation run, per-cycle metrics
(eqs. 20, 22, 23) and scoring a setting on either engine."""
