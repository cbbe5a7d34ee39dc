"""Layering of the flight code, read from its source (every import statement, the ones inside
functions too): nothing under flightsw/ outside flightsw/bench/ imports the benchmarks, and
nothing under flightsw/ (the benchmarks included) imports the ground, the simulation side
(the emulated drives live in ground/drives/ and the flight opens them only as a python-can
interface, by name), or the repository's tools/. The one place that names the benchmarks is
``flightsw bench``'s entry in the command table, which imports them only when that command runs.
A copy of flightsw/ alone, with the ground and the tools unimportable (the flight install
without the simulation side), checks its config and opens its bus on real interface names."""
from __future__ import annotations

import ast
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
FLIGHTSW = ROOT / "flightsw"
NOT_FLIGHT = ("ground", "tools")          # top-level packages the flight must not import
_MODULE_NAME = re.compile(r"^(ground|tools)(\.\w+)+$")     # "ground" alone is a word (the peer)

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



def _not_flight(name: str) -> bool:
    return name.split(".")[0] in NOT_FLIGHT


def test_flight_code_imports_neither_the_benchmarks_nor_the_ground():
    offenders = []
    files = [p for p in FLIGHTSW.rglob("*.py") if "bench" not in p.relative_to(FLIGHTSW).parts]
    assert len(files) > 30
    for p in files:
        for name in imported_modules(p.read_text(), _module_name(p)):
            if name == "flightsw.bench" or name.startswith("flightsw.bench.") or _not_flight(name):
                offenders.append(f"{p.relative_to(FLIGHTSW.parent)} imports {name}")
    assert offenders == []


def named_modules(source: str) -> set[str]:
    """String constants that are a whole ground/tools module name (what importlib.import_module,
    ``python -m`` or an entry point would be given); prose that mentions one is not."""
    return {n.value for n in ast.walk(ast.parse(source))
            if isinstance(n, ast.Constant) and isinstance(n.value, str) and _MODULE_NAME.match(n.value)}


def test_no_flight_module_imports_or_names_the_simulation_side():
    """Every file under flightsw/, the benchmarks too: no import of ground or tools, and no
    module of theirs named as a string (a lazy import by name, a ``-m`` child)."""
    src = ('"""see ground.drives.epos4 for the drives"""\n'
           'm = importlib.import_module("ground.drives.epos4.emulator")\n')
    assert named_modules(src) == {"ground.drives.epos4.emulator"}
    offenders = []
    files = list(FLIGHTSW.rglob("*.py"))
    assert any("bench" in p.parts for p in files)
    for p in files:
        src = p.read_text()
        offenders += [f"{p.relative_to(ROOT)} imports {n}" for n in imported_modules(src, _module_name(p))
                      if _not_flight(n)]
        offenders += [f"{p.relative_to(ROOT)} names {n}" for n in named_modules(src)]
    assert offenders == []


def test_no_emulator_module_is_left_in_the_flight_package():
    emulator_modules = {"emulator", "emulator_cli", "physics", "steady_sync", "truth", "sdo_server",
                        "inproc_bus", "readouts", "bushub", "emulated_bus"}
    left = sorted(str(p.relative_to(ROOT)) for p in FLIGHTSW.rglob("*.py") if p.stem in emulator_modules)
    assert left == []
    assert {p.stem for p in (ROOT / "ground" / "drives" / "epos4").glob("*.py")} >= emulator_modules


def test_only_the_bench_command_names_the_benchmarks_and_the_service_does_not_load_them():
    from flightsw import cli
    named = {k: v[0] for k, v in cli.SUBCOMMANDS.items() if v[0].startswith("flightsw.bench")}
    assert named == {"bench": "flightsw.bench:main"}
    # everything `flightsw run` and check-config import, in a fresh interpreter
    code = ("import sys, flightsw.cli, flightsw.service, flightsw.topology, flightsw.warmup, "
            "flightsw.tasks.wheels, flightsw.tasks.link, flightsw.canbus\n"
            "print(sorted(m for m in sys.modules if m.startswith(('flightsw.bench', 'ground', 'tools'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


# The flight install without the simulation side: a copy of flightsw/ alone first on sys.path,
# ground and tools made unimportable (the installed ones too), so that a flight module that
# still reached for them fails here as it would on the Jetson.
_FLIGHT_ONLY = textwrap.dedent("""
    import importlib.abc, sys
    class NoSimulationSide(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path, target=None):
            if name.split(".")[0] in ("ground", "tools"):
                raise ModuleNotFoundError(f"no module named {name!r} (flight install)", name=name)
            return None
    sys.meta_path.insert(0, NoSimulationSide())
    sys.path.insert(0, sys.argv.pop(1))
    import flightsw
    assert flightsw.__file__.startswith(sys.path[0]), flightsw.__file__
    action = sys.argv.pop(1)
    if action == "check-config":
        from flightsw.cli import main
        rc = main(["check-config", *sys.argv[1:]])
    else:                         # open the configured bus as the wheel task does
        from flightsw import canbus
        from flightsw.config import load_flight_config
        cfg = load_flight_config(sys.argv[1])
        bus = canbus.open_bus(cfg.can)
        devices = canbus.start_devices(bus, None, cfg.wheels.node_ids)
        print(f"opened {type(bus).__module__}.{type(bus).__name__}, in-process devices: {devices}")
        bus.shutdown()
        rc = 0
    print("loaded:", sorted({m.split(".")[0] for m in sys.modules} & {"ground", "tools"}))
    raise SystemExit(rc)
""")


def _flight_only(tmp_path, *args):
    root = tmp_path / "flight-install"
    if not root.exists():
        shutil.copytree(FLIGHTSW, root / "flightsw", ignore=shutil.ignore_patterns("__pycache__"))
    return subprocess.run([sys.executable, "-c", _FLIGHT_ONLY, str(root), *args], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300)


def _config(tmp_path, name, **can):
    """config/flightsw.yaml with a key file in tmp_path and ``can`` overridden."""
    from flightsw.link.auth import write_key_file
    key = tmp_path / "link.key"
    if not key.exists():
        write_key_file(key)
    d = yaml.safe_load((ROOT / "config" / "flightsw.yaml").read_text())
    d["link"]["key_file"] = str(key)
    d["can"].update(can)
    p = tmp_path / name
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    return p


def test_a_flight_install_without_the_ground_runs_on_real_interface_names(tmp_path):
    shipped = _config(tmp_path, "flightsw.yaml")              # socketcan can0, as shipped
    r = _flight_only(tmp_path, "check-config", str(shipped))
    assert r.returncode == 0, r.stderr
    assert "hardware: real drives on socketcan:can0" in r.stdout and "loaded: []" in r.stdout
    virtual = _config(tmp_path, "virtual.yaml", interface="virtual", channel="flight-only")
    r = _flight_only(tmp_path, "check-config", str(virtual))
    assert r.returncode == 0, r.stderr
    assert "hardware: EMULATED: virtual CAN bus 'flight-only'" in r.stdout and "loaded: []" in r.stdout
    # the bus opens (python-can's virtual interface) with no device of ours on it
    r = _flight_only(tmp_path, "open", str(virtual))
    assert r.returncode == 0, r.stderr
    assert "opened can.interfaces.virtual.VirtualBus, in-process devices: None" in r.stdout
    assert "loaded: []" in r.stdout
    # the emulated drives are the simulation side's: without it their interface does not load
    emulated = _config(tmp_path, "emulated.yaml", interface="rwhil-emulated", options={"truth": "builtin"})
    r = _flight_only(tmp_path, "check-config", str(emulated))
    assert r.returncode == 2 and "can.interface" in r.stderr and "rwhil-emulated" in r.stderr


def test_with_the_ground_installed_the_emulated_interface_opens_the_drives(tmp_path):
    emulated = _config(tmp_path, "emulated.yaml", interface="rwhil-emulated", channel="with-ground",
                       options={"truth": "builtin"})
    code = ("import sys\nfrom flightsw import canbus\nfrom flightsw.clock import ManualClock\n"
            "from flightsw.config import load_flight_config\n"
            "cfg = load_flight_config(sys.argv[1])\nbus = canbus.open_bus(cfg.can)\n"
            "emu = canbus.start_devices(bus, ManualClock(0.0), cfg.wheels.node_ids)\n"
            "print(type(bus).__name__, type(emu).__name__, sorted(emu.nodes))\n"
            "bus.shutdown(); emu.close()\n")
    r = subprocess.run([sys.executable, "-c", code, str(emulated)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["EmulatedBus", "Epos4Emulator", "[1,", "2,", "3,", "4]"]
