"""CLI polish: help on every command and option, invalid choices listed, --model checked."""

from __future__ import annotations

import argparse
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import typer
from typer.core import TyperArgument, TyperGroup, TyperOption
from typer.testing import CliRunner

from companion.cli import app as carto_app
from edge.cli import build_parser
from tests.conftest import SITE_EXAMPLE
from tools.cli import app as dev_app

runner = CliRunner()


def _flat(text: str) -> str:
    """Rich's boxed output as one line: borders and line breaks become single spaces."""
    return re.sub(r"[│╭╮╰╯─\s]+", " ", text)


def _walk(cmd: Any, path: list[str]) -> Iterator[tuple[list[str], Any]]:
    if isinstance(cmd, TyperGroup):
        for name, sub in cmd.commands.items():
            yield from _walk(sub, [*path, name])
    else:
        yield path, cmd


@pytest.mark.parametrize("app", [carto_app, dev_app], ids=["uwb-carto", "uwb-carto-dev"])
def test_every_typer_command_and_option_has_help(app: typer.Typer) -> None:
    missing = []
    for path, cmd in _walk(typer.main.get_command(app), []):
        if not (cmd.help or "").strip():
            missing.append(" ".join(path))
        for p in cmd.params:
            if isinstance(p, TyperOption | TyperArgument) and p.name != "help" and not (
                getattr(p, "help", None) or ""
            ).strip():
                missing.append(f"{' '.join(path)} {p.name}")
    assert missing == []


def test_every_uwb_edge_command_and_option_has_help_and_a_description() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    missing = []
    for name, p in sub.choices.items():
        if not (p.description or "").strip():
            missing.append(name)
        missing += [f"{name} {a.dest}" for a in p._actions
                    if not isinstance(a, argparse._HelpAction) and not (a.help or "").strip()]
    assert missing == []
    text = sub.choices["run"].format_help()
    assert "(default: 1.0)" in text and "(default: info)" in text  # defaults shown


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["run", "--site", str(SITE_EXAMPLE), "--mode", "foo"], "'baseline', 'uwb', 'ai'"),
        (["run", "--site", str(SITE_EXAMPLE), "--log-level", "loud"], "'debug', 'info'"),
        (["run", "--site", str(SITE_EXAMPLE), "--zenoh-mode", "mesh"], "'peer', 'client'"),
        (["record", "x.mcap", "--distro", "rolling"], "'humble', 'jazzy'"),
        (["replay", "b.mcap", "--site", str(SITE_EXAMPLE), "--pose-source", "gps"], "'auto'"),
    ],
)
def test_invalid_choices_list_the_valid_ones(args: list[str], needle: str) -> None:
    res = runner.invoke(carto_app, args)
    assert res.exit_code == 2, res.output
    assert needle in _flat(res.output), res.output


def test_uwb_edge_invalid_choice_lists_the_valid_ones(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        build_parser().parse_args(["run", "--site", "s", "--source", "x", "--log-level", "loud"])
    assert info.value.code == 2
    assert "choose from 'debug', 'info', 'warning', 'error'" in capsys.readouterr().err


def test_defaults_are_shown() -> None:
    text = _flat(runner.invoke(carto_app, ["run", "--help"]).output)
    assert "[default: ros2dds]" in text and "[default: info]" in text
    assert "(default: the site's companion.mode)" in text


def test_an_explicit_model_that_does_not_exist_is_an_error(tmp_path: Path) -> None:
    missing = str(tmp_path / "nope.onnx")
    res = runner.invoke(carto_app, ["run", "--site", str(SITE_EXAMPLE), "--mode", "ai",
                                    "--model", missing, "--duration", "0"])
    assert res.exit_code != 0 and "no such file" in str(res.exception)
    res = runner.invoke(carto_app, ["replay", str(tmp_path / "b.mcap"), "--site",
                                    str(SITE_EXAMPLE), "--mode", "ai", "--model", missing])
    assert res.exit_code != 0 and "no such file" in str(res.exception)
    res = runner.invoke(dev_app, ["sim", "run", "--mode", "ai", "--model", missing,
                                  "--out", str(tmp_path / "o")])
    assert res.exit_code != 0 and "no such file" in str(res.exception)
