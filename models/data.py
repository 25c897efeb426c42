"""From a window table to tensors: column choice, signed-log compression, normalisation.

Normalisation statistics are computed on the training windows only and travel with the
checkpoint as plain lists, so a scored video is transformed exactly like training data.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd
import torch


@dataclass(frozen=True)
class Inputs:
    """The window-table columns a network reads: scalar features (``log_scalars`` among
    them are compressed with a log first) and one list of trace columns per channel. The
    names come from whoever made the table; a missing column is an error, never dropped."""

    scalars: tuple[str, ...]
    log_scalars: tuple[str, ...]
    traces: tuple[tuple[str, ...], ...]

    def check(self, columns) -> None:
        missing = [c for c in (*self.scalars, *sum(self.traces, ())) if c not in columns]
        if missing:
            raise ValueError(f"the window table lacks {len(missing)} input column(s): {', '.join(missing[:5])}")
        if not self.scalars or not self.traces or any(len(t) != len(self.traces[0]) for t in self.traces):
            raise ValueError("inputs need scalar columns and trace channels of one length")


@dataclass
class Normaliser:
    """Column names and the statistics that map a window table to network inputs."""

    scalars: list[str]
    log_scalars: list[str]
    traces: list[list[str]]  # one list of columns per channel
    mean: list[float]
    std: list[float]
    trace_scale: list[float]  # per channel

    @classmethod
    def fit(cls, df: pd.DataFrame, inputs: Inputs) -> Normaliser:
        inputs.check(df.columns)
        scalars, logs = list(inputs.scalars), [c for c in inputs.scalars if c in inputs.log_scalars]
        traces = [list(t) for t in inputs.traces]
        x = _compress(df, scalars, logs)
        std = np.nanstd(x, axis=0)
        scales = [float(np.nanstd(df[t].to_numpy(dtype=np.float64))) for t in traces]
        return cls(scalars, logs, traces, np.nan_to_num(np.nanmean(x, axis=0)).tolist(),
                   np.where(std > 1e-9, std, 1.0).tolist(), [s if s > 1e-12 else 1.0 for s in scales])

    @property
    def n_channels(self) -> int:
        return len(self.traces)

    def transform(self, df: pd.DataFrame) -> tuple[torch.Tensor, torch.Tensor]:
        """(scalars (n, k), traces (n, channels, length)) as float32 tensors."""
        Inputs(tuple(self.scalars), tuple(self.log_scalars), tuple(map(tuple, self.traces))).check(df.columns)
        x = (_compress(df, self.scalars, self.log_scalars) - np.array(self.mean)) / np.array(self.std)
        tr = np.stack([df[cols].to_numpy(dtype=np.float64) / scale
                       for cols, scale in zip(self.traces, self.trace_scale, strict=True)], axis=1)
        tr = np.sign(tr) * np.log1p(np.abs(tr))  # impulses span decades too
        x = np.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)
        tr = np.nan_to_num(tr, nan=0.0, posinf=0.0, neginf=0.0)
        return torch.tensor(x, dtype=torch.float32), torch.tensor(tr, dtype=torch.float32)

    def to_dict(self) -> dict:
        return asdict(self)


def _compress(df: pd.DataFrame, cols: list[str], logs: list[str]) -> np.ndarray:
    out = []
    for c in cols:
        v = df[c].to_numpy(dtype=np.float64)
        out.append(np.log(np.abs(v) + 1e-6) if c in logs else v)
    return np.column_stack(out)


def encode_labels(labels: pd.Series, classes: tuple[str, ...]) -> torch.Tensor:
    unknown = set(labels) - set(classes)
    if unknown:
        raise ValueError(f"unknown labels {sorted(unknown)}; expected {', '.join(classes)}")
    return torch.tensor([classes.index(v) for v in labels], dtype=torch.long)
