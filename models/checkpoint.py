"""Checkpoints: the state_dict plus plain metadata (classes, normaliser, training config, the net's
hyper-parameters and the caller's model card), loadable with ``torch.load(weights_only=True)``.

``to_bytes`` makes the file's content (the caller writes it atomically); ``load`` refuses a
file that is not a checkpoint, or whose weights do not fit the network it describes, with
one ``CheckpointError`` line.
"""

from __future__ import annotations

import io
from dataclasses import asdict
from pathlib import Path

import torch

from models.data import StepNormaliser
from models.network import Ensemble, StepNet
from models.train import TrainConfig

CHECKPOINT_VERSION = 3


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable, damaged or not a roadvib checkpoint."""


def to_bytes(model: StepNet | Ensemble, norm: StepNormaliser, classes: tuple[str, ...], cfg: TrainConfig,
             card: dict) -> bytes:
    """The checkpoint file's content. ``card`` holds plain data (str, numbers, lists, dicts)."""
    members = list(model.members) if isinstance(model, Ensemble) else [model]
    nets = [m.hparams for m in members]
    if any(h != nets[0] for h in nets):
        raise ValueError("ensemble members differ in shape; a checkpoint holds one member shape")
    if nets[0]["n_classes"] != len(classes) or nets[0]["n_inputs"] != len(norm.channels):
        raise ValueError(f"the net has {nets[0]['n_inputs']} inputs and {nets[0]['n_classes']} classes, "
                         f"but the normaliser has {len(norm.channels)} channels and there are {len(classes)} classes")
    payload = {
        "checkpoint_version": CHECKPOINT_VERSION,
        "state_dict": model.state_dict(),
        "classes": list(classes),
        "normaliser": norm.to_dict(),
        "train_config": asdict(cfg),
        "n_members": len(members) if isinstance(model, Ensemble) else 0,  # 0: a single StepNet
        "net": {key: nets[0][key] for key in ("n_inputs", "width", "dilations", "kernel")},
        "card": card,
    }
    buf = io.BytesIO()
    torch.save(payload, buf)
    return buf.getvalue()


def load(path: Path) -> tuple[StepNet | Ensemble, StepNormaliser, dict]:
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
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError, IndexError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"{path}: damaged checkpoint ({first[:200]}); retrain with `pipeline train`") from None
    return model, norm, payload


def _build(payload: dict) -> tuple[StepNet | Ensemble, StepNormaliser]:
    net, classes = payload["net"], payload["classes"]
    norm = StepNormaliser(**payload["normaliser"])
    if not len(norm.mean) == len(norm.std) == len(norm.channels) == int(net["n_inputs"]):
        raise ValueError("normaliser statistics do not match its channels and the net's inputs")

    def member() -> StepNet:
        return StepNet(int(net["n_inputs"]), len(classes), int(net["width"]), tuple(int(d) for d in net["dilations"]),
                       int(net["kernel"]))

    n = int(payload["n_members"])
    model = Ensemble([member() for _ in range(n)]) if n else member()
    model.load_state_dict(payload["state_dict"])  # strict: a missing key or wrong shape raises
    model.eval()
    return model, norm
