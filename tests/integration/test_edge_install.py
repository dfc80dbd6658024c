"""The Pi deployment files: installer (staged), systemd unit, udev rule."""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest

from edge.cli import build_parser
from tests.conftest import REPO

INSTALL = REPO / "deploy" / "install-pi.sh"
UNIT = REPO / "systemd" / "uwb-edge.service"
RULES = REPO / "deploy" / "99-uwb.rules"


def _unit() -> dict[str, list[str]]:
    """Service-section keys of the unit (a key may repeat)."""
    out: dict[str, list[str]] = {}
    section = ""
    for line in UNIT.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        key, _, value = line.partition("=")
        out.setdefault(f"{section}.{key}", []).append(value)
    return out


def _install(*args: str) -> str:
    proc = subprocess.run(
        ["bash", str(INSTALL), *args], capture_output=True, text=True, timeout=60, check=False
    )
    assert proc.returncode == 0, proc.stderr + proc.stdout
    return proc.stdout


def test_installer_syntax() -> None:
    subprocess.run(["bash", "-n", str(INSTALL)], check=True, timeout=10)


def test_staged_install_is_idempotent_and_keeps_config(tmp_path: Path) -> None:
    first = _install("--destdir", str(tmp_path), "--no-venv")
    assert "install config:" in first
    site = tmp_path / "etc/uwb-carto/site.toml"
    unit = tmp_path / "etc/systemd/system/uwb-edge.service"
    rules = tmp_path / "etc/udev/rules.d/99-uwb.rules"
    assert unit.read_bytes() == UNIT.read_bytes()
    assert rules.read_bytes() == RULES.read_bytes()
    site.write_text("# edited on site\n")
    second = _install("--destdir", str(tmp_path), "--no-venv")
    assert f"kept existing: {site}" in second
    assert site.read_text() == "# edited on site\n"
    assert "install:" not in second.replace("install config", "")  # nothing rewritten
    assert (tmp_path / "etc/uwb-carto/site.toml.example").is_file()


def test_dry_run_changes_nothing(tmp_path: Path) -> None:
    out = _install("--destdir", str(tmp_path / "stage"), "--dry-run")
    assert "would run:" in out and "pip install" in out
    assert not (tmp_path / "stage").exists()


def test_prefix_is_written_into_the_unit(tmp_path: Path) -> None:
    _install("--destdir", str(tmp_path), "--no-venv", "--prefix", "/srv/uwb")
    text = (tmp_path / "etc/systemd/system/uwb-edge.service").read_text()
    assert "ExecStart=/srv/uwb/venv/bin/uwb-edge run" in text
    assert "/opt/uwb-carto" not in text


def test_unit_settings() -> None:
    u = _unit()
    assert u["Service.Type"] == ["notify"]
    assert u["Service.NotifyAccess"] == ["main"]
    assert u["Service.Restart"] == ["on-failure"]
    assert int(u["Service.WatchdogSec"][0]) >= 3
    assert u["Service.ProtectSystem"] == ["strict"]
    assert u["Service.ProtectHome"] == ["yes"]
    assert u["Service.NoNewPrivileges"] == ["yes"]
    assert "dialout" in u["Service.SupplementaryGroups"][0]
    assert "/dev/uwb0 rw" in u["Service.DeviceAllow"]
    assert "Service.PrivateDevices" not in u  # the tag is a real device node


def test_unit_command_line_is_accepted_by_the_cli() -> None:
    (exec_start,) = _unit()["Service.ExecStart"]
    argv = shlex.split(exec_start)
    assert argv[0] == "/opt/uwb-carto/venv/bin/uwb-edge"
    args = build_parser().parse_args(argv[1:])
    assert args.command == "run"
    assert args.site == "/etc/uwb-carto/site.toml"
    assert args.zenoh == "/etc/uwb-carto/zenoh-edge.json5"
    from edge.sources import create_source

    src = create_source(args.source)  # the URL in the unit is valid
    assert src.url.path == "/dev/uwb0" and src.protocol == "dwm1001-lec"


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_analyze_verify(tmp_path: Path) -> None:
    exe = REPO / ".venv" / "bin" / "uwb-edge"
    if not exe.exists():
        pytest.skip("no .venv/bin/uwb-edge to stand in for the installed one")
    # verify checks that ExecStart exists: point it at this checkout's console script.
    unit = tmp_path / "uwb-edge.service"
    unit.write_text(UNIT.read_text().replace("/opt/uwb-carto/venv/bin/uwb-edge", str(exe)))
    proc = subprocess.run(
        ["systemd-analyze", "verify", str(unit)],
        capture_output=True, text=True, timeout=30, check=False,
    )  # fmt: skip
    assert proc.returncode == 0 and proc.stderr.strip() == "", proc.stderr


def test_udev_rule_lines() -> None:
    lines = [ln for ln in RULES.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    vendors = set()
    for ln in lines:
        for needed in (
            'SUBSYSTEM=="tty"',
            'SYMLINK+="uwb0"',
            'GROUP="dialout"',
            'MODE="0660"',
            'ENV{ID_MM_DEVICE_IGNORE}="1"',
        ):
            assert needed in ln, (needed, ln)
        vendors.add(ln.split('ATTRS{idVendor}=="')[1][:4])
    assert vendors == {"1366", "10c4", "1a86"}  # J-Link CDC, CP210x, CH340
    # every comma-separated item is KEY[{attr}] op "value" (a typo makes udev skip it)
    item = re.compile(r'^[A-Z_]+(\{[A-Za-z_]+\})?(==|\+=|=)"[^"]*"$')
    for ln in lines:
        for part in ln.split(", "):
            assert item.match(part), part
