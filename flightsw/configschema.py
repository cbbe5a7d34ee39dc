"""Generic YAML -> frozen dataclass validation.

One mechanism for every configuration file of the project (the flight service's YAML, the
satellite file, scenario files, emulator truth files, identification model files):

- a section is a frozen dataclass whose field types say what is accepted
  (float, int, bool, str, Literal[...], tuple[float, ...], tuple[tuple[float, ...], ...],
  nested dataclasses, tuples of nested dataclasses, Optional[...], dict[str, float]);
- range limits live in the field metadata: ``field(default=..., metadata=rng(gt=0))``;
- every error is a :class:`ConfigError` carrying the file, the key path and the reason,
  raised before anything moves.

``load(cls, path)`` reads a file, ``build(cls, data, file)`` validates an already-parsed
mapping (tests and scenario files use it).
"""
from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin

import yaml


class ConfigError(ValueError):
    """A configuration problem: file, key path (``a.b[2].c``) and reason."""

    def __init__(self, file: str | Path | None, key: str, reason: str, line: int | None = None):
        self.file = str(file) if file is not None else "<config>"
        self.key = key or "<root>"
        self.reason = reason
        self.line = line
        where = f"{self.file}:{line}" if line is not None else self.file
        super().__init__(f"{where}: {self.key}: {reason}")


def load_or_report(load, *args, **kwargs):
    """``load(*args, **kwargs)``; on ConfigError, ``error: FILE[:LINE]: KEY: REASON`` on stderr
    and None, for a command line that then exits 2 (``cfg = load_or_report(...)``,
    ``if cfg is None: return 2``)."""
    try:
        return load(*args, **kwargs)
    except ConfigError as e:
        import sys
        print(f"error: {e}", file=sys.stderr)
        return None


def rng(*, gt: float | None = None, ge: float | None = None, lt: float | None = None,
        le: float | None = None, length: int | None = None, unit_norm: bool = False,
        doc: str = "") -> dict:
    """Field metadata for range checks (applied to numbers and to every element of tuples)."""
    return {"gt": gt, "ge": ge, "lt": lt, "le": le, "length": length, "unit_norm": unit_norm,
            "doc": doc}


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else str(key)


class _Loader(yaml.SafeLoader):
    """SafeLoader that remembers the line of every mapping key (for error messages)."""


def _construct_mapping(loader, node, deep=False):
    mapping = {}
    lines = {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in mapping:
            raise ConfigError(getattr(loader, "name", None), str(key), "duplicate key",
                              key_node.start_mark.line + 1)
        mapping[key] = loader.construct_object(value_node, deep=deep)
        lines[key] = key_node.start_mark.line + 1
    return _LinedDict(mapping, lines)


class _LinedDict(dict):
    def __init__(self, data, lines):
        super().__init__(data)
        self.lines = lines


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


# every YAML file the tools read (configs, scenarios, emulator truths, campaign SPECs, models)
# is a few kB; these bound what a wrong or hostile file can cost before it is refused
MAX_YAML_BYTES = 16 * 2**20
MAX_YAML_NODES = 200_000         # nodes with every alias expanded (an alias bomb: 9**10)


def read_text_file(path: str | Path, max_bytes: int = MAX_YAML_BYTES, what: str = "file") -> str:
    """The UTF-8 text of a regular file of at most ``max_bytes``; ConfigError naming the file
    otherwise (missing, a device such as /dev/zero, a directory, too big, binary)."""
    import os
    import stat
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK)
    except FileNotFoundError:
        raise ConfigError(p, "", "file not found") from None
    except OSError as e:
        raise ConfigError(p, "", f"cannot read: {e.strerror}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = "a directory" if stat.S_ISDIR(st.st_mode) else "a device or pipe"
            raise ConfigError(p, "", f"not a regular {what} ({kind})")
        if st.st_size > max_bytes:
            raise ConfigError(p, "", f"{st.st_size} bytes: too large for a {what} (at most {max_bytes})")
        chunks, n = [], 0
        while True:
            b = os.read(fd, 1 << 20)
            if not b:
                break
            n += len(b)
            if n > max_bytes:
                raise ConfigError(p, "", f"more than {max_bytes} bytes: too large for a {what}")
            chunks.append(b)
    except OSError as e:
        raise ConfigError(p, "", f"cannot read: {e.strerror}") from None
    finally:
        os.close(fd)
    data = b"".join(chunks)
    if b"\0" in data:
        raise ConfigError(p, "", f"a binary file, not a text {what} (NUL byte at offset {data.index(0)})")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise ConfigError(p, "", f"not UTF-8 text (byte {e.start}): a binary file?") from None


def _expanded_nodes(node, memo: dict) -> int:
    """Nodes of the YAML graph counted as if every alias were a copy (shared nodes memoized)."""
    k = id(node)
    if k in memo:
        return memo[k]
    memo[k] = 1                      # (a recursive alias counts once)
    if isinstance(node, yaml.MappingNode):
        n = 1 + sum(_expanded_nodes(a, memo) + _expanded_nodes(b, memo) for a, b in node.value)
    elif isinstance(node, yaml.SequenceNode):
        n = 1 + sum(_expanded_nodes(v, memo) for v in node.value)
    else:
        n = 1
    memo[k] = n
    return n


def read_yaml(path: str | Path) -> Any:
    """Parse a YAML file, turning every failure into a ConfigError naming the file (also: not
    a regular text file, larger than MAX_YAML_BYTES, aliases expanding past MAX_YAML_NODES)."""
    p = Path(path)
    text = read_text_file(p, what="YAML file")
    try:
        loader = _Loader(text)
        loader.name = str(p)
        try:
            node = loader.get_single_node()
            if node is None:
                return None
            size = _expanded_nodes(node, {})
            if size > MAX_YAML_NODES:
                raise ConfigError(p, "", f"YAML aliases expand to {size} nodes (at most {MAX_YAML_NODES}): "
                                  "an alias bomb?")
            return loader.construct_document(node)
        finally:
            loader.dispose()
    except ConfigError:
        raise
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        raise ConfigError(p, "", f"malformed YAML: {getattr(e, 'problem', e)}", line) from None


def _check_range(value: float, meta: dict, file, path: str, line) -> None:
    if not math.isfinite(value):
        raise ConfigError(file, path, f"must be finite, got {value}", line)
    if meta.get("gt") is not None and not value > meta["gt"]:
        raise ConfigError(file, path, f"must be > {meta['gt']}, got {value}", line)
    if meta.get("ge") is not None and not value >= meta["ge"]:
        raise ConfigError(file, path, f"must be >= {meta['ge']}, got {value}", line)
    if meta.get("lt") is not None and not value < meta["lt"]:
        raise ConfigError(file, path, f"must be < {meta['lt']}, got {value}", line)
    if meta.get("le") is not None and not value <= meta["le"]:
        raise ConfigError(file, path, f"must be <= {meta['le']}, got {value}", line)


def _convert(tp, value, meta: dict, file, path: str, line):
    origin = get_origin(tp)
    args = get_args(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        non_none = [a for a in args if a is not type(None)]
        if value is None:
            if type(None) in args:
                return None
            raise ConfigError(file, path, "must not be null", line)
        if len(non_none) == 1:
            return _convert(non_none[0], value, meta, file, path, line)
        errors = []
        for a in non_none:
            try:
                return _convert(a, value, meta, file, path, line)
            except ConfigError as e:
                errors.append(e.reason)
        raise ConfigError(file, path, " / ".join(errors), line)
    if origin is Literal:
        if value not in args:
            raise ConfigError(file, path, f"must be one of {list(args)}, got {value!r}", line)
        return value
    if dataclasses.is_dataclass(tp):
        return build(tp, value, file, path)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(file, path, f"must be true or false, got {value!r}", line)
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(file, path, f"must be an integer, got {value!r}", line)
        _check_range(value, meta, file, path, line)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(file, path, f"must be a number, got {value!r}", line)
        value = float(value)
        _check_range(value, meta, file, path, line)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(file, path, f"must be a string, got {value!r}", line)
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(file, path, f"must be a list, got {value!r}", line)
        if meta.get("length") is not None and len(value) != meta["length"]:
            raise ConfigError(file, path, f"must have {meta['length']} elements, got {len(value)}", line)
        if len(args) == 2 and args[1] is Ellipsis:
            inner_meta = {k: v for k, v in meta.items() if k not in ("length", "unit_norm")}
            out = tuple(_convert(args[0], v, inner_meta, file, _join(path, i), line)
                        for i, v in enumerate(value))
        else:
            if len(value) != len(args):
                raise ConfigError(file, path, f"must have {len(args)} elements, got {len(value)}", line)
            out = tuple(_convert(a, v, meta, file, _join(path, i), line)
                        for i, (a, v) in enumerate(zip(args, value)))
        if meta.get("unit_norm"):
            for i, row in enumerate(out):
                nrm = math.sqrt(sum(x * x for x in row)) if isinstance(row, tuple) else abs(row)
                if abs(nrm - 1.0) > 1e-3:
                    raise ConfigError(file, _join(path, i), f"must be a unit vector, norm is {nrm:.6f}", line)
        return out
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(file, path, f"must be a mapping, got {value!r}", line)
        kt, vt = args
        return {_convert(kt, k, {}, file, _join(path, str(k)), line):
                _convert(vt, v, meta, file, _join(path, str(k)), line) for k, v in value.items()}
    raise TypeError(f"unsupported config field type {tp!r} at {path}")


def build(cls, data: Any, file: str | Path | None = None, path: str = ""):
    """Validate ``data`` (a mapping) into the frozen dataclass ``cls``."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(file, path, f"must be a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    lines = getattr(data, "lines", {})
    for key in data:
        if key not in fields:
            raise ConfigError(file, _join(path, key),
                              f"unknown key (known: {', '.join(sorted(fields))})", lines.get(key))
    kwargs = {}
    for name, f in fields.items():
        fpath = _join(path, name)
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(file, fpath, "missing required key")
            continue
        kwargs[name] = _convert(hints[name], data[name], dict(f.metadata), file, fpath, lines.get(name))
    try:
        obj = cls(**kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as e:
        raise ConfigError(file, path, str(e)) from None
    check = getattr(obj, "validate", None)
    if check is not None:
        try:
            check()
        except ConfigError:
            raise
        except ValueError as e:
            # validate() may raise ValueError("key: reason") to name a sub-key.
            msg = str(e)
            sub, sep, reason = msg.partition(": ")
            if sep and sub and " " not in sub:
                raise ConfigError(file, _join(path, sub), reason) from None
            raise ConfigError(file, path, msg) from None
    return obj


def load(cls, path: str | Path):
    """Read and validate a YAML file into ``cls``."""
    return build(cls, read_yaml(path), path)


def to_dict(obj) -> Any:
    """The inverse of build for writing files: dataclasses -> plain dicts/lists."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (tuple, list)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj
