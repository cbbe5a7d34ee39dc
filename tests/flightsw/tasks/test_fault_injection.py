import math

import numpy as np
import pytest

from flightsw.config import FaultProfileConfig as FP
from flightsw.tasks.fault_injection import FaultInjector, phi_closed_form


def run(profiles, t, u=(0.01, -0.02, 0.005, 0.003)):
    law = FaultInjector(4, profiles)
    u = np.array(u)
    out = np.zeros(4)
    en = np.zeros(4, dtype=bool)
    law.apply(t, u, np.ones(4, dtype=bool), out, en)
    return law.phi.copy(), out, en


CASES = [
    (FP(wheel=2, kind="constant", value=0.4), lambda t: 0.4),
    (FP(wheel=2, kind="step", value=0.5, start_s=100), lambda t: 1.0 if t < 100 else 0.5),
    (FP(wheel=2, kind="ramp", value=0.2, start_s=100, duration_s=50),
     lambda t: 1.0 if t < 100 else (0.2 if t >= 150 else 1 - 0.8 * (t - 100) / 50)),
    (FP(wheel=2, kind="log_decay", value=0.5, start_s=100, duration_s=900),
     lambda t: 1.0 if t < 100 else (0.2 if t >= 1000 else 1 - 0.5 * math.log10(1 + (t - 100) / 100))),
    (FP(wheel=2, kind="intermittent", value=0.0, start_s=10, duration_s=2, period_s=5),
     lambda t: 1.0 if t < 10 else (0.0 if ((t - 10) % 5) < 2 else 1.0)),
    (FP(wheel=2, kind="stuck", start_s=30), lambda t: 1.0 if t < 30 else 0.0),
]


@pytest.mark.parametrize("prof,closed", CASES, ids=[c[0].kind for c in CASES])
def test_profiles_match_closed_forms(prof, closed):
    for t in np.linspace(0, 1200, 1237):
        phi, out, en = run([prof], float(t))
        assert abs(phi[1] - closed(t)) < 1e-12
        assert abs(phi[1] - phi_closed_form(prof.kind, prof.value, prof.start_s, prof.duration_s,
                                            prof.period_s, float(t))[0]) < 1e-12
        np.testing.assert_allclose(phi[[0, 2, 3]], 1.0)
        np.testing.assert_allclose(out, phi * np.array([0.01, -0.02, 0.005, 0.003]), rtol=1e-15)
        assert en.all()


def test_log_decay_is_continuous_at_start_and_drops_to_02():
    p = FP(wheel=1, kind="log_decay", value=0.6, start_s=10, duration_s=100)
    assert abs(run([p], 10.0)[0][0] - 1.0) < 1e-12
    assert abs(run([p], 109.999999)[0][0] - 0.6) < 1e-6
    assert run([p], 110.0)[0][0] == 0.2


def test_disabled_clears_enabled_and_zeroes_torque():
    p = FP(wheel=4, kind="disabled", start_s=5)
    phi, out, en = run([p], 4.9)
    assert en.all() and out[3] != 0
    phi, out, en = run([p], 5.0)
    assert not en[3] and en[:3].all() and out[3] == 0.0


def test_profiles_on_one_wheel_multiply():
    phi, _, _ = run([FP(wheel=1, kind="constant", value=0.5), FP(wheel=1, kind="step", value=0.5)], 1.0)
    assert phi[0] == 0.25


def test_task_zero_allocations():
    from flightsw.bench.alloc import allocations_per_cycle
    r = allocations_per_cycle("flightsw.bench.factories:fault_injection_task", n1=1000, n2=3000, warm=200)
    assert r["allocations_per_cycle"] == 0, r
