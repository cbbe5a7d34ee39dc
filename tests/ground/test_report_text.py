"""What the report says when a metric does not apply: the reason, never None or a dash."""
from ground.report import not_applicable, summary_markdown

BASE = {"theta_hat_final": [1.0, 1.0, 0.5, 1.0], "phi_final": [1.0, 1.0, 0.5, 1.0], "degraded_wheels": [3],
        "degraded_within_0p05_time_s": 900.0, "switch_times_s": [720.0], "peak_error_after_switch": [0.7],
        "settle_after_switch_s": [100.0], "attitude_error_final": 1e-5, "lambda_final": 1e-6,
        "max_abs_torque_Nm": 0.01, "torque_limit_Nm": 0.05, "wall_time_s": 50.0, "realtime_ratio": 80.0,
        "lambda_cross_time_s": 745.0, "mean_error_degraded_pct": 1.0, "mean_error_healthy_pct": 2.0,
        "mean_error_per_wheel_pct": [2.0, 2.0, 1.0, 2.0], "max_torque_degraded_pct": None, "window_start_s": 1475.0}


def test_sil_summary_says_sil_and_has_no_dash_paper_column():
    m = dict(BASE, safe_mode_entries=0)
    m["not_applicable"] = not_applicable(m, "sil")
    assert "SIL/HIL" in m["not_applicable"]["max_torque_degraded_pct"]
    assert "safe_mode_entries" not in m["not_applicable"]           # SIL has a safe mode: 0 is a number
    md = summary_markdown("paper-hil", "d", m, {"source": "seed"}, "none", mode="sil")
    assert "SIL wall time" in md and "MIL wall time" not in md
    assert "| — |" not in md and "| paper |" not in md
    assert "not applicable (no non-adaptive baseline run in SIL/HIL" in md


def test_mil_says_why_safe_mode_does_not_apply_and_keeps_the_paper_column():
    m = dict(BASE, max_torque_degraded_pct=1.5)
    m["not_applicable"] = not_applicable(m, "mil")
    assert "safe mode is the flight service's" in m["not_applicable"]["safe_mode_entries"]
    md = summary_markdown("journal-case1", "d", m, {"mean_error_degraded_pct": 1.38}, "none", mode="mil")
    assert "| this run | paper |" in md and "| 1.38 |" in md and "not reported" in md
    assert "MIL wall time" in md


def test_no_degraded_wheel_and_no_lambda_crossing_are_stated():
    m = dict(BASE, degraded_wheels=[], mean_error_degraded_pct=None, degraded_within_0p05_time_s=None,
             lambda_cross_time_s=None)
    na = not_applicable(m, "mil")
    assert na["max_torque_degraded_pct"] == "no degraded wheel" == na["mean_error_degraded_pct"]
    assert "never" in na["lambda_cross_time_s"]


def test_times_plain_and_a_reference_judged_only_where_the_run_reaches():
    from ground.report import md_cell, plain_s, reference_verdicts
    assert [plain_s(v) for v in (1480.0, 745.1, 0.25, 2000.0)] == ["1480 s", "745.1 s", "0.25 s", "2000 s"]
    assert plain_s([720.0, 1440.0]) == "[720, 1440] s"
    assert md_cell("|σ_BR| at the end") == "\\|σ_BR\\| at the end" == md_cell("\\|σ_BR\\| at the end")
    ref = {"theta_hat_max_error_final": 0.04, "at_s": 4000}
    (what, v), = reference_verdicts({"theta_hat_max_error_final": 0.037}, ref, 4000.0)
    assert v == "met: 0.037 ≤ 0.04" and "by 4000 s" in what
    (_, v), = reference_verdicts({"theta_hat_max_error_final": 0.0412}, ref, 4000.0)
    assert v == "not met: 0.0412 > 0.04"
    (_, v), = reference_verdicts({"theta_hat_max_error_final": 0.2}, ref, 1500.0)
    assert v.startswith("not judged: the run ends at 1500 s, the reference is at 4000 s")
    assert reference_verdicts({"theta_hat_max_error_final": 0.2}, {"source": "x"}, 4000.0) == []


def test_wheel_outages_of_the_metrics_become_intervals():
    from ground.run_events import _outages_from_metrics
    (a,) = _outages_from_metrics({"wheel_outages": [{"wheel": 3, "start_s": 300.1, "end_s": None}]}, 1800.0)
    assert (a.start_s, a.end_s, a.open_end, a.label) == (300.1, 1800.0, True, "wheel 3 out")
    (b,) = _outages_from_metrics({"wheel_outages": {"2": [[300.0, 500.0]]}}, 1800.0)
    assert (b.start_s, b.end_s, b.open_end, b.label) == (300.0, 500.0, False, "wheel 2 out")
    assert _outages_from_metrics({}, 10.0) == [] == _outages_from_metrics({"wheel_outages": None}, 10.0)
