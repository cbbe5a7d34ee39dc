"""`flightsw check-config`: exit 0 for good files, 2 naming file + key + reason for each kind of bad input."""
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from flightsw.cli import check_config_main

ROOT = Path(__file__).resolve().parents[1]
BASE = (ROOT / "config" / "test-empty.yaml").read_text()


def _with(tmp_path, mutate, name="bad.yaml"):
    data = yaml.safe_load(BASE)
    mutate(data)
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data))
    return p


def _set(path, value):
    def m(d):
        cur = d
        for k in path[:-1]:
            cur = cur[k]
        cur[path[-1]] = value
    return m


def _shipped_with_key(tmp_path, mode=0o600, **link):
    """config/flightsw.yaml with its key file (an /etc path on the flight computer) in tmp_path."""
    from flightsw.link.auth import write_key_file
    key = tmp_path / "link.key"
    if not key.exists():
        write_key_file(key)
    key.chmod(mode)
    d = yaml.safe_load((ROOT / "config" / "flightsw.yaml").read_text())
    d["link"].update(key_file=str(key), **link)
    p = tmp_path / "flightsw.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    return p


def test_shipped_configs_are_valid(tmp_path, capsys):
    assert check_config_main([str(ROOT / "config/test-empty.yaml")]) == 0
    out = capsys.readouterr().out
    assert "ok" in out and "hardware: none" in out
    assert check_config_main([str(_shipped_with_key(tmp_path))]) == 0
    out = capsys.readouterr().out
    assert "ok" in out and "hardware: real drives on socketcan:can0" in out and "EMULATED" not in out


def test_shipped_config_without_its_key_file_is_an_error(capsys):
    # on a machine without /etc/flightsw/link.key the shipped config cannot start the link
    if Path("/etc/flightsw/link.key").exists():
        pytest.skip("this machine has the key file")
    assert check_config_main([str(ROOT / "config/flightsw.yaml")]) == 2
    err = capsys.readouterr().err
    assert "link.key_file" in err and "key file not found" in err


def test_key_file_readable_by_others_is_an_error(tmp_path, capsys):
    p = _shipped_with_key(tmp_path, mode=0o644)
    assert check_config_main([str(p)]) == 2
    err = capsys.readouterr().err
    assert str(p) in err and "link.key_file" in err and "group/others" in err


def test_unresolvable_allow_source_is_an_error(tmp_path, capsys):
    p = _shipped_with_key(tmp_path, allow_sources=["no-such-host.invalid:47201"])
    assert check_config_main([str(p)]) == 2
    err = capsys.readouterr().err
    assert "link.allow_sources" in err and "cannot resolve" in err


@pytest.mark.parametrize("text", ["", "# only a comment\n", "{}\n"])
def test_empty_file_is_an_error(tmp_path, capsys, text):
    p = tmp_path / "empty.yaml"
    p.write_text(text)
    assert check_config_main([str(p)]) == 2
    assert "empty config file" in capsys.readouterr().err


@pytest.mark.parametrize("text, key", [("link:\n", "can.interface"),
                                       ("can: {channel: x}\n", "can.interface"),
                                       ("can: {bitrate: 500000, options: {}}\n", "can.interface")])
def test_hardware_choice_has_no_silent_default(tmp_path, capsys, text, key):
    p = tmp_path / "partial.yaml"
    p.write_text(text)
    assert check_config_main([str(p)]) == 2
    err = capsys.readouterr().err
    assert str(p) in err and key in err and "hardware choice" in err
    r = subprocess.run([sys.executable, "-m", "flightsw.cli", "run", "--config", str(p), "--duration", "1"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and key in r.stderr and r.stdout == ""


def test_emulated_hardware_is_announced(tmp_path, capsys):
    p = _shipped_with_key(tmp_path)
    d = yaml.safe_load(p.read_text())
    d["can"].update(interface="rwhil-emulated", channel="cc-test", options={"truth": "builtin"})
    p.write_text(yaml.safe_dump(d))
    assert check_config_main([str(p)]) == 0
    out = capsys.readouterr().out
    assert "hardware: EMULATED: emulated drives (builtin)" in out
    d["can"].update(interface="virtual", options={})
    p.write_text(yaml.safe_dump(d))
    assert check_config_main([str(p)]) == 0
    assert "hardware: EMULATED: virtual CAN bus 'cc-test'" in capsys.readouterr().out


def test_the_emulated_drives_truth_file_is_checked_by_their_interface(tmp_path, capsys):
    p = _shipped_with_key(tmp_path)
    d = yaml.safe_load(p.read_text())
    bad = tmp_path / "truth.yaml"
    bad.write_text("dt_s: -1\n")
    d["can"].update(interface="rwhil-emulated", channel="cc-test", options={"truth": str(bad)})
    p.write_text(yaml.safe_dump(d))
    assert check_config_main([str(p)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "dt_s" in err


def test_an_interface_python_can_cannot_load_is_an_error(tmp_path, capsys):
    p = _shipped_with_key(tmp_path)
    d = yaml.safe_load(p.read_text())
    d["can"].update(interface="no-such-can-interface")
    p.write_text(yaml.safe_dump(d))
    assert check_config_main([str(p)]) == 2
    err = capsys.readouterr().err
    assert "can.interface" in err and "no-such-can-interface" in err


def test_the_old_emulator_key_names_the_interface_that_replaced_it(tmp_path, capsys):
    p = _shipped_with_key(tmp_path)
    d = yaml.safe_load(p.read_text())
    d["can"].update(interface="virtual", emulator="builtin")
    p.write_text(yaml.safe_dump(d))
    assert check_config_main([str(p)]) == 2
    err = capsys.readouterr().err
    assert "can.emulator" in err and "rwhil-emulated" in err


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two allowed CPUs")
def test_cpu_outside_the_allowed_set_is_a_warning(tmp_path):
    cpus = sorted(os.sched_getaffinity(0))
    d = yaml.safe_load(BASE)
    d["scheduler"]["cpu_affinity"] = [cpus[1]]
    p = tmp_path / "aff.yaml"
    p.write_text(yaml.safe_dump(d))
    r = subprocess.run([sys.executable, "-m", "flightsw.cli", "check-config", str(p)], cwd=ROOT,
                       capture_output=True, text=True, timeout=60,
                       preexec_fn=lambda: os.sched_setaffinity(0, {cpus[0]}))
    assert r.returncode == 0, r.stderr
    assert f"warning: {p}: scheduler.cpu_affinity: CPU [{cpus[1]}] is outside" in r.stderr
    r = subprocess.run([sys.executable, "-m", "flightsw.cli", "check-config", str(p)], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "warning" not in r.stderr


CASES = {
    "unknown_key": (_set(["scheduler", "bogus"], 1), "scheduler.bogus", "unknown key"),
    "wrong_type": (_set(["scheduler", "base_period_s"], "fast"), "scheduler.base_period_s", "must be a number"),
    "out_of_range": (_set(["telemetry", "port"], 70000), "telemetry.port", "<= 65535"),
    "missing": (lambda d: d["scheduler"]["rate_groups"][0].pop("name"), "scheduler.rate_groups[0].name",
                "missing required key"),
    "cpu_does_not_exist": (_set(["scheduler", "cpu_affinity"], [os.cpu_count() + 7]), "scheduler.cpu_affinity[0]",
                           "does not exist"),
    "priority_zero": (_set(["scheduler", "priority"], 0), "scheduler.priority", ">= 1"),
    "priority_100": (_set(["scheduler", "priority"], 100), "scheduler.priority", "<= 99"),
    "period_zero": (_set(["scheduler", "base_period_s"], 0), "scheduler.base_period_s", "must be > 0"),
    "unknown_task": (lambda d: d["scheduler"]["rate_groups"][0].__setitem__("tasks", ["nosuchtask"]),
                     "scheduler.rate_groups[0].tasks[0]", "unknown task"),
    "offset_not_below_divisor": (lambda d: d["scheduler"]["rate_groups"][0].update(divisor=2, offset=2),
                                 "scheduler.rate_groups[0].offset", "must be < divisor"),
    "wrong_type_bool": (_set(["scheduler", "mlockall"], "yes"), "scheduler.mlockall", "true or false"),
    "group_named_like_a_task": (lambda d: d["scheduler"]["rate_groups"][0].update(name="idle"),
                                "scheduler.rate_groups[0].name", "also a task name"),
    "bad_policy": (_set(["scheduler", "policy"], "rr"), "scheduler.policy", "must be one of"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_exit_2_names_file_and_key(case, tmp_path, capsys):
    mutate, key, reason = CASES[case]
    p = _with(tmp_path, mutate)
    assert check_config_main([str(p)]) == 2
    err = capsys.readouterr().err
    assert str(p) in err and key in err and reason in err, err


def test_malformed_yaml_names_file_and_line(tmp_path, capsys):
    p = tmp_path / "broken.yaml"
    p.write_text("scheduler:\n  base_period_s: 0.01\n  rate_groups: [ {name: a\n")
    assert check_config_main([str(p)]) == 2
    err = capsys.readouterr().err
    assert str(p) in err and "malformed YAML" in err


def test_missing_file(tmp_path, capsys):
    p = tmp_path / "nope.yaml"
    assert check_config_main([str(p)]) == 2
    err = capsys.readouterr().err
    assert str(p) in err and "file not found" in err


def test_unknown_key_reports_the_line(tmp_path, capsys):
    p = tmp_path / "line.yaml"
    p.write_text(BASE.replace("  mlockall: false\n", "  mlockall: false\n  mlockal: true\n"))
    assert check_config_main([str(p)]) == 2
    err = capsys.readouterr().err
    line = BASE.splitlines().index("  mlockall: false") + 2
    assert f"{p}:{line}: scheduler.mlockal: unknown key" in err


def test_real_cli_subprocess_exit_codes_and_run_starts_nothing(tmp_path):
    bad = _with(tmp_path, _set(["scheduler", "priority"], 0))
    r = subprocess.run([sys.executable, "-m", "flightsw.cli", "check-config", str(bad)], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "scheduler.priority" in r.stderr and str(bad) in r.stderr
    r = subprocess.run([sys.executable, "-m", "flightsw.cli", "run", "--config", str(bad), "--duration", "1"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "scheduler.priority" in r.stderr
    assert r.stdout == ""                               # no log line: nothing started
    good = ROOT / "config" / "test-empty.yaml"
    r = subprocess.run([sys.executable, "-m", "flightsw.cli", "check-config", str(good)], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
