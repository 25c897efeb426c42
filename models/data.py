"""From a sequence DataFrame (one drive on a uniform time grid) to tensors.

A sequence has a time column ``t`` (s), the caller's input channel columns (NaN = missing) and,
for training, the label columns ``y`` (class index, -1 = ignore the step), ``severity_cm`` and
``iri_m_km`` (NaN where not applicable). Normalisation statistics are fitted on the training
sequences only and travel with the checkpoint as plain lists.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd
import torch

LABELS = ("y", "severity_cm", "iri_m_km")
MIN_IRI_M_KM = 0.01  # IRI targets are clipped here before the log
FAR_IQR = 50.0  # interquartile ranges from the median beyond which a value is left out of the statistics


def _require(df: pd.DataFrame, cols: Sequence[str], what: str) -> None:
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise ValueError(f"the sequence lacks {len(missing)} {what} column(s): {', '.join(missing[:5])}")


def step_s(df: pd.DataFrame) -> float:
    """The grid's time step (s): the median difference of column ``t``."""
    _require(df, ["t"], "time")
    t = df["t"].to_numpy(dtype=np.float64)
    if len(t) < 2:
        raise ValueError("a sequence of fewer than 2 steps has no time step")
    dt = float(np.median(np.diff(t)))
    if not dt > 0:
        raise ValueError(f"column t must increase; its median step is {dt:g} s")
    return dt


def _compress(df: pd.DataFrame, cols: Sequence[str], logs: Sequence[str]) -> np.ndarray:
    """(T, C) float64: each column, log(|v| + 1e-6) for ``logs``."""
    out = np.empty((len(df), len(cols)))
    for j, c in enumerate(cols):
        v = df[c].to_numpy(dtype=np.float64)
        out[:, j] = np.log(np.abs(v) + 1e-6) if c in logs else v
    return out


@dataclass
class StepNormaliser:
    """Input channel names and per-channel standardisation statistics (after log compression of
    ``log_channels``). ``dt_s`` is the training grid's step (s); sequences on another grid are refused."""

    channels: list[str]
    log_channels: list[str]  # a subset of channels, compressed with log(|v| + 1e-6) first
    mean: list[float]
    std: list[float]
    dt_s: float | None = None

    @classmethod
    def fit(cls, seqs: list[pd.DataFrame], channels: Sequence[str], log_channels: Sequence[str]) -> StepNormaliser:
        channels, logs = list(channels), list(log_channels)
        if not channels:
            raise ValueError("no input channels given")
        if len(set(channels)) != len(channels):
            raise ValueError(f"input channels repeat a name: {', '.join(channels)}")
        stray = [c for c in logs if c not in channels]
        if stray:
            raise ValueError(f"log channels {', '.join(stray)} are not among the input channels")
        if not seqs:
            raise ValueError("no sequences to fit the normaliser on")
        for df in seqs:
            _require(df, channels, "input")
        x = np.concatenate([_compress(df, channels, logs) for df in seqs])
        x[~np.isfinite(x)] = np.nan
        # A value more than FAR_IQR interquartile ranges from its channel's median is left out
        # of the statistics: a failed fit's 1e12 must not set the scale every step is read on.
        # (It also leaves out the rarest real jolts: 14 of 79,000 a_z samples of 150 varied
        # drives, 3 % of the sd. A channel with no spread, IQR 0, keeps every value.)
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN channel (the paper's method)
            q1, med, q3 = np.nanpercentile(x, [25, 50, 75], axis=0)
        far = np.abs(x - med) > FAR_IQR * np.where(q3 > q1, q3 - q1, np.inf)
        x[far] = np.nan
        n = np.sum(np.isfinite(x), axis=0)
        mean = np.where(n > 0, np.nansum(x, axis=0) / np.maximum(n, 1), 0.0)
        var = np.where(n > 0, np.nansum((x - mean) ** 2, axis=0) / np.maximum(n, 1), 1.0)
        std = np.sqrt(var)
        dts = [step_s(df) for df in seqs if len(df) > 1]
        return cls(channels, logs, mean.tolist(), np.where(std > 1e-9, std, 1.0).tolist(),
                   float(np.median(dts)) if dts else None)

    def transform(self, df: pd.DataFrame, squash: bool = True) -> torch.Tensor:
        """(C, T) float32: standardised channels squashed by asinh (linear within about one
        sd, logarithmic beyond, so a failed fit's 100-sd outlier does not swamp a layer while
        a defect's 5-sd jolt still stands out), NaN and inf set to 0 (the mean). ``squash``
        False leaves the asinh to the caller (training varies a gain before it)."""
        _require(df, self.channels, "input")
        if self.dt_s is not None and len(df) > 1 and "t" in df.columns:
            dt = step_s(df)
            if abs(dt - self.dt_s) > 0.01 * self.dt_s:
                raise ValueError(f"the sequence's time step is {dt:g} s but the model was trained on "
                                 f"{self.dt_s:g} s; resample it to the training grid")
        x = (_compress(df, self.channels, self.log_channels) - np.array(self.mean)) / np.array(self.std)
        x = np.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)
        x = np.arcsinh(x) if squash else x
        return torch.from_numpy(np.ascontiguousarray(x.T, dtype=np.float32))

    def to_dict(self) -> dict:
        return asdict(self)


def step_targets(df: pd.DataFrame, n_classes: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Training targets of one sequence: y (T,) long (-1 = ignore), severity (T,) cm and
    log IRI (T,) log m/km, both float32 with NaN where not applicable."""
    _require(df, LABELS, "label")
    y = df["y"].to_numpy()
    if len(y) and (not np.all(np.isfinite(y.astype(np.float64))) or np.any(y != np.round(y))):
        raise ValueError("column y must hold whole class indices (-1 = ignore)")
    y = y.astype(np.int64)
    bad = (y < -1) | (y >= n_classes)
    if bad.any():
        raise ValueError(f"column y holds {y[bad][0]}; class indices run 0..{n_classes - 1} (-1 = ignore)")
    sev = df["severity_cm"].to_numpy(dtype=np.float64, copy=True)
    iri = df["iri_m_km"].to_numpy(dtype=np.float64, copy=True)
    for name, v in (("severity_cm", sev), ("iri_m_km", iri)):
        if np.any(v[np.isfinite(v)] < 0):
            raise ValueError(f"column {name} must not be negative")
    with np.errstate(invalid="ignore"):
        log_iri = np.log(np.maximum(iri, MIN_IRI_M_KM))
    log_iri[~np.isfinite(iri)] = np.nan
    sev[~np.isfinite(sev)] = np.nan
    return (torch.from_numpy(y), torch.from_numpy(sev.astype(np.float32)),
            torch.from_numpy(log_iri.astype(np.float32)))


def encode_labels(labels: Sequence, classes: Sequence[str]) -> np.ndarray:
    """Class names to indices (int64) for column ``y``; a missing label (None or NaN) becomes -1
    (ignored); an unknown name is a ValueError."""
    s = pd.Series(labels, dtype=object)
    known = s.notna()
    unknown = sorted(set(s[known]) - set(classes))
    if unknown:
        raise ValueError(f"unknown labels {unknown[:5]}; expected {', '.join(classes)}")
    index = {c: i for i, c in enumerate(classes)}
    return np.array([index[v] if k else -1 for v, k in zip(s, known, strict=True)], dtype=np.int64)
