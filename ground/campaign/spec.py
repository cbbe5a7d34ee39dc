"""Campaign SPEC files: which scenario, how many runs, what varies, what counts as success.

Format (YAML, validated with :mod:`flightsw.configschema`; every problem is a ``ConfigError``
naming the file, the key path and the line, raised before any run starts)::

    name: case1-robustness
    description: ...
    scenario: journal-case1          # shipped scenario name, or a path (relative to this file)
    mode: mil                        # mil (default) | sil
    runs: 200
    seed: 20261215                   # campaign seed: run k's draws come from (seed, k) alone
    time_limit_s: 600                # wall-time limit of one run (failed beyond it)
    baseline: false                  # also run the non-adaptive baseline in each run (2x cost)
    sensor_seed: per_run             # per_run (drawn from (seed, k)) or an integer. SIL's
                                     # sensor noise seed; MIL has perfect state knowledge and
                                     # no noise, so there it is recorded and has no effect.
    emulator: builtin                # SIL: builtin or an emulator truth YAML (emulator.* keys)
    parameters:                      # dotted key -> distribution
      fault_injection[0].wheel: {dist: choice, values: [1, 2, 3, 4]}
      fault_injection[0].value: {dist: uniform, low: 0.0, high: 0.9}
      satellite.initial.omega_rad_s: {dist: normal, mean: 0.0, std: 0.005}   # one draw per axis
      satellite.inertia_kg_m2: {dist: uniform, low: 0.9, high: 1.1, apply: scale}
      controller.K: {dist: fixed, value: 0.4}
      fault_injection[0].start_s: {dist: grid, values: [1000, 1440, 1700]}   # a full factorial: see below
      emulator.parameters.coulomb_friction_Nm: {dist: uniform, low: 0, high: 1e-4}   # SIL only
    criteria:                        # name -> "METRIC OP NUMBER" over metrics.json keys
      degraded_converged: "degraded_within_0p05_time_s < 2000"
      healthy_error_below_2pct: "mean_error_healthy_pct < 2"
    cluster: {kind: slurm, jobs: 4, cores: 1, memory: 2GB, walltime: "01:00:00", queue: ...}

Dotted keys name a value of the *resolved* scenario: the scenario file with its satellite
inlined (``satellite.*``) and every default filled in, so ``controller.k_icl`` exists even when
the file leaves it out. The controller's model keys (inertia, spin axes, ...) are resolved from
the base satellite once: varying ``satellite.inertia_kg_m2`` varies the truth, not the
controller's model (a robustness campaign), unless ``controller.inertia_kg_m2`` is varied too.
``grid`` is a full factorial over its values instead of a draw: run k takes value
``(k // stride) % len(values)``, stride the product of the lengths of the grid parameters
listed before it (so runs = the product of the lengths covers every combination once).
``emulator.*`` names the emulator truth (SIL only). A list-valued key with ``apply: set`` and a
``uniform``/``normal`` distribution gets one draw per element; ``apply: scale``/``add`` use one
draw for the whole value (``per_element: true`` changes that). ``choice`` and ``fixed`` set the
value as given. A criterion whose metric is null (e.g. never converged) is not met.
"""
from __future__ import annotations

import copy
import hashlib
import json
import math
import re
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Optional, Union

import numpy as np

from flightsw.configschema import ConfigError, build, read_yaml, rng, to_dict

OPS = {"<": lambda a, b: a < b, "<=": lambda a, b: a <= b, ">": lambda a, b: a > b,
       ">=": lambda a, b: a >= b, "==": lambda a, b: a == b, "!=": lambda a, b: a != b}
_CRIT_RE = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?\s*(<=|>=|==|!=|<|>)\s*(\S+)\s*$")
_KEY_RE = re.compile(r"[^.\[\]]+|\[\d+\]")


@dataclass(frozen=True)
class ParameterConfig:
    dist: Literal["uniform", "normal", "choice", "fixed", "grid"]
    low: Optional[float] = None
    high: Optional[float] = None
    mean: Optional[float] = None
    std: Optional[float] = None
    values: tuple[Any, ...] = ()
    value: Any = None
    apply: Literal["set", "scale", "add"] = "set"
    per_element: Optional[bool] = None

    def validate(self):
        need = {"uniform": ("low", "high"), "normal": ("mean", "std"), "choice": ("values",),
                "fixed": ("value",), "grid": ("values",)}[self.dist]
        for k in ("low", "high", "mean", "std", "values", "value"):
            given = getattr(self, k) not in (None, ())
            if k in need and not given:
                raise ValueError(f"{k}: missing required key for dist {self.dist}")
            if k not in need and given:
                raise ValueError(f"{k}: not a key of dist {self.dist} (keys: {', '.join(need)})")
        if self.dist == "uniform" and not self.high >= self.low:
            raise ValueError(f"high: the width high - low must not be negative "
                             f"(low {self.low}, high {self.high})")
        if self.dist == "normal" and not self.std >= 0:
            raise ValueError(f"std: the width std must not be negative, got {self.std}")
        if self.apply != "set" and self.dist in ("choice", "fixed", "grid"):
            for v in (self.values or (self.value,)):
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise ValueError(f"apply: {self.apply} needs numbers, got {v!r}")


@dataclass(frozen=True)
class ClusterConfig:
    """A dask-jobqueue cluster (``--scheduler jobqueue``); other keys go to the cluster class."""
    kind: Literal["slurm", "pbs"]
    jobs: int = field(default=1, metadata=rng(ge=1))
    cores: int = field(default=1, metadata=rng(ge=1))
    processes: int = field(default=1, metadata=rng(ge=1))
    memory: str = "2GB"
    walltime: str = "01:00:00"
    queue: Optional[str] = None
    account: Optional[str] = None
    job_extra_directives: tuple[str, ...] = ()
    job_script_prologue: tuple[str, ...] = ()


@dataclass(frozen=True)
class CampaignFile:
    name: str
    scenario: str
    runs: int = field(metadata=rng(ge=1, le=1_000_000))
    seed: int = field(metadata=rng(ge=0))
    description: str = ""
    mode: Literal["mil", "sil"] = "mil"
    time_limit_s: float = field(default=3600.0, metadata=rng(gt=0))
    baseline: bool = False
    sensor_seed: Union[int, str] = "per_run"
    emulator: str = "builtin"
    parameters: dict[str, ParameterConfig] = field(default_factory=dict)
    criteria: dict[str, str] = field(default_factory=dict)
    cluster: Optional[ClusterConfig] = None

    def validate(self):
        if isinstance(self.sensor_seed, str) and self.sensor_seed != "per_run":
            raise ValueError(f"sensor_seed: per_run or an integer, got {self.sensor_seed!r}")
        if not re.fullmatch(r"[A-Za-z0-9_.-]+", self.name):
            raise ValueError(f"name: letters, digits, '_', '.', '-' only, got {self.name!r}")


@dataclass(frozen=True)
class Criterion:
    name: str
    metric: str
    index: Optional[int]
    op: str
    threshold: float
    text: str

    def met(self, metrics: dict | None) -> bool:
        v = (metrics or {}).get(self.metric)
        if self.index is not None:
            v = v[self.index] if isinstance(v, list) and self.index < len(v) else None
        if v is None or isinstance(v, (list, dict, str)) or not math.isfinite(float(v)):
            return False
        return bool(OPS[self.op](float(v), self.threshold))


@dataclass
class Campaign:
    """A validated SPEC: the file, the resolved base data and the parsed criteria."""
    file: CampaignFile
    source: str
    scenario_path: str
    base_scenario: dict          # resolved scenario data (satellite inlined, defaults filled)
    base_emulator: dict | None   # resolved emulator truth data (SIL) or None
    criteria: tuple[Criterion, ...]
    fingerprint: str             # hash of everything that decides the runs' results

    @property
    def varied(self) -> list[str]:
        return [k for k, p in self.file.parameters.items() if p.dist != "fixed"]


# -- dotted keys ---------------------------------------------------------------------------

def split_key(key: str) -> list:
    parts = []
    for p in _KEY_RE.findall(key):
        parts.append(int(p[1:-1]) if p.startswith("[") else p)
    return parts


def get_path(data, parts):
    node = data
    for i, p in enumerate(parts):
        if isinstance(p, int):
            if not isinstance(node, list) or p >= len(node):
                where = "".join(f"[{q}]" if isinstance(q, int) else f".{q}" for q in parts[:i]).lstrip(".")
                n = len(node) if isinstance(node, list) else 0
                raise KeyError(f"{where or '<root>'} has {n} element(s), no [{p}]")
            node = node[p]
        else:
            if not isinstance(node, dict) or p not in node:
                known = ", ".join(sorted(node)) if isinstance(node, dict) else "not a mapping"
                raise KeyError(f"no key {p!r} here (known: {known})")
            node = node[p]
    return node


def set_path(data, parts, value) -> None:
    node = get_path(data, parts[:-1]) if len(parts) > 1 else data
    node[parts[-1]] = value


def _check_key_text(key: str) -> bool:
    return "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in split_key(key)).lstrip(".") == key


def _sample_metrics() -> dict:
    """The metrics of a 4-wheel, 3-sample series (ground.report): which keys a run has, and
    what kind of value each holds."""
    from ground.report import compute_metrics
    from ground.timeseries import TimeSeries
    ts = TimeSeries(4, 3)
    z = np.zeros(4); x = np.zeros(10)
    for k in range(3):
        ts.record(float(k), 0.0, x, np.zeros(3), np.zeros(3), z, z, np.ones(4), np.ones(4), 0.0, 0.0,
                  np.zeros(3))
    return compute_metrics(ts, 1e-7, 0.0, [], 2.0, None, 0.02)


def criteria_metric_keys() -> set[str]:
    """The metrics.json keys one run produces."""
    return set(_sample_metrics()) | {"wall_time_s", "realtime_ratio"}


def _metric_shape(metric: str, n_wheels: int):
    """What a run's ``metric`` holds: ("list", length) for a per-wheel (or fixed-length) list,
    ("number", None) for a number, (None, None) when the 4-wheel sample run does not tell."""
    v = _sample_metrics().get(metric)
    if isinstance(v, (list, tuple)):
        return "list", (n_wheels if len(v) == 4 else len(v))
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return "number", None
    return None, None


def _check_criterion(path, name: str, line, metric: str, idx, thr: float, n_wheels: int) -> None:
    """A criterion a run can meet: a finite threshold, an index into a list metric within its
    length (a wheel of this scenario), no index on a number, an index on a list."""
    where = f"criteria.{name}"
    if not math.isfinite(thr):
        raise ConfigError(path, where, f"threshold must be a finite number, got {thr} (never met)", line)
    kind, length = _metric_shape(metric, n_wheels)
    if kind == "list" and idx is None:
        raise ConfigError(path, where, f"{metric} is a list of {length}: name one, {metric}[0..{length - 1}]", line)
    if kind == "list" and not 0 <= idx < length:
        raise ConfigError(path, where, f"{metric}[{idx}]: {metric} has {length} entries "
                          f"(indices 0..{length - 1}; the scenario has {n_wheels} wheels)", line)
    if kind == "number" and idx is not None:
        raise ConfigError(path, where, f"{metric} is a number, not a list: drop [{idx}]", line)


def _check_first_run(camp) -> None:
    """Run 0's scenario must build (a SPEC whose draws cannot is refused before any run)."""
    from ground.scenario import build_scenario
    try:
        scen, _, _, _ = draw_run(camp, 0)
        build_scenario(scen, f"{camp.source} run 0")
    except ConfigError as e:
        raise ConfigError(camp.source, "parameters", f"run 0 cannot be built: {e.key}: {e.reason}") from None
    except (ValueError, TypeError, KeyError, IndexError) as e:
        raise ConfigError(camp.source, "parameters", f"run 0 cannot be built: {type(e).__name__}: {e}") from None


# -- loading -------------------------------------------------------------------------------

def resolved_scenario_data(sc) -> dict:
    """Everything the run builds from, as plain data (round-trips through build_scenario)."""
    d = to_dict(sc.file)
    d["satellite"] = to_dict(sc.satellite)
    d["controller"] = to_dict(sc.controller)
    return d


def _line(data, key):
    return getattr(data, "lines", {}).get(key) if isinstance(data, dict) else None


def load_campaign(path: str | Path) -> Campaign:
    from ground.scenario import build_scenario, resolve

    path = Path(path)
    data = read_yaml(path)
    cf = build(CampaignFile, data, path)
    params_data = data.get("parameters") or {}
    # the base scenario: shipped name or a path relative to the SPEC file
    scen = cf.scenario
    p = Path(scen)
    if (p.suffix in (".yaml", ".yml") or "/" in scen) and not p.is_absolute():
        cand = path.resolve().parent / p
        scen_path = cand if cand.exists() else p
    else:
        try:
            scen_path = resolve(scen)
        except ConfigError as e:
            raise ConfigError(path, "scenario", e.reason, _line(data, "scenario")) from None
    sc = build_scenario(read_yaml(scen_path), scen_path)     # its own errors name its file
    base = resolved_scenario_data(sc)
    emu = None
    if cf.mode == "sil":
        emu = _resolved_emulator(cf, path, data)
    for key, pc in cf.parameters.items():
        line = _line(params_data, key)
        where = f"parameters.{key}"
        if not _check_key_text(key):
            raise ConfigError(path, where, "malformed dotted key (a.b[2].c)", line)
        parts = split_key(key)
        target = base
        if parts[0] == "emulator":
            if emu is None:
                raise ConfigError(path, where, "emulator.* keys need mode: sil (MIL has no emulated drives)",
                                  line)
            target, parts = emu, parts[1:]
            if not parts:
                raise ConfigError(path, where, "names the whole emulator truth, not a value in it", line)
        try:
            cur = get_path(target, parts)
        except KeyError as e:
            if parts and parts[-1] != "parameters" and len(parts) >= 2 and parts[-2] == "parameters":
                # a free-form parameters mapping (emulator/effect parameters): the key may be new
                try:
                    holder = get_path(target, parts[:-1])
                except KeyError:
                    holder = None
                if isinstance(holder, dict):
                    continue
            raise ConfigError(path, where, f"no such key in the {'emulator truth' if target is emu else 'scenario'}"
                              f" {scen_path if target is base else cf.emulator}: {e.args[0]}", line) from None
        if isinstance(cur, dict):
            raise ConfigError(path, where, "names a whole section, not a value", line)
        if pc.apply != "set" or pc.dist in ("uniform", "normal"):
            flat = np.asarray(cur, dtype=object).ravel() if isinstance(cur, list) else [cur]
            for v in flat:
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise ConfigError(path, where, f"dist {pc.dist} / apply {pc.apply} needs a numeric value, "
                                      f"the scenario holds {cur!r}", line)
    crits = []
    crit_data = data.get("criteria") or {}
    known = criteria_metric_keys()
    for name, text in cf.criteria.items():
        line = _line(crit_data, name)
        m = _CRIT_RE.match(text)
        if not m:
            raise ConfigError(path, f"criteria.{name}", f"expected 'METRIC OP NUMBER' (OP one of "
                              f"{' '.join(OPS)}), got {text!r}", line)
        metric, idx, op, num = m.groups()
        if metric not in known:
            raise ConfigError(path, f"criteria.{name}", f"{metric!r} is not a metrics.json key "
                              f"(known: {', '.join(sorted(known))})", line)
        try:
            thr = float(num)
        except ValueError:
            raise ConfigError(path, f"criteria.{name}", f"threshold {num!r} is not a number", line) from None
        idx = None if idx is None else int(idx)
        _check_criterion(path, name, line, metric, idx, thr, sc.satellite.G().shape[1])
        crits.append(Criterion(name, metric, idx, op, thr, text.strip()))
    # the fingerprint: what decides the runs (a resume with a changed SPEC would mix campaigns)
    spec_d = {k: v for k, v in to_dict(cf).items() if k not in ("cluster", "description")}   # not the results
    fp_src = json.dumps({"spec": spec_d, "base": base, "emulator": emu}, sort_keys=True, default=str)
    fp = hashlib.sha256(fp_src.encode()).hexdigest()[:16]
    camp = Campaign(file=cf, source=str(path), scenario_path=str(scen_path), base_scenario=base,
                    base_emulator=emu, criteria=tuple(crits), fingerprint=fp)
    _check_first_run(camp)
    return camp


def _resolved_emulator(cf: CampaignFile, path: Path, data) -> dict:
    from ground.drives.epos4.emulator import EmulatorTruthConfig
    if cf.emulator == "builtin":
        return to_dict(EmulatorTruthConfig())
    p = Path(cf.emulator)
    if not p.is_absolute():
        p = path.resolve().parent / p
    return to_dict(build(EmulatorTruthConfig, read_yaml(p), p))


# -- drawing run k ------------------------------------------------------------------------

def run_rng(seed: int, k: int, key: str) -> np.random.Generator:
    """The generator of one parameter of run k: (campaign seed, k, key) alone decide it, so
    adding a parameter to a SPEC does not change the draws of the others."""
    return np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(k, zlib.crc32(key.encode()))))


def _draw(pc: ParameterConfig, g: np.random.Generator, shape, grid_index: int = 0):
    if pc.dist == "grid":
        return copy.deepcopy(pc.values[grid_index % len(pc.values)])
    if pc.dist == "fixed":
        return copy.deepcopy(pc.value)
    if pc.dist == "choice":
        return copy.deepcopy(pc.values[int(g.integers(len(pc.values)))])
    size = shape if shape else None
    if pc.dist == "uniform":
        v = g.uniform(pc.low, pc.high, size=size)
    else:
        v = g.normal(pc.mean, pc.std, size=size)
    return v.tolist() if size else float(v)


def _apply_numeric(cur, draw, op):
    a = np.asarray(cur, dtype=float)
    out = a * np.asarray(draw, dtype=float) if op == "scale" else a + np.asarray(draw, dtype=float)
    return out.tolist() if isinstance(cur, list) else float(out)


def draw_run(camp: Campaign, k: int):
    """Run k's scenario data, emulator data, sensor seed and its parameter columns."""
    cf = camp.file
    scen = copy.deepcopy(camp.base_scenario)
    emu = copy.deepcopy(camp.base_emulator)
    cols: dict[str, Any] = {}
    stride = 1                                   # grid parameters: a full factorial, in SPEC order
    for key, pc in cf.parameters.items():
        grid_index = 0
        if pc.dist == "grid":
            grid_index = (k // stride) % len(pc.values)
            stride *= len(pc.values)
        parts = split_key(key)
        target = scen
        if parts[0] == "emulator":
            target, parts = emu, parts[1:]
        try:
            cur = get_path(target, parts)
        except KeyError:
            cur = None                           # a new free-form parameters entry
        shape = np.shape(cur) if isinstance(cur, list) else ()
        g = run_rng(cf.seed, k, key)
        if pc.apply == "set":
            per = pc.per_element if pc.per_element is not None else True
            v = _draw(pc, g, shape if (per and pc.dist in ("uniform", "normal")) else (), grid_index)
            if shape and pc.dist in ("uniform", "normal") and not per:
                v = np.full(shape, v).tolist()
            new = v
            label = key
        else:
            per = bool(pc.per_element)
            v = _draw(pc, g, shape if per else (), grid_index)
            new = _apply_numeric(cur, v, pc.apply)
            label = f"{key}:{pc.apply}"
        set_path(target, parts, new)
        if isinstance(v, list):
            for idx, e in np.ndenumerate(np.asarray(v, dtype=object)):
                cols[label + "".join(f"[{i}]" for i in idx)] = e
        else:
            cols[label] = v
    if cf.sensor_seed == "per_run":
        sensor_seed = int(run_rng(cf.seed, k, "sensor_seed").integers(0, 2 ** 31 - 1))
    else:
        sensor_seed = int(cf.sensor_seed)
    scen["baseline"] = cf.baseline
    return scen, emu, sensor_seed, cols
