"""Headless Chromium driven over its DevTools pipe: open a page, wait, evaluate, screenshot.

No browser-automation package: Chromium's ``--remote-debugging-pipe`` speaks the
DevTools protocol as NUL-terminated JSON on file descriptors 3 (in) and 4 (out), which
the standard library can drive. Used by the browser test of ``uwb-carto view --web`` and
by anyone who wants a screenshot of a page served on loopback.

Public API: ``find_chromium()``, ``Browser`` (a context manager: ``open(url)``,
``evaluate(expr)``, ``screenshot(path)``, ``wait_for(expr, timeout_s)``), ``BrowserError``.
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

# The flags the project's tests use: no sandbox (root in CI), software rendering, and
# nothing that reaches beyond loopback (no QUIC, sync, component updates, first-run).
FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
)


class BrowserError(RuntimeError):
    """Chromium is missing, died, or a DevTools command failed or timed out."""


def find_chromium() -> str | None:
    """Path of a Chromium binary (``$CHROMIUM``, ``chromium``, ``chromium-browser``), or None."""
    env = os.environ.get("CHROMIUM")
    if env:
        return env if Path(env).exists() else None
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


class Browser:
    """One headless Chromium with one page, driven over the DevTools pipe.

    Args:
        width: Window width (px).
        height: Window height (px).
        binary: Chromium binary; default ``find_chromium()``.

    Raises:
        BrowserError: no Chromium found, or it did not start.
    """

    def __init__(self, width: int = 1600, height: int = 1000, binary: str | None = None):
        exe = binary or find_chromium()
        if exe is None:
            raise BrowserError("no Chromium found (install Debian's chromium or set $CHROMIUM)")
        self._profile = tempfile.mkdtemp(prefix="uwbcarto-chromium-")
        r_in, self._w = os.pipe()   # we write commands -> chromium reads fd 3
        self._r, w_out = os.pipe()  # chromium writes fd 4 -> we read
        # In the child, the pipe ends move onto the descriptors Chromium expects. They go
        # through fresh copies first: one of them may already be 3 or 4, and os.pipe's
        # descriptors are not inheritable (dup2 makes inheritable ones).
        def _fds() -> None:
            a, b = os.dup(r_in), os.dup(w_out)
            os.dup2(a, 3)
            os.dup2(b, 4)

        self.proc = subprocess.Popen(
            [exe, *FLAGS, f"--user-data-dir={self._profile}", f"--window-size={width},{height}",
             "--remote-debugging-pipe", "about:blank"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            preexec_fn=_fds, close_fds=False,
        )
        os.close(r_in)
        os.close(w_out)
        self._buf = b""
        self._id = 0
        self._session: str | None = None
        self.events: list[dict[str, Any]] = []
        self.console: list[str] = []
        targets = self._call("Target.getTargets")["targetInfos"]
        page = next((t for t in targets if t["type"] == "page"), None)
        if page is None:
            tid = self._call("Target.createTarget", url="about:blank")["targetId"]
        else:
            tid = page["targetId"]
        self._session = self._call("Target.attachToTarget", targetId=tid, flatten=True)[
            "sessionId"]
        self._call("Page.enable")
        self._call("Runtime.enable")
        self._call("Emulation.setDeviceMetricsOverride", width=width, height=height,
                   deviceScaleFactor=1, mobile=False)

    # -- protocol ---------------------------------------------------------------
    def _send(self, method: str, params: dict[str, Any], session: str | None) -> int:
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method, "params": params}
        if session:
            msg["sessionId"] = session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        return self._id

    def _read_one(self, timeout_s: float) -> dict[str, Any]:
        import select

        end = time.monotonic() + timeout_s
        while b"\0" not in self._buf:
            left = end - time.monotonic()
            if left <= 0:
                raise BrowserError("DevTools: no answer in time")
            ready, _, _ = select.select([self._r], [], [], left)
            if ready:
                chunk = os.read(self._r, 1 << 20)
                if not chunk:
                    raise BrowserError("Chromium closed the DevTools pipe (it died?)")
                self._buf += chunk
        raw, self._buf = self._buf.split(b"\0", 1)
        obj: dict[str, Any] = json.loads(raw)
        return obj

    def _call(self, method: str, timeout_s: float = 30.0, **params: Any) -> dict[str, Any]:
        session = None if method.startswith("Target.") else self._session
        mid = self._send(method, params, session)
        while True:
            msg = self._read_one(timeout_s)
            if msg.get("id") == mid:
                if "error" in msg:
                    raise BrowserError(f"DevTools {method}: {msg['error']}")
                result: dict[str, Any] = msg.get("result", {})
                return result
            self._event(msg)

    def _event(self, msg: dict[str, Any]) -> None:
        if msg.get("method") == "Runtime.consoleAPICalled":
            args = msg["params"].get("args", [])
            self.console.append(" ".join(str(a.get("value", a.get("description", "")))
                                         for a in args))
        elif "method" in msg:
            self.events.append(msg)

    # -- page -------------------------------------------------------------------
    def open(self, url: str, timeout_s: float = 30.0) -> None:
        """Navigate and wait for the load event."""
        self.events.clear()
        self._call("Page.navigate", url=url)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if any(e.get("method") == "Page.loadEventFired" for e in self.events):
                return
            try:
                self._event(self._read_one(max(0.05, end - time.monotonic())))
            except BrowserError:
                break
        raise BrowserError(f"{url} did not load within {timeout_s:g} s")

    def evaluate(self, expression: str) -> Any:
        """The value of a JavaScript expression in the page (awaits promises)."""
        r = self._call("Runtime.evaluate", expression=expression, returnByValue=True,
                       awaitPromise=True)
        if "exceptionDetails" in r:
            raise BrowserError(f"JavaScript error: {r['exceptionDetails']}")
        return r.get("result", {}).get("value")

    def wait_for(self, expression: str, timeout_s: float = 60.0, poll_s: float = 0.5) -> Any:
        """Poll a JavaScript expression until it is truthy; its value (BrowserError on timeout)."""
        end = time.monotonic() + timeout_s
        while True:
            v = self.evaluate(expression)
            if v:
                return v
            if time.monotonic() > end:
                raise BrowserError(f"timed out after {timeout_s:g} s waiting for {expression!r}")
            time.sleep(poll_s)

    def screenshot(self, path: Path | str, timeout_s: float = 90.0) -> Path:
        """Write a PNG of the page (a busy software-rendered page can take a while)."""
        data = self._call("Page.captureScreenshot", timeout_s=timeout_s, format="png")["data"]
        p = Path(path)
        p.write_bytes(base64.b64decode(data))
        return p

    def close(self) -> None:
        """Close Chromium and remove its profile."""
        try:
            self._send("Browser.close", {}, None)
            self.proc.wait(5)
        except Exception:
            self.proc.kill()
            self.proc.wait()
        finally:
            for fd in (self._w, self._r):
                with contextlib.suppress(OSError):
                    os.close(fd)
            shutil.rmtree(self._profile, ignore_errors=True)

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
