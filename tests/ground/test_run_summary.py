"""groundsim run's printed summary (ground/run.py: summary_lines) from a run's metrics."""
from ground.run import summary_lines


def test_a_list_with_values_a_run_could_not_compute_is_printed():
    # a 15 s real-time run: effectiveness_true has no value for any wheel (it crashed the
    # print with a TypeError after the run had written everything, exit code 1)
    m = {"theta_hat_final": [0.99986, 0.5], "effectiveness_true": [None, 1.0759, None],
         "realtime_ratio": 0.994, "not_applicable": {"max_torque_degraded_pct": "no baseline"}}
    lines = dict(line.strip().split(": ", 1) for line in summary_lines(m))
    assert lines["effectiveness_true"] == "[not available, 1.0759, not available]"
    assert lines["theta_hat_final"] == "[0.9999, 0.5000]"
    assert lines["realtime_ratio"] == "0.994"
    assert lines["max_torque_degraded_pct"] == "not applicable (no baseline)"
    assert lines["lambda_cross_time_s"] == "not available"
