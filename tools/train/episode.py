"""One simulated training run: the job that makes it and the per-cycle arrays it gives.

Kept apart from ``tools.train.dataset`` (windows, splits, generation) and
``tools.train.simrun`` (the simulation), which both use these types, so neither imports
the other's module for them.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt

from tools.train.expert import Expert, ExpertInput

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]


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
        fusion: ``FusionConfig`` fields replaced in the scenario's site, as
            ``(name, value)`` pairs (e.g. the companion options ``odometry_scale``).
    """

    scenario: str
    seed: int
    mode: Literal["baseline", "uwb", "ai", "expert"]
    expert: Expert | None = None
    model: bytes | None = field(default=None, repr=False)
    fusion: tuple[tuple[str, str | float | int | bool], ...] = ()

    def key(self) -> str:
        """A stable identity for caching and sorting."""
        from tools.sim import family

        h = hashlib.sha256()
        if family.is_member_spec(self.scenario):
            # A generated member: its identity is the spec and the generator's code.
            h.update(self.scenario.encode())
            h.update(Path(family.__file__).read_bytes())
            stem = self.scenario.replace(":", "-")
        else:
            h.update(Path(self.scenario).read_bytes())
            stem = Path(self.scenario).stem
        h.update(repr((self.seed, self.mode, self.expert)).encode())
        if self.fusion:
            h.update(repr(self.fusion).encode())
        if self.model is not None:
            h.update(self.model)
        return f"{stem}-{self.mode}-{self.seed}-{h.hexdigest()[:12]}"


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
