from edge.protocols import Event, Frame, ParseErrorEvent, RawRange
from edge.protocols.base import LineParser
from tools.fuzz import fuzz_parsers


def test_bounded_fuzz_run_all_parsers() -> None:
    summary = fuzz_parsers.run(20_000, seed=7, quiet=True)
    assert summary["chunks"] >= 20_000
    assert summary["exceptions"] == 0
    assert summary["frames_lost"] == 0
    assert summary["frames_expected"] > 1500  # type: ignore[operator]
    assert summary["max_buffer_bytes"] <= 4096  # type: ignore[operator]


def test_cli_prints_json_last(capsys) -> None:  # type: ignore[no-untyped-def]
    assert fuzz_parsers.main(["--chunks", "500", "--seed", "3"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith("{") and '"frames_lost": 0' in last


class _Fragile(LineParser):
    """Raises on a byte, and forgets every third good line: the fuzzer must see both."""

    name = "test-fragile"

    def __init__(self, max_buffer: int = 4096) -> None:
        super().__init__(max_buffer)
        self.n = 0

    def feed(self, data: bytes) -> list[Event]:
        if b"\xfe" in data:
            raise ValueError("boom")
        return super().feed(data)

    def parse_line(self, text: str, raw: bytes) -> list[Event]:
        if text == "ok":
            self.n += 1
            if self.n % 3 == 0 and self.n > 1:
                return []
            return [Frame(self.name, (RawRange("A", 1.0),))]
        return [ParseErrorEvent("bad_line", raw)]


class _Hoarder(_Fragile):
    def feed(self, data: bytes) -> list[Event]:
        self._buf += data  # never bounded
        return []


def test_fuzzer_detects_exceptions_and_lost_frames() -> None:
    r = fuzz_parsers.fuzz_protocol("test", 3000, 1, factory=_Fragile, valid=[b"ok\n"], noise=[])
    assert r.exceptions > 0 and "boom" in r.first_exception
    assert r.frames_lost > 0


def test_fuzzer_detects_unbounded_buffer() -> None:
    r = fuzz_parsers.fuzz_protocol(
        "test", 2000, 1, max_buffer=256, factory=_Hoarder, valid=[b"ok\n"], noise=[]
    )
    assert r.exceptions > 0 and "max_buffer" in r.first_exception
