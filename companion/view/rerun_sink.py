"""The thin Rerun shell of ``uwb-carto view``: ``Frame`` values in, ``rr.log`` calls out.

``RerunSink(target, ...)`` opens one recording stream and sends it to a native viewer
(``spawn``), an ``.rrd`` file (``save``), or a gRPC server with the web viewer served
locally (``web``: ``http://127.0.0.1:<web_port>``; the page connects back to the
in-process gRPC server). ``blueprint(robots)`` lays the viewer out: the site from above
on the left, the time series on the right.

Rerun's 2D view draws y downwards (the image convention), so this shell logs every
``world/`` point as ``(x, −y)``: the site is seen from above with y up (anchors on the
wall they are on), and hovering shows −y. (A mirroring transform on ``world`` keeps the
values but misplaces the labels in 0.41.) The model's values stay in site coordinates.
"""

from __future__ import annotations

import time
from typing import Any, Literal

from companion.view.model import (
    FACTOR_NAMES,
    RANGE_SERIES,
    Arrows,
    Boxes,
    Clear,
    Frame,
    Lines,
    Points,
    Scalar,
    Text,
    ViewError,
)

Target = Literal["spawn", "save", "web"]



def blueprint(robots: tuple[str, ...]) -> Any:
    """The default layout: the site from above, and the time series of each robot."""
    import rerun.blueprint as rrb

    def series(robot: str) -> list[Any]:
        p = f"/plots/{robot}"
        return [
            rrb.TimeSeriesView(name=f"{robot}: drift and true error (m)",
                               contents=[f"+ {p}/drift", f"+ {p}/error"]),
            rrb.TimeSeriesView(name=f"{robot}: weight, ai_boost, landmark sent",
                               contents=[f"+ {p}/weight", f"+ {p}/ai_boost", f"+ {p}/landmark"]),
            rrb.TimeSeriesView(name=f"{robot}: weight factors",
                               contents=[f"+ {p}/factors"]),
            rrb.TimeSeriesView(name=f"{robot}: drift velocity (m/s)",
                               contents=[f"+ {p}/drift_velocity"]),
            rrb.TimeSeriesView(name=f"{robot}: ranges raw/filtered (m)",
                               contents=[f"+ {p}/ranges/**"]),
            rrb.TextLogView(name=f"{robot}: empty lists and switches",
                            contents=[f"+ {p}/reason"]),
        ]

    if robots:
        plots: list[Any] = [v for r in robots for v in series(r)]
    else:
        plots = [rrb.TimeSeriesView(name="time series", origin="/plots"),
                 rrb.TextLogView(name="empty lists and switches", origin="/plots")]
    # The corridor is long and narrow: the site view takes the full width on top.
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Spatial2DView(name="site from above (y up)", origin="/world"),
            rrb.Grid(*plots, grid_columns=3),
            row_shares=[2, 3],
        ),
        rrb.TimePanel(state="collapsed", play_state="following"),
        collapse_panels=True,
    )


class RerunSink:
    """One Rerun recording stream and where it goes.

    Args:
        target: ``spawn`` (native viewer), ``save`` (``path``) or ``web``.
        robots: Robots for the layout ("" = unknown: a generic layout).
        path: The ``.rrd`` for ``save``.
        web_port: Port of the web viewer (``web``).
        grpc_port: Port of the gRPC server (``web``).
        open_browser: ``web``: open the system browser.
        application_id: Rerun application id.
        server_memory: ``web``: what the gRPC server keeps for viewers that connect later
            (oldest data dropped first), e.g. ``64MiB``; bounds the command's memory.
        batch_s: Time series are sent in batches at most this old (wall time).

    Raises:
        ViewError: the viewer cannot be started or the file not written.
    """

    def __init__(
        self,
        target: Target,
        robots: tuple[str, ...] = (),
        path: str | None = None,
        web_port: int = 9090,
        grpc_port: int = 9876,
        open_browser: bool = True,
        application_id: str = "uwb-carto",
        server_memory: str = "64MiB",
        batch_s: float = 0.25,
    ) -> None:
        import rerun as rr

        self._rr = rr
        self.rec: Any = rr.RecordingStream(application_id)
        bp = blueprint(robots)
        self.url: str | None = None
        try:
            if target == "spawn":
                self.rec.spawn(default_blueprint=bp)
            elif target == "save":
                if not path:
                    raise ViewError("--save needs a file name")
                self.rec.save(path, default_blueprint=bp)
            elif target == "web":
                # CORS: the page comes from the web viewer's port, the data from this one.
                grpc = self.rec.serve_grpc(grpc_port=grpc_port, default_blueprint=bp,
                                           cors_allow_origin=["*"],
                                           server_memory_limit=server_memory)
                rr.serve_web_viewer(web_port=web_port, open_browser=open_browser,
                                    connect_to=grpc)
                self.url = f"http://127.0.0.1:{web_port}/?url={_quote(grpc)}"
            else:
                raise ViewError(f"unknown view target {target!r}")
        except ViewError:
            raise
        except Exception as err:  # rerun raises RuntimeError/OSError with its own text
            raise ViewError(f"cannot start the Rerun {target}: {err}") from err
        self._series_named: set[str] = set()
        # Scalars are batched per entity and sent as columns: one rr.log per value costs
        # ~30 µs, which at 20 Hz x 20 series was most of the command's CPU.
        self._scalars: dict[str, tuple[list[float], list[Any]]] = {}
        self._batch_s = batch_s
        self._last_send = time.monotonic()

    def log(self, frame: Frame | None) -> None:
        """Log every item of a frame at its stamp (static when the stamp is None)."""
        if frame is None or not frame.items:
            return
        rr, rec = self._rr, self.rec
        static = frame.stamp_ns is None
        if frame.stamp_ns is not None:
            rec.set_time("stamp", timestamp=frame.stamp_ns / 1e9)
        for it in frame.items:
            if isinstance(it, Scalar):
                if frame.stamp_ns is not None:
                    ts, vs = self._scalars.setdefault(it.path, ([], []))
                    ts.append(frame.stamp_ns / 1e9)
                    vs.append(it.value)
            elif isinstance(it, Points):
                rec.log(it.path, rr.Points2D(_flip(it.xy), colors=it.colors or None,
                                             radii=it.radii or None,
                                             labels=it.labels or None), static=static)
            elif isinstance(it, Lines):
                rec.log(it.path, rr.LineStrips2D([_flip(st) for st in it.strips],
                                                 colors=it.colors or None, radii=it.radii or None,
                                                 labels=it.labels or None), static=static)
            elif isinstance(it, Arrows):
                rec.log(it.path, rr.Arrows2D(origins=_flip(it.origins), vectors=_flip(it.vectors),
                                             colors=it.colors or None, radii=it.radii or None,
                                             labels=it.labels or None), static=static)
            elif isinstance(it, Boxes):
                rec.log(it.path, rr.Boxes2D(mins=[(x, -y - h) for (x, y), (_, h) in
                                                  zip(it.mins, it.sizes, strict=True)],
                                            sizes=it.sizes,
                                            colors=it.colors or None, labels=it.labels or None,
                                            draw_order=-10.0), static=static)
            elif isinstance(it, Text):
                rec.log(it.path, rr.TextLog(it.text, level=it.level))
            elif isinstance(it, Clear):
                rec.log(it.path, rr.Clear(recursive=False))
        if time.monotonic() - self._last_send >= self._batch_s:
            self._send_scalars()

    def _send_scalars(self) -> None:
        import numpy as np

        rr = self._rr
        self._last_send = time.monotonic()
        for path, (ts, vs) in self._scalars.items():
            if not ts:
                continue
            idx = [rr.TimeColumn("stamp", timestamp=np.asarray(ts))]
            if isinstance(vs[0], tuple):
                arr = np.asarray(vs, dtype=float)
                col = rr.Scalars.columns(scalars=arr.ravel()).partition([arr.shape[1]] * len(vs))
            else:
                col = rr.Scalars.columns(scalars=np.asarray(vs, dtype=float))
            self.rec.send_columns(path, indexes=idx, columns=col)
            ts.clear()
            vs.clear()

    def name_series(self, robot: str, anchors: tuple[str, ...] = ()) -> None:
        """Static series names, so the legends read ``drift``, ``weight``... (once per robot)."""
        if robot in self._series_named:
            return
        self._series_named.add(robot)
        rr = self._rr
        p = f"plots/{robot}"
        for name in ("drift", "error", "drift_velocity", "weight", "ai_boost", "landmark"):
            self.rec.log(f"{p}/{name}", rr.SeriesLines(names=name), static=True)
        self.rec.log(f"{p}/factors", rr.SeriesLines(names=list(FACTOR_NAMES)), static=True)
        for a in anchors:
            self.rec.log(f"{p}/ranges/{a}", rr.SeriesLines(
                names=[f"{a} {n}" for n in RANGE_SERIES]), static=True)

    def flush(self) -> None:
        """Send what is buffered."""
        self._send_scalars()
        self.rec.flush()

    def close(self) -> None:
        """Flush and close the stream (the ``.rrd`` is complete after this)."""
        try:
            self.flush()
        finally:
            self.rec.disconnect()


def _quote(url: str) -> str:
    from urllib.parse import quote

    return quote(url, safe="")


def _flip(xy: tuple[tuple[float, float], ...]) -> list[tuple[float, float]]:
    return [(x, -y) for x, y in xy]
