"""The Wald statistic of a term (ground/identify/engine.py: wald_z) when part of it cannot be
estimated: a group friction term whose failed wheel never spins has that component at 0 with
0 variance (an empty column). The joint test is over the other components; before, the
singular covariance made it 0 on one machine and not on another (np.linalg.solve raising or
not on the last bits), and the group hypothesis lost to a worse one (test_close_loop)."""
import math

import numpy as np

from ground.identify.engine import wald_z


def test_a_component_with_no_variance_is_left_out_of_the_joint_test():
    v = np.array([2.0e-4, 2.0e-4, 0.0, 1.98e-4])            # wheel 3 never spins
    sd = np.array([1.9e-7, 1.7e-7, 0.0, 1.7e-7])
    cov = np.diag(sd ** 2)
    expected = math.sqrt(np.mean([(v[i] / sd[i]) ** 2 for i in (0, 1, 3)]))
    assert math.isclose(wald_z(v, cov), expected, rel_tol=1e-9)
    assert wald_z(v, cov) > 1000.0


def test_a_term_the_data_cannot_estimate_at_all_has_no_evidence():
    assert wald_z(np.zeros(2), np.zeros((2, 2))) == 0.0


def test_a_fully_estimated_term_is_unchanged():
    v = np.array([3.0, -4.0])
    cov = np.array([[1.0, 0.2], [0.2, 2.0]])
    assert math.isclose(wald_z(v, cov), math.sqrt(float(v @ np.linalg.solve(cov, v)) / 2), rel_tol=1e-12)
