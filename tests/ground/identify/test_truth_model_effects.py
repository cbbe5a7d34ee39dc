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
