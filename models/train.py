"""Training and prediction for the per-step net: random crops of whole sequences, a class-weighted
cross-entropy plus masked severity and IRI regressions, AdamW, early stopping, seeded ensembles."""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import torch
from torch.nn import functional as F

from models.data import StepNormaliser, step_s, step_targets
from models.network import Ensemble, StepNet
from models.prediction import StepPrediction, iri_from_log  # StepPrediction: re-exported from here too

SEVERITY_HUBER_CM = 1.0  # severity loss: quadratic below 1 cm of error, linear above
LOG_IRI_HUBER = 0.25  # IRI loss on log(m/km): quadratic below 0.25 (about 28 %)
GRAD_CLIP = 1.0  # max gradient norm per step


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = field(default=60, metadata={"range": (1, 10000)})
    batch_size: int = field(default=16, metadata={"range": (1, 4096)})  # crops (sequences) per batch
    crop_s: float = field(default=20.0, metadata={"range": (0.5, 36000.0)})  # s, random crop of a sequence per draw
    draws_per_epoch: int = field(default=2, metadata={"range": (1, 1000)})  # crops of each training sequence per epoch
    lr: float = field(default=3e-3, metadata={"range": (1e-6, 1.0)})
    weight_decay: float = field(default=1e-3, metadata={"range": (0.0, 1.0)})
    patience: int = field(default=20, metadata={"range": (1, 1000)})  # epochs without improvement before stopping
    width: int = field(default=32, metadata={"range": (4, 256)})  # hidden channels
    dilations: tuple[int, ...] = field(default=(1, 2, 4, 8, 16, 32), metadata={"range": (1, 4096)})  # steps
    kernel: int = field(default=3, metadata={"range": (1, 15)})  # taps per conv; odd
    dropout: float = field(default=0.1, metadata={"range": (0.0, 0.9)})
    seed: int = field(default=0, metadata={"range": (0, 2**31 - 1)})
    ensemble: int = field(default=3, metadata={"range": (1, 50)})  # members, seeds seed..seed+n-1
    threads: int = field(default=1, metadata={"range": (1, 64)})  # torch intra-op threads
    # Class weight ∝ (1 / step frequency) ** power on the training steps: 0 = unweighted, 1 = fully balanced.
    class_weight_power: float = field(default=0.5, metadata={"range": (0.0, 2.0)})
    severity_weight: float = field(default=0.5, metadata={"range": (0.0, 100.0)})  # loss weight, per cm (Huber)
    iri_weight: float = field(default=0.5, metadata={"range": (0.0, 100.0)})  # loss weight, per unit log(m/km)
    # Each training crop's `jitter_channels` (the caller's: the motion signals) are scaled by one
    # factor drawn log-uniformly in [1 / (1 + gain_jitter), 1 + gain_jitter], so the network does
    # not lean on an amplitude the estimator's calibration gets wrong from one video to the next.
    gain_jitter: float = field(default=0.25, metadata={"range": (0.0, 3.0)})


@dataclass
class Trained:
    model: StepNet | Ensemble
    normaliser: StepNormaliser
    classes: tuple[str, ...]
    config: TrainConfig
    history: list[dict]  # one row per epoch per member
    best_epoch: int  # median over members of the epoch each kept
    class_weights: list[float] = field(default_factory=list)  # per class, from the training steps

    def predict(self, df: pd.DataFrame) -> StepPrediction:
        return predict_steps(self.model, self.normaliser, df)


def predict_steps(model: StepNet | Ensemble, norm: StepNormaliser, df: pd.DataFrame,
                  chunk: int = 20000) -> StepPrediction:
    """Per-step prediction of one sequence, ``chunk`` steps at a time with a halo of the net's
    receptive radius on each side, so memory is bounded and the result equals one whole pass."""
    if chunk < 1:
        raise ValueError(f"chunk: {chunk} steps; it must be at least 1")
    x = norm.transform(df)
    n, k, halo = x.shape[1], model.n_classes, model.radius
    probs = np.zeros((n, k), dtype=np.float32)
    sev, log_iri = np.zeros(n, dtype=np.float32), np.zeros(n, dtype=np.float32)
    was_training = model.training
    model.eval()
    with torch.no_grad():
        for start in range(0, n, chunk):
            stop = min(n, start + chunk)
            lo, hi = max(0, start - halo), min(n, stop + halo)
            logits, s, r = model(x[None, :, lo:hi])
            keep = slice(start - lo, stop - lo)
            probs[start:stop] = torch.softmax(logits[0, :, keep], dim=0).T.numpy()
            sev[start:stop], log_iri[start:stop] = s[0, keep].numpy(), r[0, keep].numpy()
    model.train(was_training)
    return StepPrediction(probs, sev, iri_from_log(log_iri))


def class_weights(y: torch.Tensor, n_classes: int, power: float) -> torch.Tensor:
    """(K,) weights ∝ frequency ** -power over the steps with y >= 0, scaled so the mean weight
    per step is 1; a class without steps gets 0."""
    counts = torch.bincount(y[y >= 0], minlength=n_classes).double()
    if counts.sum() == 0:
        raise ValueError("the training sequences have no labelled steps (every y is -1)")
    freq = counts / counts.sum()
    w = torch.where(counts > 0, freq.clamp_min(1e-12) ** -power, torch.zeros_like(freq))
    return (w / (w * freq).sum()).float()


@dataclass
class _Seq:
    x: torch.Tensor  # (C, T)
    y: torch.Tensor  # (T,)
    sev: torch.Tensor  # (T,) cm, NaN = none
    log_iri: torch.Tensor  # (T,), NaN = none
    dt: float  # s


def _prepare(seqs: Sequence[pd.DataFrame], norm: StepNormaliser, n_classes: int, squash: bool = True) -> list[_Seq]:
    out = []
    for df in seqs:
        if len(df) == 0:
            continue
        dt = step_s(df) if len(df) > 1 else (norm.dt_s or 1.0)
        out.append(_Seq(norm.transform(df, squash), *step_targets(df, n_classes), dt))
    return out


def _batch(items: list[_Seq], crop_s: float, rng: np.random.Generator, jitter: tuple[list[int], float] = ([], 0.0)):
    """Random crops of ``crop_s`` seconds padded to one length: inputs 0, y -1, targets NaN, mask
    False. ``items`` hold standardised inputs not yet squashed: ``jitter`` = (channel indices,
    gain_jitter) scales those channels of each crop (a true gain), then asinh squashes all."""
    spans = []
    for s in items:
        n = s.x.shape[1]
        length = max(1, min(n, round(crop_s / s.dt)))
        start = int(rng.integers(0, n - length + 1)) if length < n else 0
        spans.append((start, length))
    b, c, t = len(items), items[0].x.shape[0], max(length for _, length in spans)
    x, mask = torch.zeros(b, c, t), torch.zeros(b, t, dtype=torch.bool)
    y = torch.full((b, t), -1, dtype=torch.long)
    sev, log_iri = torch.full((b, t), float("nan")), torch.full((b, t), float("nan"))
    for i, (s, (start, length)) in enumerate(zip(items, spans, strict=True)):
        cut = slice(start, start + length)
        x[i, :, :length], y[i, :length] = s.x[:, cut], s.y[cut]
        idx, amount = jitter
        if idx and amount > 0:
            x[i, idx, :length] *= float(np.exp(rng.uniform(-np.log1p(amount), np.log1p(amount))))
        sev[i, :length], log_iri[i, :length], mask[i, :length] = s.sev[cut], s.log_iri[cut], True
    return torch.asinh(x), mask, y, sev, log_iri


def _huber(pred: torch.Tensor, target: torch.Tensor, beta: float) -> torch.Tensor:
    ok = torch.isfinite(target)
    if not ok.any():
        return pred.sum() * 0.0
    return F.smooth_l1_loss(pred[ok], target[ok], beta=beta)


def _loss(out, y, sev, log_iri, weights: torch.Tensor, cfg: TrainConfig) -> torch.Tensor:
    """Class-weighted cross-entropy over steps with y >= 0, plus the weighted severity (cm) and
    log-IRI Huber losses over steps whose target is finite."""
    logits, sev_hat, iri_hat = out
    yy = y.clamp_min(0)
    w = weights[yy] * (y >= 0)
    ce = (F.cross_entropy(logits, yy, reduction="none") * w).sum() / w.sum().clamp_min(1e-12)
    return (ce + cfg.severity_weight * _huber(sev_hat, sev, SEVERITY_HUBER_CM)
            + cfg.iri_weight * _huber(iri_hat, log_iri, LOG_IRI_HUBER))


def _val_loss(model: StepNet, val: list[_Seq], weights: torch.Tensor, cfg: TrainConfig) -> float:
    """The loss over all validation steps at once (whole sequences, eval mode)."""
    model.eval()
    with torch.no_grad():
        outs = [model(s.x[None]) for s in val]
        joined = [torch.cat([o[i] for o in outs], dim=-1) for i in range(3)]
        y = torch.cat([s.y for s in val])[None]
        sev, log_iri = torch.cat([s.sev for s in val])[None], torch.cat([s.log_iri for s in val])[None]
        return float(_loss(joined, y, sev, log_iri, weights, cfg))


def train(train_seqs: list[pd.DataFrame], val_seqs: list[pd.DataFrame], channels: Sequence[str],
          log_channels: Sequence[str], classes: tuple[str, ...], cfg: TrainConfig = TrainConfig(),
          progress: Callable[[int], None] | None = None,
          val_score: Callable[[Callable[[pd.DataFrame], StepPrediction]], float] | None = None,
          jitter_channels: Sequence[str] = ()) -> Trained:
    """Train ``cfg.ensemble`` members (seeds seed..seed+n-1) on ``train_seqs``. Each keeps the epoch
    with the highest ``val_score(predict)`` or, without one, the lowest loss on ``val_seqs``
    (the training sequences when there are none). ``progress(1)`` follows every epoch of every
    member, and early stopping reports the epochs it saved. ``jitter_channels`` are the
    channels whose gain each training crop varies (``cfg.gain_jitter``, applied to the
    standardised values)."""
    torch.set_num_threads(cfg.threads)
    unknown = [c for c in jitter_channels if c not in channels]
    if unknown:
        raise ValueError(f"jitter channels {unknown} are not input channels")
    jitter = ([list(channels).index(c) for c in jitter_channels], cfg.gain_jitter)
    norm = StepNormaliser.fit(list(train_seqs), channels, log_channels)
    k = len(classes)
    tr = _prepare(train_seqs, norm, k, squash=False)  # _batch squashes after the gain jitter
    if not tr:
        raise ValueError("no training sequences with steps")
    val = _prepare(val_seqs, norm, k) or _prepare(train_seqs, norm, k)
    weights = class_weights(torch.cat([s.y for s in tr]), k, cfg.class_weight_power)
    runs = [_train_one(tr, val, norm, k, weights, cfg, cfg.seed + i, progress, val_score, jitter)
            for i in range(cfg.ensemble)]
    model = Ensemble([m for m, _, _ in runs])
    model.eval()
    history = [h | {"member": i} for i, (_, hist, _) in enumerate(runs) for h in hist]
    return Trained(model, norm, tuple(classes), cfg, history, int(np.median([b for _, _, b in runs])),
                   weights.tolist())


def _train_one(tr: list[_Seq], val: list[_Seq], norm: StepNormaliser, k: int, weights: torch.Tensor,
               cfg: TrainConfig, seed: int, progress, val_score,
               jitter: tuple[list[int], float] = ([], 0.0)) -> tuple[StepNet, list[dict], int]:
    rng = np.random.default_rng(seed)
    with torch.random.fork_rng(devices=[]):  # seeded here without touching the caller's torch RNG
        torch.manual_seed(seed)
        model = StepNet(tr[0].x.shape[0], k, cfg.width, cfg.dilations, cfg.kernel, cfg.dropout)
        opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.epochs)
        best, best_state, best_epoch, history, stale = -np.inf, None, 0, [], 0
        for epoch in range(cfg.epochs):
            model.train()
            order = rng.permutation(np.repeat(np.arange(len(tr)), cfg.draws_per_epoch))
            losses = []
            for i in range(0, len(order), cfg.batch_size):
                x, mask, y, sev, log_iri = _batch([tr[j] for j in order[i:i + cfg.batch_size]], cfg.crop_s, rng,
                                                 jitter)
                loss = _loss(model(x, mask), y, sev, log_iri, weights, cfg)
                opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(model.parameters(), GRAD_CLIP)
                opt.step()
                losses.append(float(loss.detach()))
            sched.step()
            row = {"epoch": epoch, "loss": float(np.mean(losses)), "val_loss": _val_loss(model, val, weights, cfg)}
            if val_score is not None:
                row["val_score"] = float(val_score(lambda df: predict_steps(model, norm, df)))
            score = row["val_score"] if val_score is not None else -row["val_loss"]
            history.append(row)
            if progress:
                progress(1)
            if best_state is None or score > best:
                best, best_state, best_epoch, stale = score, copy.deepcopy(model.state_dict()), epoch, 0
            else:
                stale += 1
                if stale >= cfg.patience:
                    if progress and cfg.epochs - epoch - 1:
                        progress(cfg.epochs - epoch - 1)  # the epochs early stopping saved
                    break
    model.load_state_dict(best_state)
    model.eval()
    return model, history, best_epoch
