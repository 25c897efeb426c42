"""Checkpoints: the state_dict plus plain metadata (classes, normalisation statistics, the
training config and the caller's model card), loadable with ``torch.load(weights_only=True)``.

``to_bytes`` makes the file's content (the caller writes it atomically); ``load`` refuses a
file that is not a checkpoint, or whose weights do not fit the network it describes, with
one ``CheckpointError`` line.
"""

from __future__ import annotations

import io
from dataclasses import asdict
from pathlib import Path

import torch

from models.data import Normaliser
from models.network import Ensemble, RoadNet
from models.train import TrainConfig

CHECKPOINT_VERSION = 2


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable, damaged or not a roadvib checkpoint."""


def to_bytes(model: RoadNet | Ensemble, norm: Normaliser, classes: tuple[str, ...], cfg: TrainConfig,
             card: dict) -> bytes:
    """The checkpoint file's content. ``card`` holds plain data (str, numbers, lists, dicts)."""
    payload = {
        "checkpoint_version": CHECKPOINT_VERSION,
        "state_dict": model.state_dict(),
        "classes": list(classes),
        "normaliser": norm.to_dict(),
        "train_config": asdict(cfg),
        "n_members": len(model.members) if isinstance(model, Ensemble) else 0,  # 0: a single RoadNet
        "card": card,
    }
    buf = io.BytesIO()
    torch.save(payload, buf)
    return buf.getvalue()


def load(path: Path) -> tuple[RoadNet | Ensemble, Normaliser, dict]:
    """Model (in eval mode), normaliser and the whole metadata dict (``card`` among it)."""
    path = Path(path)
    try:
        payload = torch.load(path, weights_only=True, map_location="cpu")
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint") from None
    except IsADirectoryError:
        raise CheckpointError(f"{path}: a folder, not a checkpoint file") from None
    except Exception:  # torch raises several types, with pages of advice, for a file it cannot read
        raise CheckpointError(f"{path}: not a roadvib checkpoint (torch cannot read it)") from None
    if not isinstance(payload, dict) or payload.get("checkpoint_version") != CHECKPOINT_VERSION:
        found = payload.get("checkpoint_version") if isinstance(payload, dict) else None
        raise CheckpointError(f"{path}: checkpoint version {found}, this roadvib reads {CHECKPOINT_VERSION}; "
                              "retrain with `pipeline train`")
    try:
        model, norm = _build(payload)
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"{path}: damaged checkpoint ({first[:200]}); retrain with `pipeline train`") from None
    return model, norm, payload


def _build(payload: dict) -> tuple[RoadNet | Ensemble, Normaliser]:
    cfg, classes = payload["train_config"], payload["classes"]
    norm = Normaliser(**payload["normaliser"])
    if len(norm.mean) != len(norm.scalars) or len(norm.std) != len(norm.scalars):
        raise ValueError("normaliser statistics do not match its columns")

    def member():
        return RoadNet(len(norm.scalars), norm.n_channels, len(classes), int(cfg["width"]), float(cfg["dropout"]))

    n = int(payload["n_members"])
    model = Ensemble([member() for _ in range(n)]) if n else member()
    model.load_state_dict(payload["state_dict"])  # strict: a missing key or wrong shape raises
    model.eval()
    return model, norm
