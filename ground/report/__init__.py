"""The ground's reports, in one place: what a run, a paper comparison or a set of runs writes.

- :mod:`ground.report.run`: a run's report (metrics.json with the metric definitions,
  timeseries.csv, summary.md, the papers' figures); every mode writes it.
- :mod:`ground.report.sil`: the SIL/HIL part added to it (link health, estimation, wheels,
  timing).
- :mod:`ground.report.papers`: ``groundsim report journal|seed``, ours beside the papers'
  numbers (table.json, table.md); :mod:`ground.report.seed` holds the seed paper's part.
- :mod:`ground.report.feedback`: ``python -m ground.report.feedback RUN_DIR ... --out DIR``,
  the HIL-b wheel-feedback methods side by side.
- :mod:`ground.report.plotting`: the one plotting module (label style, event marks, saving),
  used by every report here and by the identification and campaign summaries;
  :mod:`ground.report.run_events`: what happened when (the marks on the plots).

Nothing is imported here: each report loads matplotlib only when it draws.
"""
