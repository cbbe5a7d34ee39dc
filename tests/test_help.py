"""Every option of every ``flightsw`` and ``groundsim`` subcommand has help text and shows its
default, and the top-level help points to ``COMMAND --help``.

The parsers are walked for real: each subcommand's ``main`` is called with ``--help`` while
``ArgumentParser.parse_args`` is wrapped to keep the parser it is called on, so every option
the command would accept is looked at (its ``help`` and ``default``), and the help it prints
is the text a user reads.
"""
from __future__ import annotations

import argparse
import contextlib
import importlib
import io

import pytest

# (argv prefix for the program's dispatch, "module:function", argv to that function)
SUBCOMMANDS = [
    ("flightsw run", "flightsw.service:main", []),
    ("flightsw check-config", "flightsw.cli:check_config_main", []),
    ("flightsw bench scheduler", "flightsw.bench.scheduler:main", []),
    ("flightsw bench wheels", "flightsw.bench.wheels:main", []),
    ("flightsw bench controller", "flightsw.bench.controller:main", []),
    ("flightsw bench cycle", "flightsw.bench.cycle:main", []),
    ("flightsw wheels scan", "flightsw.wheels_cli:main", ["scan"]),
    ("flightsw wheels test", "flightsw.wheels_cli:main", ["test"]),
    ("groundsim run", "ground.run:main", []),
    ("groundsim replay", "ground.replay:main", []),
    ("groundsim identify", "ground.identify.cli:main", []),
    ("groundsim close-loop", "ground.close_loop:main", []),
    ("groundsim report journal", "ground.paper_report:main", ["journal"]),
    ("groundsim report seed", "ground.paper_report:main", ["seed"]),
    ("groundsim campaign", "ground.campaign.cli:main", []),
    ("groundsim bench campaign", "ground.bench:main", ["campaign"]),
    ("groundsim bench identify", "ground.bench:main", ["identify"]),
    ("groundsim bench sil", "ground.bench:main", ["sil"]),
    ("flightsw-profile", "flightsw.profile:main", []),
]


def _states_a_default(a) -> bool:
    """An option with a value to show (0 and 0.0 are values; None, a flag that is off are not)."""
    return not any(a.default is v for v in (None, False, argparse.SUPPRESS))


def _help_of(target: str, argv: list[str]):
    """(the parser that handled --help, the text it printed)."""
    mod, fn = target.split(":")
    func = getattr(importlib.import_module(mod), fn)
    seen = []
    orig = argparse.ArgumentParser.parse_args

    def keep(self, args=None, namespace=None):
        seen.append(self)
        return orig(self, args, namespace)

    out = io.StringIO()
    argparse.ArgumentParser.parse_args = keep
    try:
        with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as ex:
            func(argv + ["--help"])
    finally:
        argparse.ArgumentParser.parse_args = orig
    assert ex.value.code in (0, None)
    assert seen, f"{target} {argv}: no argparse parser saw --help"
    return seen[-1], out.getvalue()


@pytest.mark.quick
@pytest.mark.parametrize("name,target,argv", SUBCOMMANDS, ids=[s[0] for s in SUBCOMMANDS])
def test_every_option_has_help_and_its_default(name, target, argv):
    parser, text = _help_of(target, argv)
    assert parser.prog == name
    missing, no_default = [], []
    for a in parser._actions:
        if isinstance(a, argparse._HelpAction):
            continue
        opt = a.option_strings[0] if a.option_strings else a.dest
        if not a.help or a.help == argparse.SUPPRESS:
            missing.append(opt)
            continue
        shown = parser.formatter_class(prog=name)._get_help_string(a) or ""
        if _states_a_default(a) and "default" not in shown.lower():
            no_default.append(f"{opt} (default {a.default!r})")
    assert not missing, f"{name}: options without help: {missing}"
    assert not no_default, f"{name}: help does not show the default: {no_default}"
    for a in parser._actions:          # what the user reads says the default too
        if a.option_strings and _states_a_default(a) and a.help:
            assert str(a.default) in " ".join(text.split()) or "default" in a.help.lower(), (name, a.dest)


@pytest.mark.quick
@pytest.mark.parametrize("prog", ["flightsw", "groundsim"])
def test_top_level_help_points_to_command_help(prog, capsys):
    main = importlib.import_module({"flightsw": "flightsw.cli", "groundsim": "ground.cli"}[prog]).main
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert f"{prog} COMMAND --help" in out
    assert main(["rnu" if prog == "groundsim" else "chek-config"]) == 2
    err = capsys.readouterr().err
    assert "did you mean" in err


@pytest.mark.quick
def test_flight_run_help_names_the_default_config_and_ground_run_explains_modes():
    _, text = _help_of("flightsw.service:main", [])
    assert "config/flightsw.yaml" in text
    _, text = _help_of("ground.run:main", [])
    flat = " ".join(text.split())
    for mode in ("mil:", "sil:", "hil:"):
        assert mode in flat, mode


@pytest.mark.quick
def test_a_misspelt_scenario_gets_did_you_mean(capsys):
    from ground.run import main
    assert main(["--scenario", "paper-hl", "--out", "unused"]) == 2
    err = capsys.readouterr().err
    assert "did you mean 'paper-hil'?" in err
    assert "<root>" not in err
