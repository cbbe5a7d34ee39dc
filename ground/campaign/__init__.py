"""Monte Carlo campaigns: many runs of one scenario with drawn parameters (`groundsim campaign`).

spec: the SPEC file and run k's draws; runner: one run; engine: local pool / Dask;
store: the output folder; summary: summary.md and plots; bench: `groundsim bench campaign`.
"""
