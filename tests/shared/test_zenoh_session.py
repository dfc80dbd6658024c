"""Secure defaults and config errors of ``shared.zenoh_session`` (real Zenoh configs)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from shared.errors import ConfigError
from shared.zenoh_session import (
    LOOPBACK_LISTEN,
    ZenohOptions,
    build_config,
    is_local_endpoint,
    open_session,
)

zenoh = pytest.importorskip("zenoh")

REPO = Path(__file__).resolve().parents[2]


def _get(conf: object, key: str) -> object:
    return json.loads(conf.get_json(key))  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("endpoint", "local"),
    [
        ("tcp/127.0.0.1:7447", True),
        ("tcp/127.3.2.1:7447", True),
        ("tls/[::1]:7447", True),
        ("tcp/localhost:0", True),
        ("unixsock-stream//run/uwb.sock", True),
        ("tcp/0.0.0.0:7447", False),
        ("tcp/[::]:7447", False),
        ("tcp/192.168.1.20:7447", False),
        ("tcp/robot1.local:7447", False),
        ("nonsense", False),
    ],
)
def test_local_endpoints(endpoint: str, local: bool) -> None:
    assert is_local_endpoint(endpoint) is local


def test_no_config_listens_on_loopback_with_scouting_off() -> None:
    conf = build_config(ZenohOptions())
    assert _get(conf, "listen/endpoints") == [LOOPBACK_LISTEN]
    assert _get(conf, "scouting/multicast/enabled") is False
    assert _get(conf, "scouting/gossip/enabled") is False
    open_session(ZenohOptions()).close()  # Zenoh accepts it: a real session opens


@pytest.mark.parametrize("flag", ["connect", "listen"])
def test_no_config_refuses_a_plain_endpoint_off_loopback(flag: str) -> None:
    opts = ZenohOptions(**{flag: ("tcp/192.168.1.20:7447",)})  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=rf"refusing --{flag} tcp/192.168.1.20:7447.*--insecure"):
        build_config(opts)


def test_insecure_restores_zenoh_defaults(caplog: pytest.LogCaptureFixture) -> None:
    conf = build_config(ZenohOptions(insecure=True, connect=("tcp/192.168.1.20:7447",)))
    assert _get(conf, "connect/endpoints") == ["tcp/192.168.1.20:7447"]
    assert "INSECURE" in caplog.text
    conf = build_config(ZenohOptions(insecure=True))
    assert _get(conf, "scouting/multicast/enabled") in (True, None)  # Zenoh's own default


def test_config_file_is_used_as_written() -> None:
    conf = build_config(ZenohOptions(config_file=str(REPO / "deploy/zenoh-loopback.json5")))
    assert _get(conf, "listen/endpoints") == ["tcp/127.0.0.1:7447"]


def test_missing_config_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=rf"{tmp_path}/nope.json5: Zenoh config file not found"):
        build_config(ZenohOptions(config_file=str(tmp_path / "nope.json5")))


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("{ mode: 'client', connect: { endpoints: [ }", "expected array"),
        ("{ mode: 'client', bogus: 1 }", "unknown field `bogus`"),
    ],
)
def test_malformed_config_names_the_file_not_rust(tmp_path: Path, text: str, problem: str) -> None:
    path = tmp_path / "bad.json5"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        build_config(ZenohOptions(config_file=str(path)))
    msg = str(info.value)
    assert msg.startswith(f"{path}: invalid Zenoh config")
    assert problem in msg
    assert ".rs:" not in msg


def test_missing_certificate_is_named_with_its_path(tmp_path: Path) -> None:
    # The shipped edge config expects the credentials in /etc/uwb-carto/tls/.
    text = (REPO / "deploy/zenoh-edge.json5").read_text()
    tls = tmp_path / "tls"
    tls.mkdir()
    (tls / "ca.pem").write_text("x")
    (tls / "key.pem").write_text("x")
    path = tmp_path / "edge.json5"
    path.write_text(text.replace("/etc/uwb-carto/tls", str(tls)))
    with pytest.raises(ConfigError) as info:
        build_config(ZenohOptions(config_file=str(path)))
    assert str(info.value).startswith(
        f"{path}: transport/link/tls/connect_certificate: file {tls}/cert.pem not found"
    )
