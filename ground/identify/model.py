"""Model files of `groundsim identify`: read with flightsw.configschema, write back with effects.

Wheel level (the issue's format)::

    wheel:
      command_mode: velocity            # or: current
      inertia_kg_m2: 8.1e-5
      torque_constant_Nm_per_A: 0.0525
      velocity_loop_time_constant_s: 0.05
      effects: []                       # [{name, wheel (1-based or null), parameters: {...}}]

Spacecraft level: the satellite file (ground/satellite.py: inertia_kg_m2, wheels, initial)
plus an optional ``effects:`` list of the same form. Unknown keys, bad effect names, wrong
parameter keys -> :class:`ConfigError` naming the file, the key path and the line.
"""
from __future__ import annotations

import copy
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Optional

import yaml

from flightsw.configschema import ConfigError, build, read_yaml, rng, to_dict
from ground.identify.effects import check_effect
from ground.satellite import InitialStateConfig, SatelliteConfig, WheelArrayConfig


@dataclass(frozen=True)
class EffectSpec:
    name: str
    wheel: Optional[int] = None
    parameters: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class WheelModel:
    command_mode: Literal["velocity", "current"]
    inertia_kg_m2: float = field(metadata=rng(gt=0))
    torque_constant_Nm_per_A: float = field(metadata=rng(gt=0))
    velocity_loop_time_constant_s: float = field(default=0.05, metadata=rng(gt=0))
    effects: tuple[EffectSpec, ...] = ()
    # logging conventions the model states (not fitted then): ground/identify/conventions.py
    conventions: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class WheelModelFile:
    wheel: WheelModel


@dataclass(frozen=True)
class SpacecraftModel:
    inertia_kg_m2: tuple[tuple[float, float, float], tuple[float, float, float],
                         tuple[float, float, float]]
    wheels: WheelArrayConfig
    initial: InitialStateConfig = InitialStateConfig()
    effects: tuple[EffectSpec, ...] = ()
    # discovered terms the model declares (ground/identify/discovered_spacecraft.py)
    discovered: tuple[EffectSpec, ...] = ()
    # logging conventions the model states (e.g. wheel_speed: relative | inertial)
    conventions: dict[str, Any] = field(default_factory=dict)

    def validate(self):
        # the satellite file's own checks (symmetric positive definite inertia, ...)
        SatelliteConfig(self.inertia_kg_m2, self.wheels, self.initial).validate()

    @property
    def n_wheels(self) -> int:
        return len(self.wheels.spin_axes)


def _spacecraft_cls():
    return SpacecraftModel


@dataclass(frozen=True)
class LoadedModel:
    level: str                 # "wheel" | "spacecraft"
    path: str
    config: Any                # WheelModel or SpacecraftModel
    raw: dict                  # the parsed YAML (to write back with the effects added)


def _line(raw, *keys):
    node, line = raw, None
    for k in keys:
        lines = getattr(node, "lines", None)
        if isinstance(node, dict):
            if lines and k in lines:
                line = lines[k]
            node = node.get(k)
        elif isinstance(node, list) and isinstance(k, int) and k < len(node):
            node = node[k]
        else:
            break
    return line


# PyYAML follows YAML 1.1, where a float needs a dot: 8e-5 is read as the string "8e-5".
# A person writing 8e-5 means the number.
_YAML11_MISSED_FLOAT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def _numbers_as_meant(node):
    """Replace, in place, strings that are numbers in exponent form without a dot."""
    if isinstance(node, dict):
        for k in list(node):
            v = node[k]
            if isinstance(v, str) and _YAML11_MISSED_FLOAT.fullmatch(v.strip()):
                node[k] = float(v)
            else:
                _numbers_as_meant(v)
    elif isinstance(node, list):
        for i, v in enumerate(node):
            if isinstance(v, str) and _YAML11_MISSED_FLOAT.fullmatch(v.strip()):
                node[i] = float(v)
            else:
                _numbers_as_meant(v)
    return node


def load_model(path: str | Path, n_wheels: int | None = None) -> LoadedModel:
    """Read a wheel- or spacecraft-level model file. Raises ConfigError (file, key, line)."""
    path = str(path)
    try:
        Path(path).read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(path, "", f"not UTF-8 text (byte offset {e.start})") from None
    except OSError:
        pass                     # read_yaml names a missing file
    raw = _numbers_as_meant(read_yaml(path))
    if not isinstance(raw, dict):
        raise ConfigError(path, "", "a model file must be a mapping (wheel: ... or a satellite file)")
    if "wheel" in raw:
        cfg = build(WheelModelFile, raw, path).wheel
        level, effects_raw, prefix = "wheel", (raw["wheel"] or {}).get("effects") or [], ("wheel",)
    else:
        cfg = build(_spacecraft_cls(), raw, path)
        level, effects_raw, prefix = "spacecraft", raw.get("effects") or [], ()
        n_wheels = cfg.n_wheels
    for i, e in enumerate(cfg.effects):
        where = ".".join(prefix + ("effects",)) + f"[{i}]"
        msg = check_effect(level, e.name, e.wheel, e.parameters, n_wheels, where)
        if msg is not None:
            key, _, reason = msg.partition(": ")
            line = _line(raw, *prefix, "effects", i, "name") if i < len(effects_raw) else None
            raise ConfigError(path, key, reason, line)
    if level == "spacecraft":
        from ground.identify.discovered_spacecraft import check
        for i, e in enumerate(cfg.discovered):
            msg = check(e.name, e.parameters)
            if msg is not None:
                key, _, reason = msg.partition(": ")
                raise ConfigError(path, f"discovered[{i}].{key}", reason,
                                  _line(raw, "discovered", i, "name"))
    return LoadedModel(level, path, cfg, raw)


def check_wheel_numbers(model: LoadedModel, n_wheels: int) -> None:
    """Effects declared for a wheel the log does not have -> ConfigError."""
    prefix = "wheel.effects" if model.level == "wheel" else "effects"
    for i, e in enumerate(model.config.effects):
        if e.wheel is not None and e.wheel > n_wheels:
            raise ConfigError(model.path, f"{prefix}[{i}].wheel",
                              f"wheel {e.wheel} does not exist (the log has wheels 1..{n_wheels})")


def _plain(x):
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if hasattr(x, "item"):
        return x.item()
    return x


def model_with_effects(model: LoadedModel, found: list[dict], discovered: list[dict] = ()) -> dict:
    """The input model (as a plain mapping) with the found effects appended to its effects
    (and, spacecraft level, the declarable discovered terms to its ``discovered``)."""
    out = _plain(copy.deepcopy(dict(model.raw)))
    new = [{"name": e["name"], "wheel": e["wheel"], "parameters": _plain(e["parameters"])}
           for e in found]
    if model.level == "wheel":
        w = out.setdefault("wheel", {})
        w["effects"] = list(w.get("effects") or []) + new
    else:
        out["effects"] = list(out.get("effects") or []) + new
        if discovered:
            out["discovered"] = list(out.get("discovered") or []) + [
                {"name": e["name"], "parameters": _plain(e["parameters"])} for e in discovered]
    return out


def dump_yaml(data: dict) -> str:
    return yaml.safe_dump(_plain(data), sort_keys=False, default_flow_style=None)


__all__ = ["EffectSpec", "WheelModel", "LoadedModel", "load_model", "model_with_effects",
           "check_wheel_numbers", "dump_yaml", "to_dict"]
