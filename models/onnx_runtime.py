"""Torch-free inference: an exported net (``model.onnx``) and its card JSON, run with
onnxruntime and numpy only, giving the same StepPrediction as ``models.train.predict_steps``.

The graph (written by ``pipeline export``) maps x (1, C, T) float32, the normalised step
channels, to class probabilities (1, K, T), severity (1, T) cm and log IRI (1, T) log m/km,
for any T. The card JSON beside it holds the normaliser, the classes, the net's receptive
radius (steps) and the ONNX file's sha256, so a card is never read with another file's net.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from models.prediction import StepPrediction, iri_from_log

CARD_SCHEMA = "onnx_card/1"
INPUT = "x"
OUTPUTS = ("probs", "severity_cm", "log_iri")
CHUNK = 20000  # steps per run (about 17 min at 20 Hz), plus a halo of the net's radius on each side


class OnnxModelError(ValueError):
    """An ONNX model or its card JSON is missing, unreadable or damaged, or the two do not belong together."""


@dataclass(frozen=True)
class ArrayNormaliser:
    """``models.data.StepNormaliser``'s transform in numpy: the same fields (its ``to_dict``)."""

    channels: list[str]
    log_channels: list[str]
    mean: list[float]
    std: list[float]
    dt_s: float | None = None

    def transform(self, df: pd.DataFrame) -> np.ndarray:
        """(C, T) float32: log-compressed ``log_channels``, standardised, asinh-squashed, NaN
        and inf set to 0 (exactly StepNormaliser.transform)."""
        missing = [c for c in self.channels if c not in df.columns]
        if missing:
            raise ValueError(f"the sequence lacks {len(missing)} input column(s): {', '.join(missing[:5])}")
        if self.dt_s is not None and len(df) > 1 and "t" in df.columns:
            dt = float(np.median(np.diff(df["t"].to_numpy(dtype=np.float64))))
            if not dt > 0:
                raise ValueError(f"column t must increase; its median step is {dt:g} s")
            if abs(dt - self.dt_s) > 0.01 * self.dt_s:
                raise ValueError(f"the sequence's time step is {dt:g} s but the model was trained on "
                                 f"{self.dt_s:g} s; resample it to the training grid")
        x = np.empty((len(df), len(self.channels)))
        for j, c in enumerate(self.channels):
            v = df[c].to_numpy(dtype=np.float64)
            x[:, j] = np.log(np.abs(v) + 1e-6) if c in self.log_channels else v
        x = (x - np.array(self.mean)) / np.array(self.std)
        x = np.arcsinh(np.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0))
        return np.ascontiguousarray(x.T, dtype=np.float32)


class OnnxStepNet:
    """An exported net in an onnxruntime session, with its normaliser and classes."""

    def __init__(self, model: bytes | Path, normaliser: ArrayNormaliser, classes: tuple[str, ...], radius: int):
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.log_severity_level = 3  # errors only
        opts.intra_op_num_threads = opts.inter_op_num_threads = 1  # small inputs: threads only contend with the flow
        self.session = ort.InferenceSession(model if isinstance(model, bytes) else str(model), opts,
                                            providers=["CPUExecutionProvider"])
        self.normaliser, self.classes, self.radius = normaliser, tuple(classes), int(radius)
        shape = self.session.get_inputs()[0].shape
        if self.session.get_inputs()[0].name != INPUT or len(shape) != 3 or shape[1] != len(normaliser.channels):
            raise ValueError(f"the graph takes {self.session.get_inputs()[0].name} {shape}, not "
                             f"{INPUT} [1, {len(normaliser.channels)}, steps]")
        if tuple(o.name for o in self.session.get_outputs()) != OUTPUTS:
            raise ValueError(f"the graph's outputs are not {', '.join(OUTPUTS)}")

    def run(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One pass over x (C, T) float32: probabilities (K, T), severity (T,) cm, log IRI (T,)."""
        probs, sev, log_iri = self.session.run(None, {INPUT: x[None]})
        return probs[0], sev[0], log_iri[0]

    def predict(self, df: pd.DataFrame, chunk: int = CHUNK) -> StepPrediction:
        """Per-step prediction of one sequence, ``chunk`` steps at a time with a halo of the
        net's radius on each side (memory bounded; equal to one whole pass)."""
        if chunk < 1:
            raise ValueError(f"chunk: {chunk} steps; it must be at least 1")
        x = self.normaliser.transform(df)
        n, halo = x.shape[1], self.radius
        probs = np.zeros((n, len(self.classes)), dtype=np.float32)
        sev, log_iri = np.zeros(n, dtype=np.float32), np.zeros(n, dtype=np.float32)
        for start in range(0, n, chunk):
            stop = min(n, start + chunk)
            lo, hi = max(0, start - halo), min(n, stop + halo)
            p, s, r = self.run(np.ascontiguousarray(x[:, lo:hi]))
            keep = slice(start - lo, stop - lo)
            probs[start:stop], sev[start:stop], log_iri[start:stop] = p[:, keep].T, s[keep], r[keep]
        return StepPrediction(probs, sev, iri_from_log(log_iri))


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def load(onnx_path: Path, card_path: Path) -> tuple[OnnxStepNet, dict]:
    """(net, the whole card JSON) of an exported model, or one OnnxModelError line."""
    onnx_path, card_path = Path(onnx_path), Path(card_path)
    try:
        data = onnx_path.read_bytes()
    except FileNotFoundError:
        raise OnnxModelError(f"{onnx_path}: no such ONNX model") from None
    except IsADirectoryError:
        raise OnnxModelError(f"{onnx_path}: a folder, not an ONNX model") from None
    try:
        meta = json.loads(card_path.read_text())
    except FileNotFoundError:
        raise OnnxModelError(f"{onnx_path}: no card beside it ({card_path.name}); re-export it with "
                             "`pipeline export`") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise OnnxModelError(f"{card_path}: not a readable card JSON ({type(exc).__name__})") from None
    if not isinstance(meta, dict) or meta.get("schema") != CARD_SCHEMA:
        found = meta.get("schema") if isinstance(meta, dict) else None
        raise OnnxModelError(f"{card_path}: card schema {found}, this roadvib reads {CARD_SCHEMA}; "
                             "re-export with `pipeline export`")
    if meta.get("onnx_sha256") != sha256_bytes(data):
        raise OnnxModelError(f"{card_path}: the card belongs to another ONNX file than {onnx_path.name}; "
                             "re-export with `pipeline export`")
    try:
        norm = ArrayNormaliser(**meta["normaliser"])
        net = OnnxStepNet(data, norm, tuple(meta["classes"]), int(meta["radius"]))
    except Exception as exc:  # onnxruntime raises its own types for a graph it cannot load
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise OnnxModelError(f"{onnx_path}: not a roadvib ONNX model ({first[:200]})") from None
    return net, meta
