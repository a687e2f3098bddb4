"""The ``memcosim`` console command dispatches to the ``python -m`` entry points unchanged."""

from __future__ import annotations

import importlib.metadata
import importlib.util
import subprocess
import sys

import pytest

from memcosim.cli import COMMANDS, main


def test_every_subcommand_names_a_runnable_module():
    for name, (module, text) in COMMANDS.items():
        assert importlib.util.find_spec(module) is not None, name
        assert text and "\n" not in text


def test_the_console_script_is_declared():
    scripts = importlib.metadata.entry_points(group="console_scripts")
    assert any(s.name == "memcosim" and s.value == "memcosim.cli:main" for s in scripts)


def test_a_subcommand_prints_what_its_module_prints(capsys):
    assert main(["world", "--json"]) == 0
    ours = capsys.readouterr().out
    theirs = subprocess.run(
        [sys.executable, "-m", "nav.world", "--json"], capture_output=True, text=True, check=True
    ).stdout
    assert ours == theirs and ours.startswith("{")


@pytest.mark.parametrize(
    "argv, code, message",
    [
        ([], 2, "usage: memcosim"),
        (["bogus"], 2, "unknown subcommand 'bogus'"),
        (["run", "no-such-scenario"], 2, "scenario: 'no-such-scenario'"),
    ],
)
def test_bad_subcommands_and_arguments_exit_with_one_line(argv, code, message, capsys):
    assert main(argv) == code
    err = capsys.readouterr().err
    assert message in err
    if argv:
        assert len(err.strip().splitlines()) == 1


def test_help_lists_every_subcommand(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in COMMANDS)
