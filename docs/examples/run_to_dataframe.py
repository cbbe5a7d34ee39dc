"""A run as a pandas DataFrame: journal case 1 in MIL for 900 s, θ̂ of the failed wheel beside
its truth, the λ crossing, and the error at the end.

    .venv/bin/python docs/examples/run_to_dataframe.py [OUT_DIR]

OUT_DIR (default: a temporary folder) receives the run's report as ``groundsim run`` writes it.
"""
import sys

import rwhil

out = sys.argv[1] if len(sys.argv) > 1 else None
run = rwhil.run_scenario("journal-case1", mode="mil", duration_s=900, out=out)

ts = run.timeseries                                  # one row per 0.1 s, indexed by time_s
wheel3 = ts[["theta_hat3", "phi3", "lambda_min"]]
print(wheel3.iloc[::1500].to_string(float_format=lambda v: f"{v:.4g}"))

t_lambda = run.metrics["lambda_cross_time_s"]
print(f"lambda_min(S_YY) reaches lambda_bar at {t_lambda:.1f} s; "
      f"theta_hat3 - phi3 at the end: {ts['theta_hat3'].iloc[-1] - ts['phi3'].iloc[-1]:.4f}")
# after the ICL switch θ̂₃ leaves 1 for the truth 0: the error shrinks from there on
after = ts.loc[t_lambda:, "theta_hat3"] - ts.loc[t_lambda:, "phi3"]
print(f"error at the switch {after.iloc[0]:.3f}, at the end {after.iloc[-1]:.3f}; report in {run.out}")
