"""Fixed windows over a drive: features of the camera trace, the IMU reference, labels.

A window is labeled ``pothole`` or ``bump`` when an axle crosses such a defect inside
it (the crossing nearest the window's centre wins if there are two); otherwise
``rough`` when more than half of it is spent on a rough segment; otherwise ``smooth``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from features.signal import dynamic_acc
from features.spectral import spectral_features, time_features

#: Bumped with the estimator too (motion model 8): a model trained on older features is refused.
FEATURE_SCHEMA_VERSION = "windows/5"
#: The scalar features of a window, each marked True if it is a magnitude spanning decades
#: (a model may compress it with a log). ``speed`` is m/s; the rest are described in
#: ``features.spectral`` and ``signal_windows``.
SCALAR_FEATURES = {"rms": True, "peak": True, "crest": True, "kurtosis": True, "skewness": False,
                   "dom_freq": False, "centroid": False, "band_low": True, "band_mid": True, "band_high": True,
                   "wk_rms": True, "pitch_rate_rms": True, "pitch_rate_peak": True, "roll_rate_rms": True,
                   "roll_rate_peak": True, "speed": False}
#: The resampled traces of a window (column stems): a_z, pitch rate, roll rate.
TRACE_STEMS = ("trace_", "pitch_rate_trace_", "roll_rate_trace_")
#: Event labels that mark a defect crossing, and the rough-segment label.
DEFECT_LABELS = ("bump", "pothole")
ROUGH_LABEL, SMOOTH_LABEL = "rough", "smooth"


@dataclass(frozen=True)
class WindowConfig:
    """Window length and hop (s), samples in the resampled trace, the band (Hz) the IMU
    reference is filtered to, and the least share of finite camera samples a window
    needs."""

    length_s: float = field(default=2.0, metadata={"range": (0.5, 30.0)})
    hop_s: float = field(default=0.5, metadata={"range": (0.05, 30.0)})
    trace_len: int = field(default=64, metadata={"range": (8, 1024)})
    band_hz: tuple[float, float] = field(default=(0.5, 14.0), metadata={"range": (0.05, 100.0)})
    min_valid: float = field(default=0.8, metadata={"range": (0.0, 1.0)})


CHUNK_WINDOWS = 256


def trace_columns(n: int, prefix: str = "") -> list[str]:
    return [f"{prefix}trace_{i:02d}" for i in range(n)]


def scalar_feature_names(prefix: str = "") -> list[str]:
    """The scalar feature columns of a window table (``imu_`` for the IMU reference)."""
    return [prefix + name for name in SCALAR_FEATURES]


def magnitude_feature_names(prefix: str = "") -> list[str]:
    return [prefix + name for name, magnitude in SCALAR_FEATURES.items() if magnitude]


def trace_feature_names(trace_len: int, prefix: str = "") -> list[list[str]]:
    """The trace columns of each channel, in TRACE_STEMS order."""
    return [[f"{prefix}{stem}{i:02d}" for i in range(trace_len)] for stem in TRACE_STEMS]


def window_starts(duration_s: float, cfg: WindowConfig) -> np.ndarray:
    """Start times (s) of every whole window inside [0, duration_s]."""
    n = int(np.floor((duration_s - cfg.length_s) / cfg.hop_s + 1e-9)) + 1
    return np.arange(max(n, 0)) * cfg.hop_s


def window_labels(starts: np.ndarray, length_s: float, events: pd.DataFrame, duration_s: float) -> list[str]:
    """The label of each window from the drive's events (see module docstring)."""
    labels = []
    defects = events[events.label.isin(DEFECT_LABELS)]
    crossings = [(t, lab) for lab, tf, tr in zip(defects.label, defects.t_front, defects.t_rear, strict=True)
                 for t in (tf, tr) if np.isfinite(t)]
    rough = events[events.label == ROUGH_LABEL]
    spans = [(tf, te if np.isfinite(te) else duration_s)
             for tf, te in zip(rough.t_front, rough.t_rear_end, strict=True)]
    for t0 in starts:
        t1, mid = t0 + length_s, t0 + length_s / 2
        inside = [(abs(t - mid), lab) for t, lab in crossings if t0 <= t < t1]
        if inside:
            labels.append(min(inside)[1])
            continue
        on_rough = sum(max(0.0, min(t1, b) - max(t0, a)) for a, b in spans)
        labels.append(ROUGH_LABEL if on_rough > length_s / 2 else SMOOTH_LABEL)
    return labels


def _rate_stats(r: np.ndarray, name: str) -> dict[str, float]:
    r = r[np.isfinite(r)]
    r = r - r.mean() if r.size else np.full(1, np.nan)
    return {f"{name}_rms": float(np.sqrt(np.mean(r**2))), f"{name}_peak": float(np.max(np.abs(r)))}


def signal_windows(t: np.ndarray, x: np.ndarray, fs: float, starts: np.ndarray, cfg: WindowConfig,
                   rates: dict[str, np.ndarray] | None = None, prefix: str = "",
                   speed: tuple[np.ndarray, np.ndarray] | None = None) -> pd.DataFrame:
    """Features of x (one row per window start): time and spectral features; for each
    named angular rate (rad/s, same samples as x) its RMS, peak and resampled trace
    (``<name>_trace_NN``); x itself resampled to trace_len points (``trace_NN``); and,
    given ``speed`` = (times, m/s), the window's median ``speed``: the same road shakes a
    car harder the faster it goes. Rows whose window holds too few finite samples are
    empty (NaN)."""
    rows, chunks = [], []
    rates = rates or {}
    for i, t0 in enumerate(starts):
        if len(rows) == CHUNK_WINDOWS:  # dicts of floats cost ~100 B a value: keep few alive
            chunks.append(pd.DataFrame(rows, index=range(i - len(rows), i)))
            rows = []
        sel = (t >= t0) & (t < t0 + cfg.length_s)
        w = x[sel]
        finite = np.isfinite(w)
        expected = cfg.length_s * fs
        if finite.sum() < max(8, cfg.min_valid * expected):
            rows.append({})
            continue
        tw = t[sel][finite]
        w = w[finite]
        row = {**time_features(w), **spectral_features(w, fs)}
        grid = t0 + (np.arange(cfg.trace_len) + 0.5) * cfg.length_s / cfg.trace_len
        for name, rate in rates.items():
            r = rate[sel]
            row.update(_rate_stats(r, name))
            ok = np.isfinite(r)
            trace = np.interp(grid, t[sel][ok], r[ok]) if ok.sum() > 1 else np.zeros(cfg.trace_len)
            row.update(zip(trace_columns(cfg.trace_len, f"{name}_"), trace, strict=True))
        row.update(zip(trace_columns(cfg.trace_len), np.interp(grid, tw, w), strict=True))
        if speed is not None:
            ts, vs = speed
            inside = (ts >= t0) & (ts < t0 + cfg.length_s) & np.isfinite(vs)
            row["speed"] = float(np.median(vs[inside])) if inside.any() else np.nan
        rows.append(row)
    chunks.append(pd.DataFrame(rows, index=range(len(starts) - len(rows), len(starts))))
    out = pd.concat(chunks) if len(chunks) > 1 else chunks[0]
    return out.add_prefix(prefix)


def drive_windows(camera: pd.DataFrame, fps: float, imu: pd.DataFrame, events: pd.DataFrame,
                  drive_id: str, split: str, duration_s: float, cfg: WindowConfig,
                  odometry: pd.DataFrame | None = None) -> pd.DataFrame:
    """All windows of one drive: ids, times, label, camera features and ``imu_`` features.

    camera: t (s), a_z (m/s^2 or px/s^2), pitch_rate and roll_rate (rad/s), speed (m/s)
    per frame pair. imu: t, cam_acc_z (m/s^2 proper, camera mount), gyro_x, gyro_y
    (rad/s). odometry: t, speed (m/s), the car's own speed for the IMU reference (as a
    vehicle bus would give it)."""
    starts = window_starts(duration_s, cfg)
    head = pd.DataFrame({"drive_id": drive_id, "split": split, "t_start": starts,
                         "t_end": starts + cfg.length_s,
                         "label": window_labels(starts, cfg.length_s, events, duration_s)})
    cam = camera_windows(camera, fps, starts, cfg)
    t_imu = imu.t.to_numpy()
    fs_imu = 1.0 / np.median(np.diff(t_imu))
    acc = dynamic_acc(t_imu, imu.cam_acc_z.to_numpy(), cfg.band_hz)
    odo = None if odometry is None else (odometry.t.to_numpy(), odometry.speed.to_numpy())
    ref = signal_windows(t_imu, acc, fs_imu, starts, cfg, prefix="imu_", speed=odo,
                         rates={"pitch_rate": imu.gyro_y.to_numpy(), "roll_rate": imu.gyro_x.to_numpy()})
    out = pd.concat([head, cam, ref], axis=1)
    # A window is kept where both sides have features (a side with none at all, such as a
    # drive whose every pair is unusable, has no columns either).
    keep = np.ones(len(out), bool)
    for side in (cam, ref):
        keep &= side[side.columns[0]].notna().to_numpy() if len(side.columns) else False
    return out[keep].reset_index(drop=True)


def camera_windows(camera: pd.DataFrame, fps: float, starts: np.ndarray, cfg: WindowConfig) -> pd.DataFrame:
    """Camera features only: what ``pipeline score`` computes for a video."""
    rates = {name: camera[name].to_numpy() for name in ("pitch_rate", "roll_rate") if name in camera}
    speed = (camera.t.to_numpy(), camera.speed.to_numpy()) if "speed" in camera else None
    return signal_windows(camera.t.to_numpy(), camera.a_z.to_numpy(), fps, starts, cfg, rates=rates, speed=speed)
