"""A short, readable training loop: class-balanced sampling, AdamW, early stopping on
the validation macro-F1, seeded."""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import torch
from torch import nn

from models.data import Inputs, Normaliser, encode_labels
from models.metrics import window_metrics
from models.network import Ensemble, RoadNet


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = field(default=80, metadata={"range": (1, 10000)})
    batch_size: int = field(default=64, metadata={"range": (4, 8192)})
    lr: float = field(default=3e-3, metadata={"range": (1e-6, 1.0)})
    weight_decay: float = field(default=1e-3, metadata={"range": (0.0, 1.0)})
    patience: int = field(default=12, metadata={"range": (1, 1000)})
    width: int = field(default=32, metadata={"range": (4, 512)})
    dropout: float = field(default=0.2, metadata={"range": (0.0, 0.9)})
    seed: int = field(default=0, metadata={"range": (0, 2**31 - 1)})
    ensemble: int = field(default=5, metadata={"range": (1, 50)})  # members, seeds seed..seed+n-1
    # torch intra-op threads. This net is small: on 2 busy cores one thread trained 2.8x faster
    # than two (2 epochs of 1034 windows: 4.8 s against 13.5 s).
    threads: int = field(default=1, metadata={"range": (1, 64)})


@dataclass
class Trained:
    model: RoadNet | Ensemble
    normaliser: Normaliser
    classes: tuple[str, ...]
    config: TrainConfig
    history: list[dict]
    best_epoch: int

    def predict_proba(self, df: pd.DataFrame) -> np.ndarray:
        return predict_proba(self.model, self.normaliser, df)


def predict_proba(model: RoadNet | Ensemble, norm: Normaliser, df: pd.DataFrame, batch: int = 128) -> np.ndarray:
    """Class probabilities (n, classes), ``batch`` windows at a time so memory does not grow with
    the video's length."""
    model.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(df), batch):
            x, tr = norm.transform(df.iloc[i:i + batch])
            out.append(torch.softmax(model(x, tr), dim=1).numpy())
    return np.concatenate(out) if out else np.zeros((0, model_classes(model)), dtype=np.float32)


def model_classes(model: RoadNet | Ensemble) -> int:
    """The number of classes the network's head outputs."""
    net = model.members[0] if isinstance(model, Ensemble) else model
    return int(net.head[-1].out_features)


def train(train_df: pd.DataFrame, val_df: pd.DataFrame, inputs: Inputs, classes: tuple[str, ...],
          cfg: TrainConfig = TrainConfig(), progress: Callable[[int], None] | None = None) -> Trained:
    """Train ``cfg.ensemble`` members on ``train_df``'s windows (the ``inputs`` columns,
    labels in ``classes``), each keeping its epoch with the best validation macro-F1, and
    average them. ``progress`` is called with 1 after every epoch of every member."""
    if len(train_df) == 0:
        raise ValueError("no training windows")
    torch.set_num_threads(cfg.threads)
    norm = Normaliser.fit(train_df, inputs)
    members = [_train_one(train_df, val_df, norm, classes, cfg, cfg.seed + k, progress) for k in range(cfg.ensemble)]
    model = Ensemble([m for m, _, _ in members])
    model.eval()
    history = [h | {"member": k} for k, (_, hist, _) in enumerate(members) for h in hist]
    return Trained(model, norm, classes, cfg, history, int(np.median([b for _, _, b in members])))


def _train_one(train_df: pd.DataFrame, val_df: pd.DataFrame, norm: Normaliser, classes: tuple[str, ...],
               cfg: TrainConfig, seed: int, progress: Callable[[int], None] | None) -> tuple[RoadNet, list[dict], int]:
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    x, tr = norm.transform(train_df)
    y = encode_labels(train_df.label, classes)
    counts = torch.bincount(y, minlength=len(classes)).float()
    # Balanced sampling: each class is drawn equally often whatever its share of windows.
    weights = (1.0 / counts.clamp(min=1))[y]
    model = RoadNet(x.shape[1], norm.n_channels, len(classes), cfg.width, cfg.dropout)

    def labels(p: np.ndarray) -> list[str]:
        return [classes[i] for i in p.argmax(axis=1)]

    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.epochs)
    loss_fn = nn.CrossEntropyLoss()
    val = val_df if len(val_df) else train_df
    best, best_state, best_epoch, history, stale = -1.0, None, 0, [], 0
    for epoch in range(cfg.epochs):
        model.train()
        idx = torch.multinomial(weights, len(y), replacement=True, generator=gen)
        total = 0.0
        for i in range(0, len(idx), cfg.batch_size):
            b = idx[i:i + cfg.batch_size]
            if len(b) < 2:
                continue
            loss = loss_fn(model(x[b], tr[b]), y[b])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(b)
        sched.step()
        f1 = window_metrics(list(val.label), labels(predict_proba(model, norm, val)), classes)["macro_f1"]
        history.append({"epoch": epoch, "loss": total / len(idx), "val_macro_f1": f1})
        if progress:
            progress(1)
        if f1 > best:
            best, best_state, best_epoch, stale = f1, copy.deepcopy(model.state_dict()), epoch, 0
        else:
            stale += 1
            if stale >= cfg.patience:
                if progress:
                    progress(cfg.epochs - epoch - 1)  # the epochs early stopping saved
                break
    model.load_state_dict(best_state)
    model.eval()
    return model, history, best_epoch

