"""The emulator's truth: the truth-file config (what each emulated wheel really is, and the
faults it injects by itself) and the truth log (what each wheel really did, one row per SYNC).

Never given to the flight software: :mod:`ground.drives.epos4.emulator` and the ground
read it (``load_truth``, ``read_truth_log``).
"""
from __future__ import annotations

import dataclasses
import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

import numpy as np

from flightsw.configschema import ConfigError, build, read_yaml, rng
from ground.drives.epos4.physics import DeliveredRows, WheelTruth


# ---- truth file --------------------------------------------------------------------------

@dataclass(frozen=True)
class EffectSpec:
    """An effect of the table (flightsw/effects.py, layer ``emulator``): its name and keys are
    checked by ``WheelTruth.from_effects``; a key left out keeps the preset's value."""
    name: str
    parameters: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class NodeTruthConfig:
    node_id: int = field(metadata=rng(ge=1, le=127))
    preset: Optional[Literal["ec60_flat", "ec60_flat_faithful", "ideal"]] = None     # None: the file's preset
    effects: tuple[EffectSpec, ...] = ()
    parameters: dict[str, float] = field(default_factory=dict)   # WheelTruth fields by name
    initial_speed_rad_s: float = 0.0


@dataclass(frozen=True)
class FaultEventConfig:
    """A fault the emulator injects by itself when its clock reaches ``at_s`` (scenario tests).

    kinds: ``silent`` (the node neither receives nor sends: a cut cable), ``fault`` (EMCY
    ``code`` and Fault state; ``persistent`` refuses fault reset), ``overcurrent`` (trip,
    EMCY 0x2310), ``bus_off`` (for ``duration_s``), ``recover`` (silent off, persistent cause
    cleared).

    Physically induced wheel failures (they act on the wheel and drive, never on the
    command, and send no EMCY unless a real EPOS4 would):
    ``torque_constant_loss`` (winding / magnet fault: the motor makes ``fraction`` of the
    nominal torque per ampere; the drive does not know), ``current_limit`` (the output current
    limit becomes ``limit_A``, as a write of 0x3001:02 would set it; the drive shows
    statusword bit 11 "internal limit active" while it clips), ``drag`` (a brake: Coulomb
    ``torque_Nm`` plus ``coefficient_Nm_s_per_rad`` · Ω against the motion, on top of the
    friction), ``power_stage_off`` (the power stage is disabled, as by the STO input: state
    Switch on disabled without the voltage bit, no EMCY, the wheel coasts; it refuses to
    switch on until ``recover``).
    """
    at_s: float = field(metadata=rng(ge=0))
    node_id: int = field(metadata=rng(ge=1, le=127))
    kind: Literal["silent", "fault", "overcurrent", "bus_off", "recover",
                  "torque_constant_loss", "current_limit", "drag", "power_stage_off"]
    code: int = field(default=0x1000, metadata=rng(ge=0, le=0xFFFF))
    persistent: bool = False
    duration_s: float = field(default=1.0, metadata=rng(gt=0))
    fraction: float = field(default=1.0, metadata=rng(ge=0, le=10))        # torque_constant_loss
    limit_A: float = field(default=5.0, metadata=rng(ge=0))                 # current_limit
    torque_Nm: float = field(default=0.0, metadata=rng(ge=0))               # drag
    coefficient_Nm_s_per_rad: float = field(default=0.0, metadata=rng(ge=0))   # drag


@dataclass(frozen=True)
class EmulatorTruthConfig:
    """The emulator's own truth (never given to the flight software).

    ``truth_log``: a CSV the emulator writes (relative paths: to the working directory), one
    row per SYNC: ``t_s`` and per node ``tau_body_N`` (mean torque the wheel put on the body,
    −J Ω̇, over the SYNC period, N·m), ``tau_motor_N`` (mean motor-torque reaction −s K_t i),
    ``omega_N`` (true rotor speed, rad/s), ``scale_N`` (torque per ampere relative to nominal),
    ``ilim_N`` (output current limit, A), ``state_N`` (CiA 402 state number).
    """
    preset: Literal["ec60_flat", "ec60_flat_faithful", "ideal"] = "ec60_flat"
    effects: tuple[EffectSpec, ...] = ()          # for every node
    parameters: dict[str, float] = field(default_factory=dict)
    nodes: tuple[NodeTruthConfig, ...] = ()
    events: tuple[FaultEventConfig, ...] = ()     # faults injected at given times
    seed: int = 0
    dt_s: float = field(default=1e-3, metadata=rng(gt=0, le=1e-3))
    truth_log: Optional[str] = None


def _truth_from(preset, effects, params, file, path) -> WheelTruth:
    base = {"ec60_flat": WheelTruth.ec60_flat, "ec60_flat_faithful": WheelTruth.ec60_flat_faithful}.get(
        preset, WheelTruth)()
    known = {f.name for f in dataclasses.fields(WheelTruth)}
    for k in params:
        if k not in known:
            raise ConfigError(file, f"{path}parameters.{k}", f"unknown wheel parameter (known: {', '.join(sorted(known))})")
    try:
        base = dataclasses.replace(base, **params)
        return WheelTruth.from_effects(base, [{"name": e.name, "parameters": e.parameters} for e in effects])
    except ValueError as e:
        raise ConfigError(file, path.rstrip(".") or "effects", str(e)) from None


def load_truth(path, node_ids) -> tuple[dict[int, WheelTruth], dict[int, float], EmulatorTruthConfig]:
    """Read an emulator truth YAML: (truth per node, initial speed per node, config)."""
    cfg = build(EmulatorTruthConfig, read_yaml(path), path)
    return truth_from_config(cfg, node_ids, path)


def truth_from_config(cfg: EmulatorTruthConfig, node_ids, file=None):
    by_node = {}
    for i, n in enumerate(cfg.nodes):
        if n.node_id in by_node:
            raise ConfigError(file, f"nodes[{i}].node_id", f"duplicate node id {n.node_id}")
        if n.node_id not in node_ids:
            raise ConfigError(file, f"nodes[{i}].node_id", f"node {n.node_id} is not on the bus {list(node_ids)}")
        by_node[n.node_id] = (i, n)
    truths, speeds = {}, {}
    for nid in node_ids:
        if nid in by_node:
            i, n = by_node[nid]
            truths[nid] = _truth_from(n.preset or cfg.preset, cfg.effects + n.effects,
                                      {**cfg.parameters, **n.parameters}, file, f"nodes[{i}].")
            speeds[nid] = n.initial_speed_rad_s
        else:
            truths[nid] = _truth_from(cfg.preset, cfg.effects, cfg.parameters, file, "")
            speeds[nid] = 0.0
    return truths, speeds, cfg



# ---- the truth log -----------------------------------------------------------------------

class TruthLog:
    """What each wheel really did, one row per SYNC (see EmulatorTruthConfig.truth_log).

    Rows go to a preallocated block, written to the CSV when it is full and at close()."""

    FIELDS = ("tau_body", "tau_motor", "omega", "scale", "ilim", "state")
    BLOCK = 1024

    def __init__(self, path, node_ids):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.node_ids = list(node_ids)
        n = len(self.node_ids)
        self.columns = ["t_s"] + [f"{f}_{nid}" for f in self.FIELDS for nid in self.node_ids]
        self._buf = np.zeros((self.BLOCK, 1 + len(self.FIELDS) * n))
        self._buf_addr = self._buf.ctypes.data
        self._row_bytes = self._buf.strides[0]
        self._delivered: Optional[DeliveredRows] = None
        self._rows = 0
        self._fh = open(self.path, "w")
        self._fh.write(",".join(self.columns) + "\n")

    def record(self, t_s: float, nodes) -> None:
        row = self._buf[self._rows]
        row[0] = t_s
        n = len(self.node_ids)
        if self._delivered is None:          # a node's physics is made once, with the node
            self._delivered = DeliveredRows([nodes[nid].physics for nid in self.node_ids])
        # take_delivered, speed, torque scale, current limit of every wheel: one numba call
        self._delivered.fill(self._buf_addr + self._rows * self._row_bytes)
        for j, nid in enumerate(self.node_ids):
            row[1 + 5 * n + j] = float(int(nodes[nid].state))
        self._rows += 1
        if self._rows == self.BLOCK:
            self.flush()

    def flush(self) -> None:
        if self._rows and not self._fh.closed:
            # what np.savetxt(fmt="%.9g", delimiter=",") writes, in one % operation for the block
            cols = self._buf.shape[1]
            line = ",".join(["%.9g"] * cols) + "\n"
            self._fh.write((line * self._rows) % tuple(self._buf[:self._rows].ravel().tolist()))
            self._fh.flush()
        self._rows = 0

    def close(self) -> None:
        if not self._fh.closed:
            self.flush()
            self._fh.close()


def read_truth_log(path) -> dict:
    """The truth log as {column: array}."""
    with open(path) as fh:
        cols = fh.readline().strip().split(",")
        body = fh.read()
    if not body.strip():                     # header only (e.g. the process was killed before a flush)
        return {c: np.zeros(0) for c in cols}
    data = np.loadtxt(io.StringIO(body), delimiter=",", ndmin=2)
    return {c: data[:, k] for k, c in enumerate(cols)}
