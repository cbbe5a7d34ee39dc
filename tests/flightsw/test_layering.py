"""Layering of the flight code, read from its source (every import statement, the ones inside
functions too): nothing under flightsw/ outside flightsw/bench/ imports the benchmarks, and
nothing under flightsw/ imports the ground. The one place that names the benchmarks is
``flightsw bench``'s entry in the command table, which imports them only when that command runs."""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

FLIGHTSW = Path(__file__).resolve().parents[2] / "flightsw"


def imported_modules(source: str, module: str) -> set[str]:
    """Absolute names of every module ``source`` (the text of module ``module``) imports."""
    package = module.rsplit(".", 1)[0]          # a module's package; for __init__, itself
    out = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module
            out.add(name)
            out.update(f"{name}.{a.name}" for a in node.names)   # "from flightsw import bench"
    return out


def _module_name(path: Path) -> str:
    rel = path.relative_to(FLIGHTSW.parent).with_suffix("")
    return ".".join(rel.parts)


def test_the_scanner_sees_relative_lazy_and_from_package_imports():
    src = ("def f():\n    from ..bench import alloc\n"
           "import numpy\nfrom flightsw import bench\nfrom . import ports\n")
    got = imported_modules(src, "flightsw.tasks.wheels")
    assert {"flightsw.bench", "flightsw.bench.alloc", "numpy", "flightsw.tasks.ports"} <= got


def test_flight_code_imports_neither_the_benchmarks_nor_the_ground():
    offenders = []
    files = [p for p in FLIGHTSW.rglob("*.py") if "bench" not in p.relative_to(FLIGHTSW).parts]
    assert len(files) > 30
    for p in files:
        for name in imported_modules(p.read_text(), _module_name(p)):
            if name == "flightsw.bench" or name.startswith("flightsw.bench.") \
                    or name == "ground" or name.startswith("ground."):
                offenders.append(f"{p.relative_to(FLIGHTSW.parent)} imports {name}")
    assert offenders == []


def test_only_the_bench_command_names_the_benchmarks_and_the_service_does_not_load_them():
    from flightsw import cli
    named = {k: v[0] for k, v in cli.SUBCOMMANDS.items() if v[0].startswith("flightsw.bench")}
    assert named == {"bench": "flightsw.bench:main"}
    # everything `flightsw run` and check-config import, in a fresh interpreter
    code = ("import sys, flightsw.cli, flightsw.service, flightsw.topology, flightsw.warmup, "
            "flightsw.tasks.wheels, flightsw.tasks.link, flightsw.drivers.epos4.emulator\n"
            "print(sorted(m for m in sys.modules if m.startswith(('flightsw.bench', 'ground'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
