"""Every runtime dependency installs on the Jetson targets from binary wheels (nothing to compile
on the Nano).

For each target of ``tools.target_check.TARGETS`` (JetPack release -> Ubuntu's glibc and the
Python ``tools/install-target`` uses there), plus the strictest tag ``manylinux2014_aarch64``
(glibc 2.17) the issue names: ``pip download --only-binary=:all: --platform ... --python-version
... --dest TMP`` of the runtime dependency set read from pyproject.toml (the test extras are not
installed on the target and are not resolved). pip is given every manylinux tag the target's
glibc accepts (manylinux2014 and manylinux_2_17 .. manylinux_2_<minor>), so a dependency that
moves its aarch64 wheels to a newer glibc than the target's (numba, numpy and pillow already
ship manylinux_2_27 only: exactly Ubuntu 18.04's glibc) fails here. The resolved versions are
printed (pytest -s) and written to the JSON file $RWHIL_WHEELS_REPORT when that is set.

Needs only the package index: skipped, with the reason, only when the index cannot be reached.
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import urllib.request
from pathlib import Path

import pytest

from tools.target_check import TARGETS

ROOT = Path(__file__).resolve().parents[2]
INDEX = "https://pypi.org/simple/"
TIMEOUT_S = 600            # one resolution; pip's own cache makes a repeat take seconds


def runtime_requirements() -> list[str]:
    try:
        import tomllib
    except ModuleNotFoundError:                # Python 3.10
        pytest.skip("tomllib needs Python >= 3.11")
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]


def index_reachable() -> str | None:
    """None when the index answers, else why not."""
    try:
        with urllib.request.urlopen(INDEX + "numba/", timeout=20) as r:
            return None if r.status == 200 else f"HTTP {r.status}"
    except OSError as e:
        return repr(e)


def platforms(glibc_minor: int) -> list[str]:
    tags = ["manylinux2014_aarch64"] + [f"manylinux_2_{m}_aarch64" for m in range(17, glibc_minor + 1)]
    return [x for t in tags for x in ("--platform", t)]


CASES = [(f"{name}, Ubuntu {ubuntu}, glibc {g[0]}.{g[1]}, Python {py}", g[1], py)
         for name, ubuntu, g, py, _ in TARGETS]
CASES += [("manylinux2014_aarch64 (glibc 2.17), Python 3.10", 17, "3.10")]


@pytest.fixture(scope="module")
def index():
    why = index_reachable()
    if why is not None:
        pytest.skip(f"package index {INDEX} unreachable ({why}): cannot resolve the aarch64 wheels")


@pytest.mark.index
@pytest.mark.parametrize("label,glibc_minor,python", CASES, ids=[c[0] for c in CASES])
def test_runtime_dependencies_resolve_as_aarch64_wheels(index, tmp_path, label, glibc_minor, python):
    reqs = runtime_requirements()
    cmd = [sys.executable, "-m", "pip", "download", "-q", "--only-binary=:all:", *platforms(glibc_minor),
           "--python-version", python, "--dest", str(tmp_path), *reqs]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT_S)
    assert r.returncode == 0, f"{label}: a runtime dependency has no binary wheel:\n{r.stderr[-3000:]}"
    wheels = sorted(p.name for p in tmp_path.iterdir())
    assert wheels and all(w.endswith(".whl") for w in wheels), wheels
    resolved = {}
    cp = "cp" + python.replace(".", "")
    for w in wheels:
        name, version, *_, pytag, abi, plat = w[:-4].split("-")
        resolved[name.lower().replace("_", "-")] = version
        # independent check of each file: pure Python, or built for aarch64 and this CPython
        assert plat == "any" or "aarch64" in plat, w
        assert plat == "any" or pytag == cp or abi == "abi3", w
        if plat != "any":                     # the oldest glibc any of its tags accepts
            needs = min(17 if t == "manylinux2014_aarch64" else int(re.fullmatch(r"manylinux_2_(\d+)_aarch64", t)[1])
                        for t in plat.split(".") if t.startswith("manylinux"))
            assert needs <= glibc_minor, f"{w} needs glibc 2.{needs}"
    for req in reqs:                          # every direct dependency was resolved
        name = re.split(r"[<>=!~ \[;]", req, maxsplit=1)[0].lower().replace("_", "-")
        assert name in resolved, (name, sorted(resolved))
    line = ", ".join(f"{k} {v}" for k, v in sorted(resolved.items()))
    print(f"\n{label}: {line}")
    out = os.environ.get("RWHIL_WHEELS_REPORT")
    if out:
        p = Path(out)
        data = json.loads(p.read_text()) if p.exists() else {}
        data[label] = resolved
        p.write_text(json.dumps(data, indent=2, sort_keys=True))


@pytest.mark.index
def test_resolution_fails_for_a_wheel_the_target_glibc_cannot_take(index, tmp_path):
    """The check can fail: numba 0.68.1's aarch64 wheels need glibc 2.27, so glibc 2.17 (manylinux2014)
    has no binary for it, and pip (binary only) must refuse instead of picking an sdist."""
    cmd = [sys.executable, "-m", "pip", "download", "-q", "--no-deps", "--only-binary=:all:", *platforms(17),
           "--python-version", "3.12", "--dest", str(tmp_path), "numba==0.68.1"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT_S)
    assert r.returncode != 0 and not list(tmp_path.iterdir())
    assert "numba==0.68.1" in r.stderr
