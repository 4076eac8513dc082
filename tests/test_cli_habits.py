"""Command-line habits users expect: --version, -h, metavars of the usual form."""

from __future__ import annotations

import re
from importlib.metadata import version

import pytest
import typer
from typer.testing import CliRunner

from strapcal.cli import app


def _paths() -> list[list[str]]:
    root = typer.main.get_command(app)
    out: list[list[str]] = []

    def walk(cmd: object, path: list[str]) -> None:
        subs = getattr(cmd, "commands", None)
        if subs:
            for name, sub in subs.items():
                walk(sub, [*path, name])
        else:
            out.append(path)

    walk(root, [])
    return out


def test_version() -> None:
    res = CliRunner().invoke(app, ["--version"])
    assert res.exit_code == 0 and res.stdout.strip() == f"strapcal {version('strapcal')}"


@pytest.mark.parametrize("path", [[], *_paths()], ids=lambda p: " ".join(p) or "strapcal")
def test_help_takes_h_and_shows_usual_metavars(path: list[str]) -> None:
    res = CliRunner().invoke(app, [*path, "-h"], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    text = res.stdout
    assert "Usage:" in text
    assert "<bool>" not in text, "a flag shows a <bool> metavar"
    assert "``" not in text and ":func:" not in text, "raw reStructuredText in the help"
    usage = next(line for line in text.splitlines() if "Usage:" in line)
    # arguments in capitals (FILE, TARGETS), as GNU and click tools write them
    for arg in re.findall(r"[\[{]([A-Za-z_]+)[\]}]", usage.split("[OPTIONS]", 1)[-1]):
        assert arg.isupper(), usage


def test_every_command_with_a_project_option_takes_c() -> None:
    """`-C DIR` is the short form of --project everywhere (as git and make have it)."""
    root = typer.main.get_command(app)
    missing = []
    for path in _paths():
        cmd = root
        for name in path:
            cmd = cmd.commands[name]  # type: ignore[attr-defined]
        for p in cmd.params:
            if "--project" in getattr(p, "opts", ()) and "-C" not in p.opts:
                missing.append(" ".join(path))
    assert not missing, missing
