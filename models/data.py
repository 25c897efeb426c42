"""From a window table to tensors: column choice, signed-log compression, normalisation.

Normalisation statistics are computed on the training windows only and travel with the
checkpoint as plain lists, so a scored video is transformed exactly like training data.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd
import torch

CLASSES = ("smooth", "rough", "bump", "pothole")
SCALARS = ("rms", "peak", "crest", "kurtosis", "skewness", "dom_freq", "centroid", "band_low", "band_mid",
           "band_high", "wk_rms", "pitch_rate_rms", "pitch_rate_peak", "roll_rate_rms", "roll_rate_peak",
           "speed")
#: Magnitudes spanning decades: compressed with log before normalising.
LOG_SCALARS = {"rms", "peak", "crest", "kurtosis", "band_low", "band_mid", "band_high", "wk_rms",
               "pitch_rate_rms", "pitch_rate_peak", "roll_rate_rms", "roll_rate_peak"}
#: Trace channels for the CNN: a_z, pitch rate, roll rate (column-name stems).
CHANNELS = ("trace_", "pitch_rate_trace_", "roll_rate_trace_")


def trace_names(columns, stem: str) -> list[str]:
    return sorted(c for c in columns if c.startswith(stem))


@dataclass
class Normaliser:
    """Column names and the statistics that map a window table to network inputs."""

    prefix: str  # "" for the camera, "imu_" for the IMU reference
    scalars: list[str]
    traces: list[list[str]]  # one list of columns per channel
    mean: list[float]
    std: list[float]
    trace_scale: list[float]  # per channel

    @classmethod
    def fit(cls, df: pd.DataFrame, prefix: str = "") -> Normaliser:
        scalars = [prefix + s for s in SCALARS if prefix + s in df]
        traces = [names for stem in CHANNELS if (names := trace_names(df.columns, prefix + stem))]
        if not scalars or not traces or any(len(t) != len(traces[0]) for t in traces):
            raise ValueError(f"no complete {prefix or 'camera'} feature columns in the window table")
        x = _compress(df, scalars, prefix)
        std = np.nanstd(x, axis=0)
        scales = [float(np.nanstd(df[t].to_numpy(dtype=np.float64))) for t in traces]
        return cls(prefix, scalars, traces, np.nan_to_num(np.nanmean(x, axis=0)).tolist(),
                   np.where(std > 1e-9, std, 1.0).tolist(), [s if s > 1e-12 else 1.0 for s in scales])

    @property
    def n_channels(self) -> int:
        return len(self.traces)

    def transform(self, df: pd.DataFrame) -> tuple[torch.Tensor, torch.Tensor]:
        """(scalars (n, k), traces (n, channels, length)) as float32 tensors."""
        missing = [c for c in self.scalars + sum(self.traces, []) if c not in df]
        if missing:
            raise ValueError(f"window table lacks columns {missing[:5]}")
        x = (_compress(df, self.scalars, self.prefix) - np.array(self.mean)) / np.array(self.std)
        tr = np.stack([df[cols].to_numpy(dtype=np.float64) / scale
                       for cols, scale in zip(self.traces, self.trace_scale, strict=True)], axis=1)
        tr = np.sign(tr) * np.log1p(np.abs(tr))  # impulses span decades too
        x = np.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)
        tr = np.nan_to_num(tr, nan=0.0, posinf=0.0, neginf=0.0)
        return torch.tensor(x, dtype=torch.float32), torch.tensor(tr, dtype=torch.float32)

    def to_dict(self) -> dict:
        return asdict(self)


def _compress(df: pd.DataFrame, cols: list[str], prefix: str) -> np.ndarray:
    out = []
    for c in cols:
        v = df[c].to_numpy(dtype=np.float64)
        out.append(np.log(np.abs(v) + 1e-6) if c[len(prefix):] in LOG_SCALARS else v)
    return np.column_stack(out)


def encode_labels(labels: pd.Series) -> torch.Tensor:
    unknown = set(labels) - set(CLASSES)
    if unknown:
        raise ValueError(f"unknown labels {sorted(unknown)}; expected {', '.join(CLASSES)}")
    return torch.tensor([CLASSES.index(v) for v in labels], dtype=torch.long)
