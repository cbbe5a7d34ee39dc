"""What the rwhil distribution installs, as setuptools reads pyproject.toml: the packages
flightsw, ground and rwhil (the Python API) only (no top-level ``tools``: the repository's
scripts stay in the checkout), every package folder of theirs included, and entry points that name modules of
those packages."""
import importlib
import sys
from pathlib import Path

import setuptools

if sys.version_info >= (3, 11):
    import tomllib
else:                                   # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[2]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def _installed_packages() -> set[str]:
    find = PYPROJECT["tool"]["setuptools"]["packages"]["find"]
    (where,) = find.get("where", ["."])
    return set(setuptools.find_packages(where=str(ROOT / where), include=find["include"],
                                        exclude=find.get("exclude", ())))


def test_only_the_flight_and_the_ground_are_installed():
    pkgs = _installed_packages()
    assert {p.split(".")[0] for p in pkgs} == {"flightsw", "ground", "rwhil"}
    assert "tools" not in pkgs
    # every folder with an __init__.py under flightsw/, ground/ and rwhil/ is a package it installs
    folders = {".".join(p.parent.relative_to(ROOT).parts)
               for top in ("flightsw", "ground", "rwhil") for p in (ROOT / top).rglob("__init__.py")}
    assert folders == pkgs
    assert {"ground.drives", "ground.drives.epos4"} <= pkgs


def test_entry_points_name_installed_modules():
    pkgs = _installed_packages()
    eps = dict(PYPROJECT["project"]["scripts"])
    for group in PYPROJECT["project"]["entry-points"].values():
        eps.update(group)
    assert eps["flightsw-profile"] == "flightsw.profile:main"
    assert eps["rwhil-emulated"] == "ground.drives.epos4.emulated_bus:EmulatedBus"
    for name, target in eps.items():
        module, attr = target.split(":")
        assert module.rsplit(".", 1)[0] in pkgs, (name, target)
        assert callable(getattr(importlib.import_module(module), attr)), (name, target)
