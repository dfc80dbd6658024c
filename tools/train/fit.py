"""The training loop: seeded, deterministic, weighted MSE on expert labels, early stopping.

With the refuse head (``FitConfig.refuse_head``) the loss adds ``refuse_loss_weight`` ×
the weighted binary cross-entropy of the refuse head against the range's truth
(``Windows.r``/``Windows.rw``); early stopping watches the sum.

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
        refuse_head: Train the refuse-this-range head too.
        refuse_loss_weight: Weight of its cross-entropy in the loss (the gain's MSE is
            ~0.02, a cross-entropy ~0.1–0.7: 0.2 keeps both terms of one size).
    """

    seed: int = 7
    epochs: int = 30
    batch: int = 256
    lr: float = 3e-3
    weight_decay: float = 1e-5
    patience: int = 6
    max_steps: int = 0
    grad_clip: float = 1.0
    refuse_head: bool = False
    refuse_loss_weight: float = 0.2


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


def weighted_bce(logit: torch.Tensor, r: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Σ w·BCE(sigmoid(logit), r) / Σ w."""
    bce = torch.nn.functional.binary_cross_entropy_with_logits(logit, r, reduction="none")
    return (w * bce).sum() / w.sum().clamp_min(1e-12)


def _loss(model: DriftLSTM, xb: torch.Tensor, yb: torch.Tensor, wb: torch.Tensor,
          rb: torch.Tensor | None, rwb: torch.Tensor | None, refuse_weight: float
          ) -> torch.Tensor:
    gain, logit = model.heads(xb)
    loss = weighted_mse(gain.reshape(-1), yb, wb)
    if logit is not None and rb is not None and rwb is not None:
        loss = loss + refuse_weight * weighted_bce(logit.reshape(-1), rb, rwb)
    return loss


def evaluate_loss(model: DriftLSTM, x: np.ndarray, y: np.ndarray, w: np.ndarray,
                  r: np.ndarray | None = None, rw: np.ndarray | None = None,
                  refuse_weight: float = 0.2) -> float:
    """The training loss of ``model`` on normalised windows (NaN for no data).

    The weighted MSE of the gain, plus ``refuse_weight`` × the refuse head's weighted
    cross-entropy when the network has the head and ``r``/``rw`` are given.
    """
    if len(y) == 0:
        return math.nan
    model.eval()
    num = 0.0
    den = 0.0
    rnum = 0.0
    rden = 0.0
    with torch.no_grad():
        for i in range(0, len(y), 8192):
            gain, logit = model.heads(torch.from_numpy(x[i : i + 8192]))
            p = gain.reshape(-1)
            yy = torch.from_numpy(y[i : i + 8192])
            ww = torch.from_numpy(w[i : i + 8192])
            num += float((ww * (p - yy) ** 2).sum())
            den += float(ww.sum())
            if logit is not None and r is not None and rw is not None:
                rww = torch.from_numpy(rw[i : i + 8192])
                # weighted_bce is a weighted mean: × the chunk's weight gives its sum.
                rnum += float(weighted_bce(logit.reshape(-1), torch.from_numpy(r[i : i + 8192]),
                                           rww)) * float(rww.sum())
                rden += float(rww.sum())
    if den <= 0:
        return math.nan
    return num / den + (refuse_weight * rnum / rden if rden > 0 else 0.0)


def refuse_scores(model: DriftLSTM, x: np.ndarray, r: np.ndarray, rw: np.ndarray,
                  above: float = 0.5) -> dict[str, float]:
    """How the refuse head does on normalised windows, at the runtime threshold ``above``.

    Counted over the windows with a usable range whose cycle produced a landmark
    (``rw == 1``: where a refusal acts). Returns precision, recall, the fraction of those
    windows refused, and the fraction that are truly bad (the base rate).
    """
    if model.refuse is None or len(r) == 0:
        return {}
    model.eval()
    probs = []
    with torch.no_grad():
        for i in range(0, len(r), 8192):
            _, logit = model.heads(torch.from_numpy(x[i : i + 8192]))
            assert logit is not None
            probs.append(torch.sigmoid(logit).numpy().reshape(-1))
    p = np.concatenate(probs)
    act = rw >= 1.0
    pred = (p > above) & act
    bad = (r > 0.5) & act
    tp = float((pred & bad).sum())
    return {
        "precision": tp / float(pred.sum()) if pred.sum() else math.nan,
        "recall": tp / float(bad.sum()) if bad.sum() else math.nan,
        "refused_fraction": float(pred.sum()) / float(act.sum()) if act.sum() else math.nan,
        "bad_fraction": float(bad.sum()) / float(act.sum()) if act.sum() else math.nan,
    }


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
    model = DriftLSTM(N_FEATURES, refuse_head=cfg.refuse_head)
    has_r = cfg.refuse_head and len(train.r) == len(train)
    if cfg.refuse_head and not has_r:
        raise ValueError("the refuse head needs refuse labels (Windows.r, Windows.rw)")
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
            rb = torch.from_numpy(train.r[b]) if has_r else None
            rwb = torch.from_numpy(train.rw[b]) if has_r else None
            opt.zero_grad()
            loss = _loss(model, xb, yb, wb, rb, rwb, cfg.refuse_loss_weight)
            loss.backward()  # type: ignore[no-untyped-call]  # torch leaves backward untyped
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            opt.step()
            res.steps += 1
            total += float(loss.detach()) * float(wb.sum())
            den += float(wb.sum())
            if cfg.max_steps and res.steps >= cfg.max_steps:
                break
        res.train_loss.append(total / den if den else math.nan)
        vl = evaluate_loss(model, xv, val.y, val.w,
                           val.r if has_r and len(val.r) == len(val) else None,
                           val.rw if has_r and len(val.rw) == len(val) else None,
                           cfg.refuse_loss_weight)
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
