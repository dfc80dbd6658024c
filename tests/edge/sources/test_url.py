import pytest

from edge.errors import SourceError
from edge.sources import ReplaySource, SerialSource, create_source, parse_source_url, schemes


def test_schemes_registered() -> None:
    assert {"serial", "replay"} <= set(schemes())


def test_parse_serial_url() -> None:
    u = parse_source_url("serial:///dev/uwb0?baud=921600&protocol=linktrack")
    assert (u.scheme, u.path, dict(u.params)) == (
        "serial",
        "/dev/uwb0",
        {"baud": "921600", "protocol": "linktrack"},
    )


def test_replay_relative_path() -> None:
    assert parse_source_url("replay://captures/run1.log?speed=2").path == "captures/run1.log"


def test_serial_source_fields() -> None:
    src = create_source("serial:///dev/uwb0?baud=57600&idle_s=0&listen_s=1.5")
    assert isinstance(src, SerialSource)
    assert (src.port, src.baud, src.idle_timeout_s, src.listen_s) == ("/dev/uwb0", 57600, None, 1.5)
    assert src.protocol == "dwm1001-lec"


def test_replay_source_fields() -> None:
    src = create_source("replay://x.log?speed=0&stamp=capture&protocol=dwm1001-lec")
    assert isinstance(src, ReplaySource)
    assert (src.speed, src.stamp_mode, src.reopenable) == (0.0, "capture", False)


@pytest.mark.parametrize(
    ("url", "fragment"),
    [
        ("/dev/uwb0", "has no scheme"),
        ("usb:///dev/uwb0", "unknown scheme 'usb'; known: replay, serial"),
        ("serial://", "names no device or file"),
        ("serial:///dev/uwb0?baud=fast", "parameter 'baud' must be an integer, got 'fast'"),
        ("serial:///dev/uwb0?baud=0", "parameter 'baud' must be >= 1"),
        ("serial:///dev/uwb0?bauds=9600", "unknown parameter(s) bauds for serial://"),
        ("serial:///dev/uwb0?baud=1&baud=2", "parameter 'baud' given twice"),
        ("serial:///dev/uwb0?baud=", "parameter 'baud' has no value"),
        ("serial:///dev/uwb0?protocol=dwm9999", "unknown protocol 'dwm9999'; known:"),
        ("serial:///dev/uwb0?init=maybe", "parameter 'init' must be one of auto, none"),
        ("replay://x.log?speed=-1", "parameter 'speed' must be in [0.0"),
        ("replay://x.log?speed=nan", "parameter 'speed' must be in"),
        ("replay://x.log?baud=9600", "unknown parameter(s) baud for replay://"),
        ("serial:///dev/uwb0#frag", "fragments"),
    ],
)
def test_bad_urls_name_the_problem(url: str, fragment: str) -> None:
    with pytest.raises(SourceError) as info:
        create_source(url)
    assert fragment in str(info.value)
