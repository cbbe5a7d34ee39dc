"""The noise judgement (ground/identify/noise.py) and the diagnostics (diagnose.py) on synthetic
residuals whose truth is known: white noise, differenced white noise, noise plus structure."""
import numpy as np
import pytest

from ground.identify import diagnose, noise


@pytest.mark.parametrize("seed", range(5))
def test_differenced_white_noise_is_consistent_with_its_null(seed):
    rng = np.random.default_rng(seed)
    e = rng.normal(0, 1.0, 5001)
    r = np.diff(e)                                    # what J Δω over one window carries
    w = noise.whiteness(r, differenced=True)
    assert abs(w["lag1"] + 0.5) < 0.05 and w["white"]
    # the plain white null calls it coloured (the old stop reason on clean logs)
    assert not noise.whiteness(r, differenced=False)["white"]


@pytest.mark.parametrize("seed", range(5))
def test_floor_from_data_with_a_smooth_signal_and_spikes(seed):
    rng = np.random.default_rng(seed)
    t = np.arange(20000) * 0.05
    sigma = 0.01
    y = 50 * np.sin(2 * np.pi * t / 130) + rng.normal(0, sigma, t.size)
    y[::400] += 1.0                                   # sparse spikes (command steps)
    assert abs(noise.white_sigma(y) / sigma - 1) < 0.05
    # a body rate: smooth, with kinks where the torque steps, and 1e-6 rad/s of noise
    tt = np.arange(20000) * 0.1
    acc = 1e-5 * np.sign(np.sin(2 * np.pi * tt / 23))
    x = 1e-2 * np.sin(2 * np.pi * tt / 300) + np.cumsum(acc) * 0.1 + rng.normal(0, 1e-6, tt.size)
    assert abs(noise.white_sigma_from_samples(x) / 1e-6 - 1) < 0.1


def test_structure_is_judged_and_named():
    rng = np.random.default_rng(7)
    n = 8000
    t = np.arange(n) * 0.05
    om = 100 + 40 * np.sin(2 * np.pi * t / 90)
    th = np.concatenate([[0], np.cumsum(0.5 * (om[1:] + om[:-1]) * 0.05)])
    sigma = 0.01
    groups = [diagnose.Group("a constant", 1, np.ones((n, 1)), "constant"),
              diagnose.Group("Ω", 1, om[:, None], "Omega"),
              diagnose.Group("harmonic 2", 1, np.column_stack([np.cos(2 * th), np.sin(2 * th)]), "h2")]
    clean = rng.normal(0, sigma, n)
    j = noise.judge("x", clean, noise.white_sigma(clean), differenced=False)
    assert j["consistent_with_noise"]
    assert diagnose.diagnose("x", clean, j["noise_floor"], groups, False, 0.05) == []
    dirty = clean + 0.02 * np.cos(2 * th + 0.3)
    j = noise.judge("x", dirty, noise.white_sigma(clean), differenced=False)
    assert not j["consistent_with_noise"] and j["rms_over_floor"] > 1.5
    ent = diagnose.diagnose("x", dirty, j["noise_floor"], groups, True, 0.05)
    assert ent[0]["signature"] == "harmonic 2"
    assert abs(ent[0]["rms"] - 0.02 / np.sqrt(2)) < 0.002


def test_clean_noise_gives_no_entries_over_many_trials():
    """False-alarm check of the diagnostic rule: 40 clean residuals, 8 groups each."""
    rng = np.random.default_rng(11)
    n = 4000
    t = np.arange(n) * 0.05
    X = [np.ones((n, 1)), t[:, None], np.sin(t)[:, None], np.cos(3 * t)[:, None],
         np.sign(np.sin(t / 7))[:, None], rng.normal(size=(n, 2)), rng.normal(size=(n, 3)),
         np.column_stack([np.cos(t * 5.1), np.sin(t * 5.1)])]
    groups = [diagnose.Group(f"g{i}", None, x, f"g{i}") for i, x in enumerate(X)]
    for _ in range(40):
        r = rng.normal(0, 1.0, n)
        assert diagnose.diagnose("x", r, 1.0, groups, False, 0.05) == []


def _rates_with_an_aliased_rotor(seed, amp, sigma=1e-6, n=20000, dt=0.1):
    """Body rates (one axis) at 10 Hz: a slow manoeuvre, white noise, and the response to a
    torque turning with a rotor at 150..260 rad/s (24..41 Hz, far above the log's Nyquist
    frequency): its samples alias into a line whose frequency follows the logged speed."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    om = 200.0 + 60.0 * np.sin(2 * np.pi * t / 900.0)
    psi = np.cumsum(om) * dt
    x = 1e-3 * np.sin(2 * np.pi * t / 300.0) + amp * np.cos(psi + 0.4) + rng.normal(0, sigma, n)
    return x, om


@pytest.mark.parametrize("seed", range(3))
def test_floor_leaves_out_an_aliased_rotor_line(seed):
    """A rotor torque the log samples below its frequency is structure, not noise: the
    time-domain Δ³ scale counts it (tens of times the noise), the spectral floor with the
    rotor's folded line left out gives the noise, and says the line stands out."""
    sigma = 1e-6
    x, om = _rates_with_an_aliased_rotor(seed, amp=3e-5, sigma=sigma)
    assert noise.white_sigma_from_samples(x) > 10 * sigma         # the old floor
    est = noise.white_sigma_without_lines(x, 0.1, (om / (2 * np.pi))[:, None])
    assert abs(est["sigma"] / sigma - 1) < 0.05
    assert est["line_power_over_floor"][0]["ratio"] > 100
    # no line: the same floor, and the rotor's bins at the noise level
    x0, _ = _rates_with_an_aliased_rotor(seed, amp=0.0, sigma=sigma)
    est0 = noise.white_sigma_without_lines(x0, 0.1, (om / (2 * np.pi))[:, None])
    assert abs(est0["sigma"] / sigma - 1) < 0.05
    assert abs(est0["line_power_over_floor"][0]["ratio"] - 1) < 0.2
    assert abs(est0["sigma"] / noise.white_sigma_from_samples(x0) - 1) < 0.05


def test_folded_line_mask_covers_the_alias():
    # 0.3 cycles/sample shows at 0.3, 1.2 at 0.2, 0.8 at 0.2 (seg 100: bins 30, 20)
    m = noise.folded_line_mask(np.array([[0.3, 1.2]]), np.array([[0.3, 1.2]]), 100, margin_bins=0)
    assert set(np.flatnonzero(m[0])) == {20, 30}
    # a source sweeping a whole cycle per sample covers the band
    assert noise.folded_line_mask(np.array([[0.1]]), np.array([[1.2]]), 100, 0)[0].all()
