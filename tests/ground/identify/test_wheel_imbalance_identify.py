"""Spacecraft level: a wheel imbalance, undeclared, in a log from an independent truth model.

The truth here is plain numpy, written from the physics in this module (it imports nothing
from ground/ or flightsw/): a rigid body with four reaction wheels, the wheel torques held per
log period, and on one wheel a dynamic imbalance U_d, i.e. the body torque
Ω² U_d (cos(ψ + φ) â + sin(ψ + φ) b̂), ψ̇ = Ω, ψ = 0 at the log's first sample, â = ŝ × e_k
(e_k the body axis least aligned with ŝ), b̂ = ŝ × â (the convention the model file's phase
refers to). Within a period the wheel's acceleration is constant (no friction), so Ω is linear
and ψ quadratic in time: the turning torque is a known function of time, and its mean over
each RK4 sub-step is taken by 48-node Gauss–Legendre quadrature (the body's rates change by
~U_d Ω / J within a sub-step, so holding the torque at its sub-step mean costs ~1e-9 N·m·s of
∫ ω × H: far below the noise).

Two logs: 20 Hz with wheel speeds the log can follow (|Ω|·dt < π everywhere: the rotor turns
less than half a revolution per sample), and 10 Hz with wheel 1 spinning at 100 rad/s
(|Ω|·dt ≈ 10 rad): the tool must say the imbalance is unidentifiable at that rate, not fit it.
"""
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import truth_models as tm  # noqa: E402
from ground.identify.cli import identify  # noqa: E402

GL_X, GL_W = np.polynomial.legendre.leggauss(48)


def _completing(s):
    e = np.zeros(3)
    e[int(np.argmin(np.abs(s)))] = 1.0
    a = np.cross(s, e)
    a /= np.linalg.norm(a)
    return a, np.cross(s, a)


def imbalance_log(path, dt, duration_s, wheel, U_d, phase, bias, u_scale, seed=4,
                  phi=(1.0, 1.0, 0.5, 1.0), axial_kg_m2=0.0):
    """axial_kg_m2: a static imbalance m·r at a transverse lever arm ρ ⊥ ŝ adds the torque
    ρ × F = m r ρ Ω² (… ) ŝ along the spin axis, here U_ax Ω² cos(ψ + φ) ŝ (U_ax = m r ρ)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, dt)
    n = t.size
    u = tm.sc_commands(t) * u_scale
    G, J, Jrw = tm.G_SC, tm.J_SC, tm.J_RW_SC
    Ji = np.linalg.inv(J)
    phi = np.asarray(phi, float)
    a, b = _completing(G[:, wheel - 1])
    sub = 2
    h = dt / sub

    def deriv(x, acc, tau_imb):
        w, s, O = x[:3], x[3:6], x[6:]
        H = J @ w + Jrw * G @ O
        wdot = Ji @ (-np.cross(w, H) - Jrw * G @ acc + tau_imb)
        ss = float(s @ s)
        B = (1 - ss) * np.eye(3) + 2 * np.array([[0, -s[2], s[1]], [s[2], 0, -s[0]],
                                                 [-s[1], s[0], 0]]) + 2 * np.outer(s, s)
        return np.concatenate([wdot, 0.25 * B @ w, acc])

    x = np.concatenate([[0.0017, 0.0087, 0.0017], [0.0, 0.0, 0.0], np.asarray(bias, float)])
    psi = 0.0
    X = np.empty((n, 10))
    for k in range(n):
        X[k] = x
        acc = -phi * u[k] / Jrw                  # every wheel: constant over the period
        Ok, ak = x[6 + wheel - 1], acc[wheel - 1]
        for j in range(sub):
            # the imbalance torque's mean over this sub-step: Ω, ψ of the wheel in closed form
            tau_ = (j + 0.5 * (GL_X + 1.0)) * h            # time since the period's start
            Om = Ok + ak * tau_
            ps = psi + Ok * tau_ + 0.5 * ak * tau_ ** 2 + phase
            m_c = 0.5 * float(GL_W @ (Om ** 2 * np.cos(ps)))
            m_s = 0.5 * float(GL_W @ (Om ** 2 * np.sin(ps)))
            tau_imb = U_d * (m_c * a + m_s * b) + axial_kg_m2 * m_c * G[:, wheel - 1]
            k1 = deriv(x, acc, tau_imb)
            k2 = deriv(x + h / 2 * k1, acc, tau_imb)
            k3 = deriv(x + h / 2 * k2, acc, tau_imb)
            k4 = deriv(x + h * k3, acc, tau_imb)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            ssq = float(x[3:6] @ x[3:6])
            if ssq > 1:
                x[3:6] = -x[3:6] / ssq
        psi += Ok * dt + 0.5 * ak * dt ** 2
    cols = {"time_s": t}
    w = X[:, :3] + rng.normal(0, tm.OMEGA_NOISE_RAD_S, (n, 3))
    for i, name in enumerate("xyz"):
        cols[f"w{name}_rad_s"] = w[:, i]
    for i in range(3):
        cols[f"mrp{i + 1}"] = X[:, 3 + i]
    O = X[:, 6:] + rng.normal(0, tm.SPEED_NOISE_RAD_S, (n, 4))
    for i in range(4):
        cols[f"Omega{i + 1}_rad_s"] = O[:, i]
    for i in range(4):
        cols[f"u{i + 1}_Nm"] = u[:, i]
    r = np.array([tm._position(tt) for tt in t])
    for i, name in enumerate("xyz"):
        cols[f"r_{name}_m"] = r[:, i]
    tm._write(path, cols)
    return X[:, 6:]


U_D, PHASE, WHEEL = 3e-7, 0.8, 3           # 3 g·cm², a small wheel's dynamic imbalance


def test_wheel_imbalance_found_at_20_hz(tmp_path, capsys):
    log, model = tmp_path / "sc.csv", tmp_path / "model.yaml"
    dt = 0.05
    O = imbalance_log(log, dt, 800.0, WHEEL, U_D, PHASE, bias=(30.0, -30.0, -30.0, 30.0),
                      u_scale=0.15)
    assert np.max(np.abs(O)) * dt < math.pi            # an honest log: the rotor can be followed
    tm.spacecraft_model(model)
    r = identify(log, model, tmp_path / "out")
    found = [(e["name"], e["wheel"]) for e in r["effects"]]
    b = r["error_before"]["overall"]["torque_residual_Nm"]
    a = r["error_after"]["overall"]["torque_residual_Nm"]
    e = r["effects"][0] if r["effects"] else {"parameters": {}}
    p = e["parameters"]
    print(f"\n  imbalance wheel {WHEEL} (U_d {U_D:g} kg·m², φ {PHASE}) at 20 Hz, max |Ω|·dt "
          f"{np.max(np.abs(O)) * dt:.3g} rad: found {found}, U_d {p.get('dynamic_kg_m2')}, "
          f"φ {p.get('phase_rad')}, held-out torque residual {b:.3g} -> {a:.3g} "
          f"({a / b:.3f}), body torque residual over its floor "
          f"{[round(j['rms_over_floor'], 3) for j in r['noise']['before'][:3]]} -> "
          f"{[round(j['rms_over_floor'], 3) for j in r['noise']['after'][:3]]}, unexplained "
          f"{[u['signature'][:50] for u in r['unexplained']]}")
    assert found == [("wheel_imbalance", WHEEL)], found
    assert abs(p["dynamic_kg_m2"] - U_D) <= 0.2 * U_D
    dphi = (p["phase_rad"] - PHASE + math.pi) % (2 * math.pi) - math.pi
    assert abs(dphi) < 0.2
    assert p["static_kg_m"] == 0.0 and "cannot be separated" in e["static_note"]
    assert a <= 0.5 * b
    # the turning torque is judged against the rate noise, not taken for it (its window means
    # look white): well above the floor before, at it after
    assert min(j["rms_over_floor"] for j in r["noise"]["before"][:3]) > 2.0
    assert all(j["consistent_with_noise"] for j in r["noise"]["after"])
    assert r["unexplained"] == [] and r["health_reliable"] is True
    assert all(s["identifiable"] for s in r["imbalance_sampling"])
    np.testing.assert_allclose(r["health"], [1, 1, 0.5, 1], atol=0.01)
    # the written model carries the effect; read back with it declared, nothing is left
    r2 = identify(log, tmp_path / "out" / "model.yaml", tmp_path / "out2")
    assert r2["effects"] == [] and r2["unexplained"] == []


def test_wheel_imbalance_too_coarse_log_says_so(tmp_path, capsys):
    log, model = tmp_path / "sc.csv", tmp_path / "model.yaml"
    dt = 0.1
    O = imbalance_log(log, dt, 600.0, 1, U_D, PHASE, bias=(100.0, -15.0, -15.0, 15.0),
                      u_scale=0.15)
    tm.spacecraft_model(model)
    r = identify(log, model, tmp_path / "out")
    s1 = r["imbalance_sampling"][0]
    print(f"\n  imbalance wheel 1 at 10 Hz, |Ω|·dt {np.min(np.abs(O[:, 0])) * dt:.3g}.."
          f"{np.max(np.abs(O[:, 0])) * dt:.3g} rad: effects {[x['name'] for x in r['effects']]}"
          f", sampling note: {s1['note']}; unexplained "
          f"{[u['signature'][:50] for u in r['unexplained']]}")
    assert s1["identifiable"] is False and "unidentifiable at this sample rate" in s1["note"]
    assert all(x["name"] != "wheel_imbalance" for x in r["effects"])


def test_static_imbalance_at_a_transverse_lever_arm_is_unexplained(tmp_path, capsys):
    """A torque along ŝ turning with the rotor (a static imbalance with a lever arm ⊥ ŝ) is
    not the vocabulary's in-plane form: the rotor-angle diagnostic names it, wheel and all."""
    log, model = tmp_path / "sc.csv", tmp_path / "model.yaml"
    imbalance_log(log, 0.05, 800.0, 2, 0.0, PHASE, bias=(30.0, -30.0, -30.0, 30.0),
                  u_scale=0.15, axial_kg_m2=3e-7)
    tm.spacecraft_model(model)
    r = identify(log, model, tmp_path / "out")
    print(f"\n  axial turning torque wheel 2: effects "
          f"{[(e['name'], e['wheel'], e['explains_all']) for e in r['effects']]}, unexplained "
          f"{[(u['signature'][:45], u['wheel']) for u in r['unexplained']]}")
    assert r["unexplained"], "no unexplained entry"
    u = r["unexplained"][0]
    assert "rotor-angle harmonic" in u["signature"] and u["wheel"] == 2, r["unexplained"]
    assert all(not e["explains_all"] for e in r["effects"])


def test_declared_static_imbalance_rejected_naming_the_key(tmp_path, capsys):
    """A model file that declares a static imbalance the spacecraft level cannot use: exit 2,
    the file, the key path and why; nothing written."""
    from ground.identify.cli import main
    log, model = tmp_path / "sc.csv", tmp_path / "model.yaml"
    tm.spacecraft_log(log, duration_s=30.0)
    tm.spacecraft_model(model, "[{name: wheel_imbalance, wheel: 2, parameters: "
                               "{static_kg_m: 1.0e-6, dynamic_kg_m2: 0.0, phase_rad: 0.0}}]")
    out = tmp_path / "out"
    rc = main([str(log), "--model", str(model), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and not out.exists(), err
    assert "model.yaml" in err and "static_kg_m" in err and "lever arm" in err, err
