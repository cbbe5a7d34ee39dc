"""The ground truth model's new effects (ground/effects.py): a misaligned wheel pushes the body
along its true axis, an inertia error changes the body's response; bad parameters rejected."""
import numpy as np
import pytest

from ground.dynamics import Propagator
from ground.effects import TruthEffectConfig, TruthEffects

J = np.diag([0.4333, 0.7042, 0.7042])
G = np.array([[1, -1, 1, -1], [1, 1, -1, -1], [1, 1, 1, 1]], dtype=float) / np.sqrt(3)
JRW = 5.7296e-5


def _omega_after(effects, wheel_torque):
    x0 = np.zeros(10)
    p = Propagator(J, G, JRW, x0, max_step_s=0.01)
    TruthEffects(tuple(effects), 4).install(p)
    p.m[:] = wheel_torque
    p.step(0.1)
    return p.omega_BN_B.copy(), p


def test_misaligned_axis_carries_the_torque():
    axis = np.array([0.562751, 0.562751, 0.605494])
    w, p = _omega_after([TruthEffectConfig("axis_misalignment", 1, {"spin_axis_B": list(axis)})],
                        [1e-3, 0, 0, 0])
    # from rest, over 0.1 s: J ω ≈ ŝ' τ t (the gyroscopic term is second order)
    np.testing.assert_allclose(J @ w, axis / np.linalg.norm(axis) * 1e-3 * 0.1, rtol=1e-6)
    np.testing.assert_allclose(p.G[:, 1:], G[:, 1:])


def test_inertia_error_changes_the_response():
    dJ = np.zeros((3, 3))
    dJ[0, 0] = 0.04333
    w, p = _omega_after([TruthEffectConfig("inertia_error", None,
                                           {"delta_J_kg_m2": dJ.tolist()})], [1e-3, 0, 0, 0])
    np.testing.assert_allclose((J + dJ) @ w, G[:, 0] * 1e-3 * 0.1, rtol=1e-6)
    np.testing.assert_allclose(p.Jinv @ p.J, np.eye(3), atol=1e-12)


@pytest.mark.parametrize("name,wheel,params,words", [
    ("axis_misalignment", None, {"spin_axis_B": [1, 0, 0]}, "per wheel"),
    ("axis_misalignment", 1, {"spin_axis_B": [0, 0, 0]}, "nonzero"),
    ("inertia_error", None, {"delta_J_kg_m2": [[0, 1, 0], [0, 0, 0], [0, 0, 0]]}, "symmetric"),
    ("inertia_error", 2, {"delta_J_kg_m2": [[0, 0, 0], [0, 0, 0], [0, 0, 0]]}, "spacecraft-wide"),
])
def test_bad_parameters_rejected(name, wheel, params, words):
    with pytest.raises(ValueError, match=words):
        TruthEffectConfig(name, wheel, params).validate()


def _completing(s):
    """â, b̂ completing s by the documented convention: â = s × e_k (k: the body axis least
    aligned with s), normalised; b̂ = s × â."""
    e = np.zeros(3)
    e[int(np.argmin(np.abs(s)))] = 1.0
    a = np.cross(s, e)
    a /= np.linalg.norm(a)
    return a, np.cross(s, a)


@pytest.mark.parametrize("Omega0", [60.0, 120.0])
def test_wheel_imbalance_closed_form_single_wheel(Omega0):
    """One wheel spinning freely at Ω0 (no motor torque, no friction), body at rest: the body's
    momentum is the integral of the turning torque, in closed form
    J ω(t) = Ω0 [U_d q(t) + U_s r × q(t)],  q(t) = [sin α â − cos α b̂] from α = φ to Ω0 t + φ
    up to the gyroscopic term ω × (J_RW Ω0 ŝ), which turns the body's momentum at the rate
    J_RW Ω0 / J: a relative error below J_RW Ω0 t / J_min (4e-3 at 120 rad/s over 0.25 s); a
    wrong phase, sign, axis or Ω power is an error of order 1."""
    Ud, Us, ph, r = 2e-7, 1e-6, 0.7, np.array([0.12, -0.05, 0.08])
    x0 = np.zeros(10)
    x0[7] = Omega0                                     # wheel 2
    p = Propagator(J, G, JRW, x0, max_step_s=0.01)
    TruthEffects((TruthEffectConfig("wheel_imbalance", 2,
                                    {"static_kg_m": Us, "dynamic_kg_m2": Ud, "phase_rad": ph,
                                     "position_m": r.tolist()}),), 4).install(p)
    a, b = _completing(G[:, 1])
    worst, scale = 0.0, Omega0 * (Ud + Us * np.linalg.norm(r)) * 2
    for k in range(1, 26):
        p.step(0.01)
        al = Omega0 * 0.01 * k + ph
        q = (np.sin(al) - np.sin(ph)) * a - (np.cos(al) - np.cos(ph)) * b
        want = Omega0 * (Ud * q + Us * np.cross(r, q))
        worst = max(worst, float(np.max(np.abs(J @ p.omega_BN_B - want))))
    assert worst < JRW * Omega0 * 0.25 / J.min(where=J > 0, initial=1.0) * scale, (worst, scale)
    assert abs(p.Omega[1] - Omega0) < 1e-9                # no torque on the rotor's spin
    np.testing.assert_allclose(p.psi[1], (Omega0 * 0.25) % (2 * np.pi), atol=1e-9)


def test_wheel_imbalance_bad_parameters_rejected():
    with pytest.raises(ValueError, match="per wheel"):
        TruthEffectConfig("wheel_imbalance", None,
                          {"static_kg_m": 0.0, "dynamic_kg_m2": 1e-7}).validate()
    with pytest.raises(ValueError, match="position_m"):
        TruthEffectConfig("wheel_imbalance", 1, {"static_kg_m": 0.0, "dynamic_kg_m2": 1e-7,
                                                 "position_m": [1, 2]}).validate()
    TruthEffectConfig("wheel_imbalance", 1, {"static_kg_m": 0.0, "dynamic_kg_m2": 1e-7}).validate()
