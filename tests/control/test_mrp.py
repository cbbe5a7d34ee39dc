"""MRP identities as property tests (docs/design.md §2)."""
import numpy as np
from hypothesis import given, settings, strategies as st

from flightsw.control import mrp
from flightsw.control.reference import C_of, mrp_from_dcm, skew

comp = st.floats(-1.5, 1.5, allow_nan=False)
vec = st.tuples(comp, comp, comp).map(np.array)
small = st.tuples(*[st.floats(-1, 1)] * 3).map(np.array)


def is_rotation(C):
    return np.allclose(C @ C.T, np.eye(3), atol=1e-10) and abs(np.linalg.det(C) - 1) < 1e-10


@settings(max_examples=200, deadline=None)
@given(vec)
def test_B_inverse_from_identity(s):
    B = mrp.B(s)
    np.testing.assert_allclose(B.T @ B, (1 + s @ s) ** 2 * np.eye(3), atol=1e-10 * (1 + s @ s) ** 2)
    np.testing.assert_allclose(mrp.Binv(s) @ B, np.eye(3), atol=1e-10)
    np.testing.assert_allclose(mrp.Binv(s), np.linalg.inv(B), atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(vec, small)
def test_Bdot_matches_finite_difference(s, sd):
    h = 1e-6
    fd = (mrp.B(s + h * sd) - mrp.B(s - h * sd)) / (2 * h)
    np.testing.assert_allclose(mrp.Bdot(s, sd), fd, atol=1e-7)


@settings(max_examples=200, deadline=None)
@given(vec)
def test_C_is_rotation_and_matches_kinematics(s):
    C = mrp.C(s)
    assert is_rotation(C)
    # independent: the same formula in plain numpy
    np.testing.assert_allclose(C, C_of(s), atol=1e-12)
    # Euler axis: C s = s (the MRP lies on the rotation axis)
    np.testing.assert_allclose(C @ s, s, atol=1e-10 * (1 + s @ s))


@settings(max_examples=200, deadline=None)
@given(vec)
def test_shadow_set_same_attitude(s):
    sh = mrp.shadow(s)
    assert sh @ sh <= 1.0 + 1e-12
    np.testing.assert_allclose(mrp.C(sh), mrp.C(s), atol=1e-10)
    if s @ s > 1:
        np.testing.assert_allclose(sh, -s / (s @ s))
    else:
        np.testing.assert_array_equal(sh, s)


@settings(max_examples=300, deadline=None)
@given(vec, vec)
def test_error_mrp_dcm_product(s, sd):
    se = mrp.subtract(s, sd)
    assert se @ se <= 1.0 + 1e-9
    np.testing.assert_allclose(mrp.C(se), mrp.C(s) @ mrp.C(sd).T, atol=1e-8)
    # independent route: MRP of the DCM product (|.|<=1); equal unless it is a 180-degree case
    se2 = mrp_from_dcm(mrp.C(s) @ mrp.C(sd).T)
    if abs(se2 @ se2 - 1) > 1e-6:
        np.testing.assert_allclose(se, se2, atol=1e-7)


@settings(max_examples=200, deadline=None)
@given(vec)
def test_from_dcm_roundtrip(s):
    s1 = mrp.shadow(s)
    if abs(s1 @ s1 - 1) > 1e-6:
        np.testing.assert_allclose(mrp.from_dcm(mrp.C(s)), s1, atol=1e-8)


def test_kinematics_sigma_dot():
    """sigma_dot = B w / 4 against the DCM kinematics C_dot = -[w x] C (finite difference)."""
    rng = np.random.default_rng(1)
    for _ in range(50):
        s = rng.uniform(-0.8, 0.8, 3)
        w = rng.normal(size=3)
        h = 1e-6
        sd = 0.25 * mrp.B(s) @ w
        Cdot = (mrp.C(s + h * sd) - mrp.C(s - h * sd)) / (2 * h)
        np.testing.assert_allclose(Cdot, -skew(w) @ mrp.C(s), atol=1e-7)
