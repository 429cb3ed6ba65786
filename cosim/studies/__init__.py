"""Running scenarios: one run end to end, the Dask pool of many runs, the thesis study, sweeps."""
