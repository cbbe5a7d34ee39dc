"""A spacecraft log from another simulator: Basilisk (AVS Lab, `pip install bsk`), written in
its own conventions, for `groundsim identify --columns`.

Basilisk's `Spacecraft` hub with four `ReactionWheelStateEffector` wheels in a pyramid (balanced
wheels, Basilisk's own friction model: Coulomb ``fCoulomb`` with its linear region below
``omegaLimitCycle``), a point-mass Earth, no gravity-gradient effector. The wheels are driven
open loop by held motor torques (``ArrayMotorTorqueMsg``, 0.1 s), the state is recorded at
10 Hz by Basilisk's message recorders. Nothing of this project is imported: the truth is
Basilisk's.

The CSV keeps Basilisk's names and units: ``time_ns`` (nanoseconds), ``sigma_BN_1..3`` (MRP),
``omega_BN_B_1..3`` (rad/s), ``r_BN_N_1..3`` (m), ``wheelSpeeds_1..4`` (rad/s) and
``motorTorque_1..4`` (N·m, the torque the motor puts on the wheel: Ω̇ = u_s / J_s, the body
receiving −u_s ĝ_s, so identify's u is −motorTorque). A column map for it is written
beside the log (``--map``), and the matching model file (``--model``: the hub's inertia
``IHubPntBc_B``, the wheels' ``Js``, their spin axes ``gsHat_B``).

    .venv-bsk/bin/python tools/basilisk_log.py --out LOG.csv --map MAP.yaml --model MODEL.yaml \\
        [--duration-s 600] [--coulomb-Nm 5e-4] [--bias-rad-s 400]

Basilisk is not a dependency of the project (a 600 MB install); this script makes the test
data in tests/ground/identify/data/ (see its README) and is run by hand in a venv of its own.
"""
from __future__ import annotations

import argparse
import math
import sys

import numpy as np

J_HUB = [[0.35, 0.0, 0.0], [0.0, 0.55, 0.0], [0.0, 0.0, 0.62]]
J_S = 1.0e-4
S3 = 1.0 / math.sqrt(3.0)
GS = [[S3, S3, S3], [-S3, S3, S3], [S3, -S3, S3], [-S3, -S3, S3]]


def commands(n: int, dt: float, bias_sign, coulomb: float, seed: int = 5) -> np.ndarray:
    """Held motor torques on the wheels (n, 4), N·m: two sines each, plus the torque that
    holds each wheel's friction at its initial speed (so the speeds stay far from zero)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    u = np.zeros((n, 4))
    for i in range(4):
        f1, f2 = rng.uniform(0.006, 0.012), rng.uniform(0.02, 0.05)
        p1, p2 = rng.uniform(0, 2 * np.pi, 2)
        u[:, i] = (1e-3 * np.sin(2 * np.pi * f1 * t + p1) + 3e-4 * np.sin(2 * np.pi * f2 * t + p2)
                   + coulomb * bias_sign[i])
    return u


def simulate(duration_s: float, coulomb: float, bias: float):
    from Basilisk.architecture import messaging
    from Basilisk.simulation import reactionWheelStateEffector, spacecraft
    from Basilisk.utilities import SimulationBaseClass, macros, orbitalMotion, simIncludeGravBody, simIncludeRW

    dt_log = 0.1
    n = int(round(duration_s / dt_log))
    sim = SimulationBaseClass.SimBaseClass()
    proc = sim.CreateNewProcess("dyn")
    proc.addTask(sim.CreateNewTask("task", macros.sec2nano(0.01)))
    sc = spacecraft.Spacecraft()
    sc.ModelTag = "sat"
    sc.hub.mHub = 50.0
    sc.hub.IHubPntBc_B = J_HUB
    sim.AddModelToTask("task", sc, 1)
    grav = simIncludeGravBody.gravBodyFactory()
    earth = grav.createEarth()
    earth.isCentralBody = True
    grav.addBodiesTo(sc)
    oe = orbitalMotion.ClassicElements()
    oe.a, oe.e, oe.i, oe.Omega, oe.omega, oe.f = 6878e3, 0.0, 0.89, 0.3, 0.0, 0.0
    rN, vN = orbitalMotion.elem2rv(earth.mu, oe)
    sc.hub.r_CN_NInit = rN
    sc.hub.v_CN_NInit = vN
    sc.hub.sigma_BNInit = [[0.1], [0.2], [-0.1]]
    sc.hub.omega_BN_BInit = [[1e-3], [-2e-3], [1.5e-3]]
    factory = simIncludeRW.rwFactory()
    sign = [1.0, -1.0, 1.0, -1.0]
    for i in range(4):
        factory.create("custom", GS[i], Js=J_S, Omega=sign[i] * bias * 60.0 / (2 * math.pi),
                       u_max=1.0, useRWfriction=coulomb > 0, fCoulomb=float(coulomb), fStatic=0.0,
                       betaStatic=-1.0, cViscous=0.0, RWModel=messaging.BalancedWheels)
    rw = reactionWheelStateEffector.ReactionWheelStateEffector()
    rw.ModelTag = "rw"
    factory.addToSpacecraft(sc.ModelTag, rw, sc)
    sim.AddModelToTask("task", rw, 2)
    payload = messaging.ArrayMotorTorqueMsgPayload()
    payload.motorTorque = [0.0] * 4
    cmd = messaging.ArrayMotorTorqueMsg().write(payload)
    rw.rwMotorCmdInMsg.subscribeTo(cmd)
    sc_rec = sc.scStateOutMsg.recorder(macros.sec2nano(dt_log))
    rw_rec = rw.rwSpeedOutMsg.recorder(macros.sec2nano(dt_log))
    sim.AddModelToTask("task", sc_rec, 0)
    sim.AddModelToTask("task", rw_rec, 0)
    # the motor torque on the wheel holds its friction at the initial speed: u_s = +c sgn Ω
    u = commands(n + 1, dt_log, sign, coulomb)
    sim.InitializeSimulation()
    for k in range(n):
        payload.motorTorque = [float(x) for x in u[k]] + [0.0] * (len(payload.motorTorque) - 4)
        cmd.write(payload, macros.sec2nano(k * dt_log))
        sim.ConfigureStopTime(macros.sec2nano((k + 1) * dt_log))
        sim.ExecuteSimulation()
    t_ns = np.asarray(sc_rec.times(), dtype=np.int64)
    sigma = np.asarray(sc_rec.sigma_BN)
    omega = np.asarray(sc_rec.omega_BN_B)
    r = np.asarray(sc_rec.r_BN_N)
    speeds = np.asarray(rw_rec.wheelSpeeds)[:, :4]
    m = min(len(t_ns), len(speeds), n + 1)
    return t_ns[:m], sigma[:m], omega[:m], r[:m], speeds[:m], u[:m]


MAP = """# groundsim identify --columns: the names and units of tools/basilisk_log.py's CSV
columns:
  time: {column: time_ns, unit: ns}
  body_rate: {columns: [omega_BN_B_1, omega_BN_B_2, omega_BN_B_3], unit: rad/s}
  attitude: {columns: [sigma_BN_1, sigma_BN_2, sigma_BN_3], form: mrp, rotation: BN}
  wheel_speed: {columns: [wheelSpeeds_1, wheelSpeeds_2, wheelSpeeds_3, wheelSpeeds_4], unit: rad/s}
  # Basilisk's motorTorque acts on the wheel (the body gets -u_s along gs); identify's u is the
  # torque on the body
  wheel_torque: {columns: [motorTorque_1, motorTorque_2, motorTorque_3, motorTorque_4], unit: N*m, scale: -1}
  position: {columns: [r_BN_N_1, r_BN_N_2, r_BN_N_3], unit: m}
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--map", required=True)
    ap.add_argument("--model", required=True)
    ap.add_argument("--duration-s", type=float, default=600.0)
    ap.add_argument("--coulomb-Nm", type=float, default=5e-4)
    ap.add_argument("--bias-rad-s", type=float, default=400.0)
    a = ap.parse_args(argv)
    t_ns, sigma, omega, r, speeds, u = simulate(a.duration_s, a.coulomb_Nm, a.bias_rad_s)
    names = (["time_ns"] + [f"sigma_BN_{i}" for i in (1, 2, 3)] + [f"omega_BN_B_{i}" for i in (1, 2, 3)]
             + [f"r_BN_N_{i}" for i in (1, 2, 3)] + [f"wheelSpeeds_{i}" for i in (1, 2, 3, 4)]
             + [f"motorTorque_{i}" for i in (1, 2, 3, 4)])
    with open(a.out, "w") as f:
        f.write(f"# Basilisk spacecraft + 4 reaction wheels, fCoulomb = {a.coulomb_Nm:g} N*m, "
                f"Js = {J_S:g} kg*m^2, {a.duration_s:g} s\n")
        f.write(",".join(names) + "\n")
        for k in range(len(t_ns)):
            vals = [str(int(t_ns[k]))] + [f"{x:.15g}" for x in (*sigma[k], *omega[k], *r[k], *speeds[k], *u[k])]
            f.write(",".join(vals) + "\n")
    with open(a.map, "w") as f:
        f.write(MAP.replace("columns:\n", "columns:\n  comment: \"#\"\n", 1))
    rows = ", ".join("[" + ", ".join(f"{v:.10g}" for v in row) + "]" for row in J_HUB)
    axes = ", ".join("[" + ", ".join(f"{v:.10g}" for v in g) + "]" for g in GS)
    with open(a.model, "w") as f:
        f.write(f"inertia_kg_m2: [{rows}]\nwheels:\n  spin_axes: [{axes}]\n  inertia_kg_m2: {J_S}\n"
                "  max_torque_Nm: 0.02\n  max_speed_rad_s: 1047.2\neffects: []\n")
    print(f"wrote {a.out} ({len(t_ns)} rows), {a.map}, {a.model}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
