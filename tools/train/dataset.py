"""Training data: simulated episodes with the runtime's own features, expert labels, windows.

An *episode* is one lockstep run of a scenario (``tools.sim``) in one mode and seed. Per
cycle it keeps the feature vector the real ``FusionCycle`` computed
(``FusionOutput.features``, i.e. ``companion.features``: the same code as the runtime,
not a copy), whether a landmark was produced, and the privileged truth the expert
needs (pose error along the corridor and in total, the active range's true error).
Labels are not stored: they are computed from that truth by an ``Expert``, so one
episode can be relabelled by any member of the expert family.

Windows follow the runtime exactly: ``DriftPredictor`` keeps the last ``window`` vectors
*pushed*, and the cycle pushes one whenever it returns features, so a window is ten
consecutive non-None feature rows and its label is the expert's boost at the last row.

Splits are by seed: every scenario contributes its training, validation and test seeds
(disjoint ranges, ``SPLIT_SEEDS``), so no test episode shares a random stream with
training.
"""

from __future__ import annotations

import hashlib
import multiprocessing as mp
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt

from companion.features import N_FEATURES
from tools.train.expert import Expert, ExpertInput

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

Split = Literal["train", "val", "test"]
SPLIT_SEEDS: dict[str, int] = {"train": 1000, "val": 2000, "test": 3000}
"""First seed of each split; split ``s`` with ``n`` seeds uses ``base..base+n-1``."""


def split_seeds(split: Split, n: int) -> list[int]:
    """The ``n`` seeds of a split (disjoint between splits for ``n < 1000``)."""
    if not 0 <= n < 1000:
        raise ValueError("a split has 0..999 seeds")
    base = SPLIT_SEEDS[split]
    return list(range(base, base + n))


@dataclass(frozen=True)
class Job:
    """One episode to simulate.

    Attributes:
        scenario: Scenario file path (string, so jobs pickle cheaply).
        seed: Random seed.
        mode: ``uwb``, ``ai`` (shipped or given model) or ``expert`` (``ai`` mode with the
            expert's label injected through ``boost_override``), or ``baseline``.
        expert: The expert for ``expert`` mode.
        model: ONNX model bytes for ``ai`` mode (None: the shipped file).
    """

    scenario: str
    seed: int
    mode: Literal["baseline", "uwb", "ai", "expert"]
    expert: Expert | None = None
    model: bytes | None = field(default=None, repr=False)

    def key(self) -> str:
        """A stable identity for caching and sorting."""
        h = hashlib.sha256()
        h.update(Path(self.scenario).read_bytes())
        h.update(repr((self.seed, self.mode, self.expert)).encode())
        if self.model is not None:
            h.update(self.model)
        return f"{Path(self.scenario).stem}-{self.mode}-{self.seed}-{h.hexdigest()[:12]}"


@dataclass
class Episode:
    """Per-cycle arrays of one simulated run (length T, one entry per fusion cycle).

    Attributes:
        scenario: Scenario name.
        seed: Seed.
        mode: Job mode (``expert`` for expert-driven runs).
        expert: Expert name for expert runs, else None.
        features: ``[T, N_FEATURES]`` float32, NaN rows where the cycle gave None.
        valid: Cycle returned features (the predictor pushed a vector).
        landmark: Cycle produced a landmark (the boost mattered).
        pose_err_along: Estimate − truth along the corridor (m).
        pose_err: Horizontal position error (m).
        range_err: Active range's filtered − true range (m), NaN when none.
        turnaround: In a turnaround area.
        cycles_since_switch: From the status record.
        boost: ai_boost the cycle applied (1 outside ``ai`` mode).
        wall_s: Wall time of the simulation.
    """

    scenario: str
    seed: int
    mode: str
    expert: str | None
    features: F32
    valid: npt.NDArray[np.bool_]
    landmark: npt.NDArray[np.bool_]
    pose_err_along: F64
    pose_err: F64
    range_err: F64
    turnaround: npt.NDArray[np.bool_]
    cycles_since_switch: npt.NDArray[np.int64]
    boost: F64
    wall_s: float = 0.0

    def __len__(self) -> int:
        return len(self.valid)

    def labels(self, expert: Expert) -> F64:
        """The expert's boost for every cycle of this episode."""
        out = np.empty(len(self), np.float64)
        for t in range(len(self)):
            r = self.range_err[t]
            out[t] = expert(
                ExpertInput(
                    pose_err_along_m=float(self.pose_err_along[t]),
                    pose_err_m=float(self.pose_err[t]),
                    range_err_m=None if np.isnan(r) else float(r),
                    turnaround=bool(self.turnaround[t]),
                    cycles_since_switch=int(self.cycles_since_switch[t]),
                )
            )
        return out

    def metrics(self) -> dict[str, float]:
        """True position error of the run: mean, max, RMSE (m)."""
        e = self.pose_err[np.isfinite(self.pose_err)]
        if len(e) == 0:
            return {"mean_m": float("nan"), "max_m": float("nan"), "rmse_m": float("nan")}
        return {
            "mean_m": float(np.mean(e)),
            "max_m": float(np.max(e)),
            "rmse_m": float(np.sqrt(np.mean(e * e))),
        }

    def save(self, path: Path) -> None:
        """Write the episode as ``.npz``."""
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = np.array([self.scenario, str(self.seed), self.mode, self.expert or ""])
        np.savez_compressed(
            path,
            meta=meta,
            wall_s=np.array(self.wall_s),
            features=self.features,
            valid=self.valid,
            landmark=self.landmark,
            pose_err_along=self.pose_err_along,
            pose_err=self.pose_err,
            range_err=self.range_err,
            turnaround=self.turnaround,
            cycles_since_switch=self.cycles_since_switch,
            boost=self.boost,
        )

    @classmethod
    def load(cls, path: Path) -> Episode:
        """Read an episode written by ``save``."""
        with np.load(path) as z:
            scenario, seed, mode, expert = (str(v) for v in z["meta"])
            return cls(
                scenario=scenario,
                seed=int(seed),
                mode=mode,
                expert=expert or None,
                features=z["features"],
                valid=z["valid"],
                landmark=z["landmark"],
                pose_err_along=z["pose_err_along"],
                pose_err=z["pose_err"],
                range_err=z["range_err"],
                turnaround=z["turnaround"],
                cycles_since_switch=z["cycles_since_switch"],
                boost=z["boost"],
                wall_s=float(z["wall_s"]),
            )


@dataclass
class Windows:
    """Windowed samples ready for training.

    Attributes:
        x: Raw (un-normalised) windows ``[N, window, N_FEATURES]`` float32.
        y: Expert labels ``[N]`` float32.
        w: Sample weights ``[N]`` float32 (cycles without a landmark count less).
        episode: Index of the source episode per sample.
    """

    x: F32
    y: F32
    w: F32
    episode: npt.NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.y)


def episode_windows(
    ep: Episode, labels: F64, window: int, no_landmark_weight: float = 0.1
) -> tuple[F32, F32, F32]:
    """Windows of consecutive pushed feature rows, labelled at their last row.

    Args:
        ep: The episode.
        labels: Per-cycle labels (``len(ep)``).
        window: Window length.
        no_landmark_weight: Weight of samples whose cycle produced no landmark (the
            boost was not used there, but the output should stay sane).

    Returns:
        ``(x, y, w)``.
    """
    idx = np.flatnonzero(ep.valid)
    n = len(idx) - window + 1
    if n <= 0:
        empty = np.zeros((0, window, N_FEATURES), np.float32)
        return empty, np.zeros(0, np.float32), np.zeros(0, np.float32)
    rows = ep.features[idx]
    # Sliding windows over the compressed (pushed-only) sequence.
    view = np.lib.stride_tricks.sliding_window_view(rows, (window, N_FEATURES))[:, 0]
    last = idx[window - 1 :]
    x = np.ascontiguousarray(view, dtype=np.float32)
    y = labels[last].astype(np.float32)
    w = np.where(ep.landmark[last], 1.0, no_landmark_weight).astype(np.float32)
    return x, y, w


def build_windows(
    episodes: Sequence[Episode], expert: Expert, window: int, stride: int = 1
) -> Windows:
    """Label every episode with ``expert`` and concatenate its windows.

    Args:
        episodes: Source episodes.
        expert: The teacher.
        window: Window length.
        stride: Keep every ``stride``-th window (neighbouring windows overlap 9/10).
    """
    xs, ys, ws, es = [], [], [], []
    for i, ep in enumerate(episodes):
        x, y, w = episode_windows(ep, ep.labels(expert), window)
        sel = slice(None, None, stride)
        xs.append(x[sel])
        ys.append(y[sel])
        ws.append(w[sel])
        es.append(np.full(len(y[sel]), i, np.int64))
    if not xs:
        return Windows(
            np.zeros((0, window, N_FEATURES), np.float32),
            np.zeros(0, np.float32),
            np.zeros(0, np.float32),
            np.zeros(0, np.int64),
        )
    return Windows(np.concatenate(xs), np.concatenate(ys), np.concatenate(ws), np.concatenate(es))


def norm_stats(x: F32, std_floor: float = 1e-3) -> tuple[list[float], list[float]]:
    """Per-feature mean and std over all rows of the windows ``x`` (std floored > 0)."""
    flat = x.reshape(-1, x.shape[-1]).astype(np.float64)
    mean = flat.mean(axis=0)
    std = np.maximum(flat.std(axis=0), std_floor)
    return [float(v) for v in mean], [float(v) for v in std]


# ------------------------------------------------------------------ generation
def run_job(job: Job) -> Episode:
    """Simulate one job with the lockstep runner (see ``tools.train.simrun``)."""
    from tools.train.simrun import simulate

    return simulate(job)


def _run_cached(args: tuple[Job, str | None]) -> tuple[str, Episode]:
    job, cache = args
    key = job.key()
    if cache is not None:
        path = Path(cache) / f"{key}.npz"
        if path.is_file():
            return key, Episode.load(path)
    ep = run_job(job)
    if cache is not None:
        ep.save(Path(cache) / f"{key}.npz")
    return key, ep


def generate(
    jobs: Iterable[Job],
    *,
    processes: int = 2,
    cache: Path | None = None,
    desc: str = "episodes",
) -> list[Episode]:
    """Run ``jobs`` (at most ``processes`` at a time, progress bar), in job order.

    Args:
        jobs: What to simulate.
        processes: Worker processes (≤ 2 on this project's shared machines; 1 = inline).
        cache: Directory of ``.npz`` episodes keyed by ``Job.key``; reused when present.
        desc: Progress-bar label.
    """
    from tqdm import tqdm

    todo = list(jobs)
    args = [(j, None if cache is None else str(cache)) for j in todo]
    out: dict[str, Episode] = {}
    if processes <= 1 or len(todo) <= 1:
        for a in tqdm(args, desc=desc, unit="ep"):
            k, ep = _run_cached(a)
            out[k] = ep
    else:
        # spawn: the workers must not inherit torch's threads or open sessions.
        ctx = mp.get_context("spawn")
        with ctx.Pool(min(processes, 2)) as pool:
            for k, ep in tqdm(
                pool.imap_unordered(_run_cached, args), total=len(args), desc=desc, unit="ep"
            ):
                out[k] = ep
    return [out[j.key()] for j in todo]
