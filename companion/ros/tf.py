"""A small TF buffer: Cartographer's map→base pose from ``/tf`` (or ``tracked_pose``).

Pure (no I/O). Public API:

* ``TfBuffer(map_frame="map", odom_frame="odom", base_frame="base_link", ...)``:
  ``add(transform)``, ``add_all(transforms) -> bool`` (True when a base-chain edge was
  updated), ``lookup(stamp_ns) -> Pose2D`` (map→base at that stamp, interpolated),
  ``lookup_transform(stamp_ns) -> Transform`` (the full 3-D composition),
  ``latest_stamp() -> int | None`` and ``latest_pose() -> Pose2D``.
  With ``odom_frame=None`` (or ``""``) it reads a direct map→base transform instead.
* ``pose_from_tracked_pose(pose, map_frame="map") -> Pose2D`` for Cartographer's
  ``tracked_pose`` (``publish_tracked_pose = true``).
* Quaternion helpers ``yaw_of``, ``quat_mul``, ``quat_slerp``, ``rotate``.

Every failure is a ``TransformError`` that says which edge, which stamps and why:
missing (never received), before the kept history, or stale (the newest sample is
older than the requested stamp by more than the extrapolation tolerance). Within the
tolerance the newest sample is held, never extrapolated.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterable
from typing import Final

from companion.core.fusion import Pose2D
from companion.errors import TransformError
from companion.ros.messages import PoseStamped, Transform

_NS: Final = 1e9
Quat = tuple[float, float, float, float]
"""(x, y, z, w)."""
Vec = tuple[float, float, float]


def quat_mul(a: Quat, b: Quat) -> Quat:
    """Hamilton product ``a * b`` of (x, y, z, w) quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def _normalize(q: Quat) -> Quat:
    n = math.sqrt(sum(c * c for c in q))
    if not n > 1e-12 or not math.isfinite(n):
        raise TransformError(f"quaternion {q} has no usable norm")
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def rotate(q: Quat, v: Vec) -> Vec:
    """Rotate vector ``v`` by unit quaternion ``q``."""
    x, y, z, w = q
    vx, vy, vz = v
    # v' = v + 2w (u × v) + 2 u × (u × v), u = (x, y, z)
    cx = y * vz - z * vy
    cy = z * vx - x * vz
    cz = x * vy - y * vx
    return (
        vx + 2.0 * (w * cx + y * cz - z * cy),
        vy + 2.0 * (w * cy + z * cx - x * cz),
        vz + 2.0 * (w * cz + x * cy - y * cx),
    )


def quat_slerp(a: Quat, b: Quat, t: float) -> Quat:
    """Spherical linear interpolation from ``a`` (t=0) to ``b`` (t=1), shortest arc."""
    dot = sum(x * y for x, y in zip(a, b, strict=True))
    if dot < 0.0:
        b = (-b[0], -b[1], -b[2], -b[3])
        dot = -dot
    if dot > 0.9995:  # nearly parallel: lerp is exact enough and avoids 0/0
        return _normalize(tuple(x + t * (y - x) for x, y in zip(a, b, strict=True)))  # type: ignore[arg-type]
    theta = math.acos(min(1.0, dot))
    s = math.sin(theta)
    wa = math.sin((1.0 - t) * theta) / s
    wb = math.sin(t * theta) / s
    return (
        wa * a[0] + wb * b[0],
        wa * a[1] + wb * b[1],
        wa * a[2] + wb * b[2],
        wa * a[3] + wb * b[3],
    )


def yaw_of(q: Quat) -> float:
    """Yaw (rotation about z, rad in (-π, π]) of an (x, y, z, w) quaternion."""
    x, y, z, w = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _quat(t: Transform) -> Quat:
    return (t.qx, t.qy, t.qz, t.qw)


def compose(a: Transform, b: Transform) -> Transform:
    """``a * b``: the pose of ``b.child`` in ``a.parent`` (requires ``a.child == b.parent``).

    The stamp is the later of the two (the composition is valid at the query stamp).
    """
    if a.child != b.parent:
        raise TransformError(f"cannot compose {a.parent}->{a.child} with {b.parent}->{b.child}")
    qa = _quat(a)
    px, py, pz = rotate(qa, (b.x, b.y, b.z))
    q = quat_mul(qa, _quat(b))
    return Transform(
        stamp_ns=max(a.stamp_ns, b.stamp_ns),
        parent=a.parent,
        child=b.child,
        x=a.x + px,
        y=a.y + py,
        z=a.z + pz,
        qx=q[0],
        qy=q[1],
        qz=q[2],
        qw=q[3],
    )


def interpolate(a: Transform, b: Transform, stamp_ns: int) -> Transform:
    """Transform at ``stamp_ns`` between samples ``a`` and ``b`` (linear + slerp)."""
    span = b.stamp_ns - a.stamp_ns
    t = 0.0 if span <= 0 else (stamp_ns - a.stamp_ns) / span
    q = quat_slerp(_normalize(_quat(a)), _normalize(_quat(b)), t)
    return Transform(
        stamp_ns=stamp_ns,
        parent=a.parent,
        child=a.child,
        x=a.x + t * (b.x - a.x),
        y=a.y + t * (b.y - a.y),
        z=a.z + t * (b.z - a.z),
        qx=q[0],
        qy=q[1],
        qz=q[2],
        qw=q[3],
    )


class _Edge:
    """The kept history of one parent→child transform, sorted by stamp."""

    def __init__(self, parent: str, child: str, max_samples: int) -> None:
        self.parent = parent
        self.child = child
        self.max_samples = max_samples
        self.stamps: list[int] = []
        self.samples: list[Transform] = []

    def add(self, t: Transform, history_ns: int) -> None:
        i = bisect.bisect_left(self.stamps, t.stamp_ns)
        if i < len(self.stamps) and self.stamps[i] == t.stamp_ns:
            self.samples[i] = t  # same stamp again: the newer message wins
        else:
            self.stamps.insert(i, t.stamp_ns)
            self.samples.insert(i, t)
        # Bound by time and by count, whichever is tighter.
        cutoff = self.stamps[-1] - history_ns
        drop = bisect.bisect_left(self.stamps, cutoff)
        drop = max(drop, len(self.stamps) - self.max_samples)
        if drop > 0:
            del self.stamps[:drop]
            del self.samples[:drop]

    @property
    def name(self) -> str:
        return f"{self.parent}->{self.child}"

    def at(self, stamp_ns: int, max_extrapolation_ns: int) -> Transform:
        if not self.stamps:
            raise TransformError(f"missing transform {self.name}: none received yet")
        newest = self.stamps[-1]
        oldest = self.stamps[0]
        if stamp_ns > newest:
            lag = stamp_ns - newest
            if lag > max_extrapolation_ns:
                raise TransformError(
                    f"stale transform {self.name}: newest sample is {lag / _NS:.3f} s older "
                    f"than the requested stamp (extrapolation limit "
                    f"{max_extrapolation_ns / _NS:.3f} s)"
                )
            s = self.samples[-1]
            return Transform(stamp_ns, s.parent, s.child, s.x, s.y, s.z, s.qx, s.qy, s.qz, s.qw)
        if stamp_ns < oldest:
            raise TransformError(
                f"transform {self.name} requested {(oldest - stamp_ns) / _NS:.3f} s before "
                f"the oldest kept sample (history too short or stamp too old)"
            )
        i = bisect.bisect_left(self.stamps, stamp_ns)
        if self.stamps[i] == stamp_ns:
            return self.samples[i]
        return interpolate(self.samples[i - 1], self.samples[i], stamp_ns)


class TfBuffer:
    """Keeps recent transforms and answers "where is the base in the map at stamp t".

    Args:
        map_frame: Cartographer's ``map_frame``.
        odom_frame: The odom frame between map and base, or None/"" when Cartographer
            publishes map→base directly (``provide_odom_frame = false`` with
            ``published_frame = base_link``).
        base_frame: The robot frame whose pose is wanted (the tracking frame).
        history_s: How much history each edge keeps (s).
        max_samples: Upper bound of samples per edge.
        max_extrapolation_s: How far past the newest odom→base (or map→base) sample a
            lookup may go, holding the newest value.
        map_odom_extrapolation_s: The same for map→odom, which Cartographer may publish
            more slowly than the robot's odometry when they come separately.
    """

    def __init__(
        self,
        map_frame: str = "map",
        odom_frame: str | None = "odom",
        base_frame: str = "base_link",
        history_s: float = 10.0,
        max_samples: int = 2000,
        max_extrapolation_s: float = 0.1,
        map_odom_extrapolation_s: float = 0.5,
    ) -> None:
        if history_s <= 0 or max_samples < 2:
            raise TransformError("TF history must be > 0 s and keep at least 2 samples")
        self.map_frame = map_frame.lstrip("/")
        self.odom_frame = (odom_frame or "").lstrip("/") or None
        self.base_frame = base_frame.lstrip("/")
        self._history_ns = round(history_s * _NS)
        self._max_samples = max_samples
        self._extra_ns = round(max_extrapolation_s * _NS)
        self._map_odom_extra_ns = round(map_odom_extrapolation_s * _NS)
        if self.odom_frame is None:
            self._chain = [_Edge(self.map_frame, self.base_frame, max_samples)]
        else:
            self._chain = [
                _Edge(self.map_frame, self.odom_frame, max_samples),
                _Edge(self.odom_frame, self.base_frame, max_samples),
            ]
        self._by_name = {(e.parent, e.child): e for e in self._chain}

    @property
    def frames(self) -> tuple[str, ...]:
        """The frames of the chain, map first."""
        return (self._chain[0].parent, *(e.child for e in self._chain))

    def add(self, t: Transform) -> bool:
        """Add one transform; True if it is an edge of the base chain (else ignored)."""
        edge = self._by_name.get((t.parent.lstrip("/"), t.child.lstrip("/")))
        if edge is None:
            return False
        values = (t.x, t.y, t.z, t.qx, t.qy, t.qz, t.qw)
        if not all(math.isfinite(v) for v in values):
            raise TransformError(f"transform {edge.name} at {t.stamp_ns} has non-finite values")
        edge.add(t, self._history_ns)
        return True

    def add_all(self, transforms: Iterable[Transform]) -> bool:
        """Add every transform of a TFMessage; True if any base-chain edge was updated.

        Non-finite transforms are skipped (and reported by raising after the others
        are added, so one bad entry does not hide the good ones).
        """
        updated = False
        bad: TransformError | None = None
        for t in transforms:
            try:
                updated = self.add(t) or updated
            except TransformError as err:
                bad = err
        if bad is not None:
            raise bad
        return updated

    def latest_stamp(self) -> int | None:
        """Stamp of the newest sample of the fastest edge (odom→base or map→base)."""
        last = self._chain[-1]
        return last.stamps[-1] if last.stamps else None

    def lookup_transform(self, stamp_ns: int) -> Transform:
        """The composed map→base ``Transform`` at ``stamp_ns``.

        Raises:
            TransformError: an edge is missing, stale or the stamp predates the history.
        """
        if len(self._chain) == 1:
            return self._chain[0].at(stamp_ns, self._extra_ns)
        map_odom = self._chain[0].at(stamp_ns, self._map_odom_extra_ns)
        odom_base = self._chain[1].at(stamp_ns, self._extra_ns)
        out = compose(map_odom, odom_base)
        return Transform(
            stamp_ns, out.parent, out.child, out.x, out.y, out.z, out.qx, out.qy, out.qz, out.qw
        )

    def lookup(self, stamp_ns: int) -> Pose2D:
        """The base's 2-D pose in the map frame at ``stamp_ns``.

        Raises:
            TransformError: see ``lookup_transform``.
        """
        t = self.lookup_transform(stamp_ns)
        return Pose2D(stamp_ns=stamp_ns, x=t.x, y=t.y, yaw=yaw_of(_quat(t)))

    def latest_pose(self) -> Pose2D:
        """The pose at ``latest_stamp()``.

        Raises:
            TransformError: nothing received yet, or the other edge is missing/stale.
        """
        stamp = self.latest_stamp()
        if stamp is None:
            raise TransformError(f"missing transform {self._chain[-1].name}: none received yet")
        return self.lookup(stamp)


def pose_from_tracked_pose(pose: PoseStamped, map_frame: str = "map") -> Pose2D:
    """A ``Pose2D`` from Cartographer's ``tracked_pose`` (the tracking frame in the map).

    Raises:
        TransformError: the pose is in another frame, or its orientation is unusable.
    """
    if pose.frame_id.lstrip("/") != map_frame.lstrip("/"):
        raise TransformError(
            f"tracked_pose is in frame {pose.frame_id!r}, expected the map frame {map_frame!r}"
        )
    q = _normalize((pose.qx, pose.qy, pose.qz, pose.qw))
    if not (math.isfinite(pose.x) and math.isfinite(pose.y)):
        raise TransformError(f"tracked_pose at {pose.stamp_ns} has a non-finite position")
    return Pose2D(stamp_ns=pose.stamp_ns, x=pose.x, y=pose.y, yaw=yaw_of(q))
