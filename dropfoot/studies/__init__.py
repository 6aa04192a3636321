"""Studies over many runs: tuning and sweeps, the paper's study, the triggered experiment, virtual
cohorts, the controller gains files they read, and the executor that spreads them over processes
or a Dask cluster."""
