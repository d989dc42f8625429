import json
import subprocess
import sys

import pytest

from rig import __version__
from rig.cli import main


def run_cli(*args):
    proc = subprocess.run(
        [sys.executable, "-m", "rig", *args], capture_output=True, text=True, timeout=120
    )
    return proc.returncode, proc.stdout, proc.stderr


def test_version():
    code, out, _ = run_cli("--version")
    assert code == 0
    assert out.strip() == f"softbend {__version__}"


def test_help_lists_subcommands():
    code, out, _ = run_cli("--help")
    assert code == 0
    assert "materials" in out


def test_bad_arguments_exit_2_in_one_line():
    code, out, err = run_cli("--no-such-option")
    assert code == 2
    assert out == ""
    assert len(err.strip().splitlines()) == 1
    assert "Traceback" not in err


def test_bad_subcommand_input_exits_2_in_one_line():
    code, out, err = run_cli("materials", "99A")
    assert code == 2
    assert len(err.strip().splitlines()) == 1


def test_json_is_one_document_on_stdout():
    code, out, _ = run_cli("materials", "--json")
    assert code == 0
    rows = json.loads(out)
    assert {"hardness": "70A", "E_MPa": 7.02} in rows


def test_no_command_prints_help_and_exits_2(capsys):
    assert main([]) == 2


def _subcommands():
    import argparse

    from rig.cli import build_parser

    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sorted(action.choices)


def test_the_contract_commands_exist():
    # ARCHITECTURE.md's command-line contract
    expected = {"demo", "ramp", "block", "report", "simulate", "sweep", "angle", "firmware"}
    expected |= {"console", "bench"}
    assert expected <= set(_subcommands())


@pytest.mark.parametrize("command", _subcommands())
def test_every_subcommand_has_help(command, capsys):
    with pytest.raises(SystemExit) as info:
        main([command, "--help"])
    assert info.value.code == 0
    assert capsys.readouterr().out.startswith("usage: softbend " + command)


@pytest.mark.parametrize("command", ["simulate", "ramp", "block", "angle", "sweep", "report"])
def test_a_bad_option_value_is_one_line_exit_2(command):
    code, out, err = run_cli(command, "--no-such-option", "x")
    assert code == 2
    assert out == ""
    assert len(err.strip().splitlines()) == 1
