"""The training loop: seeded, deterministic, weighted MSE on expert labels, early stopping.

Reproducible by construction: ``set_deterministic`` (``torch.manual_seed``,
``torch.use_deterministic_algorithms(True)``, one thread), batches drawn from a numpy
``Generator`` seeded from the same seed, and no data loader workers, so the same data
and seed give the same weights bit for bit on the same machine and library versions.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from companion.core.features import N_FEATURES
from tools.train.dataset import Windows
from tools.train.export import normalise
from tools.train.model import DriftLSTM, set_deterministic


@dataclass(frozen=True)
class FitConfig:
    """Optimiser settings.

    Attributes:
        seed: Seed of initialisation and batch order.
        epochs: Maximum epochs.
        batch: Batch size.
        lr: Adam learning rate.
        weight_decay: Adam weight decay.
        patience: Stop after this many epochs without a better validation loss.
        max_steps: Stop after this many optimiser steps in total (0 = no limit; tests).
        grad_clip: Gradient-norm clip.
    """

    seed: int = 7
    epochs: int = 30
    batch: int = 256
    lr: float = 3e-3
    weight_decay: float = 1e-5
    patience: int = 6
    max_steps: int = 0
    grad_clip: float = 1.0


@dataclass
class FitResult:
    """What training produced.

    Attributes:
        model: The network with the best validation loss (eval mode).
        train_loss: Training loss per epoch.
        val_loss: Validation loss per epoch.
        best_epoch: Epoch (0-based) of the kept weights.
        steps: Optimiser steps taken.
    """

    model: DriftLSTM
    train_loss: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)
    best_epoch: int = -1
    steps: int = 0


def weighted_mse(pred: torch.Tensor, y: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Σ w·(pred − y)² / Σ w."""
    return (w * (pred - y) ** 2).sum() / w.sum().clamp_min(1e-12)


def evaluate_loss(model: DriftLSTM, x: np.ndarray, y: np.ndarray, w: np.ndarray) -> float:
    """Weighted MSE of ``model`` on normalised windows (NaN for no data)."""
    if len(y) == 0:
        return math.nan
    model.eval()
    num = 0.0
    den = 0.0
    with torch.no_grad():
        for i in range(0, len(y), 8192):
            p = model(torch.from_numpy(x[i : i + 8192])).reshape(-1)
            yy = torch.from_numpy(y[i : i + 8192])
            ww = torch.from_numpy(w[i : i + 8192])
            num += float((ww * (p - yy) ** 2).sum())
            den += float(ww.sum())
    return num / den if den > 0 else math.nan


def fit(
    train: Windows,
    val: Windows,
    mean: Sequence[float],
    std: Sequence[float],
    cfg: FitConfig,
    progress: bool = True,
) -> FitResult:
    """Train a ``DriftLSTM`` on raw windows (normalised here exactly as the runtime does).

    Args:
        train: Training windows.
        val: Validation windows (early stopping; empty: keep the last epoch).
        mean: Normalisation mean.
        std: Normalisation std.
        cfg: Optimiser settings.
        progress: Show a tqdm bar over epochs.
    """
    if len(train) == 0:
        raise ValueError("no training windows")
    set_deterministic(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    xt = normalise(train.x, mean, std)
    xv = normalise(val.x, mean, std)
    model = DriftLSTM(N_FEATURES)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    res = FitResult(model=model)
    best = math.inf
    best_state = copy.deepcopy(model.state_dict())
    stale = 0
    epochs = range(cfg.epochs)
    if progress:
        from tqdm import tqdm

        epochs = tqdm(epochs, desc="train", unit="epoch")
    for epoch in epochs:
        model.train()
        order = rng.permutation(len(train))
        total = 0.0
        den = 0.0
        for i in range(0, len(order), cfg.batch):
            b = order[i : i + cfg.batch]
            xb = torch.from_numpy(xt[b])
            yb = torch.from_numpy(train.y[b])
            wb = torch.from_numpy(train.w[b])
            opt.zero_grad()
            loss = weighted_mse(model(xb).reshape(-1), yb, wb)
            loss.backward()  # type: ignore[no-untyped-call]  # torch leaves backward untyped
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            opt.step()
            res.steps += 1
            total += float(loss.detach()) * float(wb.sum())
            den += float(wb.sum())
            if cfg.max_steps and res.steps >= cfg.max_steps:
                break
        res.train_loss.append(total / den if den else math.nan)
        vl = evaluate_loss(model, xv, val.y, val.w)
        res.val_loss.append(vl)
        score = vl if math.isfinite(vl) else res.train_loss[-1]
        if score < best:
            best = score
            best_state = copy.deepcopy(model.state_dict())
            res.best_epoch = epoch
            stale = 0
        else:
            stale += 1
        if progress:
            epochs.set_postfix(train=f"{res.train_loss[-1]:.4f}", val=f"{vl:.4f}")  # type: ignore[attr-defined]
        if stale >= cfg.patience or (cfg.max_steps and res.steps >= cfg.max_steps):
            break
    model.load_state_dict(best_state)
    model.eval()
    return res
