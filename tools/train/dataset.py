"""Training data: simulated episodes with the runtime's own features, expert labels, windows.

An *episode* is one lockstep run of a scenario (``tools.sim``) in one mode and seed. Per
cycle it keeps the feature vector the real ``FusionCycle`` computed
(``FusionOutput.features``, i.e. ``companion.core.features``: the same code as the runtime,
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

import multiprocessing as mp
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt

from companion.core.features import N_FEATURES
from tools.train.episode import F32, F64, Episode, Job
from tools.train.expert import Expert

Split = Literal["train", "val", "test"]
SPLIT_SEEDS: dict[str, int] = {"train": 1000, "val": 2000, "test": 3000}
"""First seed of each split; split ``s`` with ``n`` seeds uses ``base..base+n-1``."""


def split_seeds(split: Split, n: int) -> list[int]:
    """The ``n`` seeds of a split (disjoint between splits for ``n < 1000``)."""
    if not 0 <= n < 1000:
        raise ValueError("a split has 0..999 seeds")
    base = SPLIT_SEEDS[split]
    return list(range(base, base + n))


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
