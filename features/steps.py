"""A drive as a uniform step sequence: the detector's input channels and, for training,
its labels per step.

Every video becomes ``STEP_HZ`` steps whatever its frame rate: a faster trace is averaged
over each step, a slower one interpolated, so one network reads 10 Hz and 60 Hz video
alike. A step's time is its centre, (k + 0.5) / STEP_HZ.

Labels: a step within ``FRONT_HALF_S`` of a defect's front-axle crossing carries the
defect's class and its size (``severity_cm``: bump height or pothole depth); the rear
axle's crossing is not a second event and keeps the road's label, so the network learns
to report each defect once. Other steps are ``rough`` on a rough stretch, else ``smooth``.
Every step carries the IRI (m/km) of the road under the car.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from features.signal import dynamic_acc

#: The step sequence's version: a model trained on other inputs is refused.
STEP_SCHEMA_VERSION = "steps/1"
#: Steps per second of the detector's input (Hz).
STEP_HZ = 20.0
#: s either side of a front-axle crossing whose steps carry the defect's label.
FRONT_HALF_S = 0.15
#: The camera channels, each marked True if it is a magnitude spanning decades (a model
#: compresses it with a log): a_z (m/s^2), pitch and roll rate (rad/s), speed (m/s), the
#: heave rate (m/s), the pair fits' own pitch and heave rates before the smoother (rad/s,
#: m/s: a bump's jolt is sharper there), the smoother's posterior sd of the pitch rate
#: (rad/s) and heave rate (m/s), the fit residual (px), the share of points the fit explains, the
#: frame-to-frame match correlation, the road band's texture (grey levels/px), the share
#: of usable pairs, and ``noise_floor``: the video's median pitch-rate uncertainty (rad/s),
#: one value for the whole video.
CAMERA_CHANNELS = {"a_z": False, "pitch_rate": False, "roll_rate": False, "speed": True, "heave_rate": False,
                   "pitch_rate_fit": False, "heave_rate_fit": False, "pitch_sd": True, "heave_sd": True,
                   "resid_px": True, "inlier_frac": False, "match_corr": False, "texture": True, "usable": False,
                   "noise_floor": True}
#: Camera channels that are per-pair motion steps (or their sd) of ``motion`` times the
#: frame rate: rates, the same at any fps.
MOTION_RATES = {"heave_rate": "heave", "pitch_rate_fit": "pitch_fit", "heave_rate_fit": "heave_fit",
                "pitch_sd": "pitch_sd", "heave_sd": "heave_sd"}
#: The IMU reference's channels: the same physical signals, measured.
IMU_CHANNELS = {"a_z": False, "pitch_rate": False, "roll_rate": False, "speed": True}
#: A step counts as unusable (``unknown``) below this share of usable frame pairs.
MIN_USABLE = 0.5
#: Label columns of a training sequence (``y`` is the class index, -1 ignored).
LABEL_COLUMNS = ("y", "severity_cm", "iri_m_km")


def step_times(duration_s: float) -> np.ndarray:
    """Centres (s) of the whole steps inside [0, duration_s]."""
    n = int(np.floor(duration_s * STEP_HZ + 1e-9))
    return (np.arange(max(n, 0)) + 0.5) / STEP_HZ


#: Sub-samples per step at which a trace is interpolated before the step mean.
SUBSTEPS = 4


def to_steps(t_steps: np.ndarray, t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``x`` sampled at times ``t`` (s, increasing) as one value per step: the linear
    interpolation of its finite samples, averaged over the step (SUBSTEPS points across
    it). The same box filter at any frame rate, so a 10 Hz and a 60 Hz trace of one signal
    give the same steps. A point whose nearest sample is not finite is left out, so a gap
    is not bridged; a step with no point left is NaN, and so is any step beyond the trace."""
    t, x = np.asarray(t, float), np.asarray(x, float)
    t_steps = np.asarray(t_steps, float)
    good = np.isfinite(x)
    if good.sum() < 2:
        return np.full(len(t_steps), np.nan)
    half = 0.5 / STEP_HZ
    sub = t_steps[:, None] + ((np.arange(SUBSTEPS) + 0.5) / SUBSTEPS - 0.5) / STEP_HZ
    flat = sub.ravel()
    v = np.interp(flat, t[good], x[good])
    right = np.clip(np.searchsorted(t, flat), 1, t.size - 1)
    nearest = np.where(np.abs(t[right - 1] - flat) <= np.abs(t[right] - flat), right - 1, right)
    v[~good[nearest] | (flat < t[0] - half) | (flat > t[-1] + half)] = np.nan
    v = v.reshape(sub.shape)
    n = np.isfinite(v).sum(axis=1)
    out = np.divide(np.nansum(v, axis=1), n, out=np.full(len(t_steps), np.nan), where=n > 0)
    return out


def camera_steps(acc: pd.DataFrame, motion: pd.DataFrame, duration_s: float, fps: float) -> pd.DataFrame:
    """The camera's step sequence. ``acc``: t, a_z, pitch_rate, roll_rate, speed and
    ``usable`` per frame pair (features.quality.mask_unusable); ``motion``: the same pairs'
    estimator columns (heave, pitch_fit, heave_fit per pair; pitch_sd, heave_sd, resid_px,
    inlier_frac, match_corr, texture)."""
    if len(acc) != len(motion):
        raise ValueError(f"acceleration has {len(acc)} pairs, motion {len(motion)}")
    t_steps = step_times(duration_s)
    t = acc.t.to_numpy(float)
    usable = acc.usable.to_numpy(bool)
    out = {"t": t_steps}
    for name in ("a_z", "pitch_rate", "roll_rate", "speed"):
        out[name] = to_steps(t_steps, t, np.where(usable, acc[name].to_numpy(float), np.nan))
    for name, col in MOTION_RATES.items():
        v = motion[col].to_numpy(float) * fps if col in motion else np.full(len(t), np.nan)
        out[name] = to_steps(t_steps, t, np.where(usable, v, np.nan))
    for name in ("resid_px", "inlier_frac", "match_corr", "texture"):
        v = motion[name].to_numpy(float) if name in motion else np.full(len(t), np.nan)
        out[name] = to_steps(t_steps, t, v)
    out["usable"] = np.nan_to_num(to_steps(t_steps, t, usable.astype(float)), nan=0.0)
    sd = out["pitch_sd"][out["usable"] >= MIN_USABLE]
    sd = sd[np.isfinite(sd)]
    out["noise_floor"] = np.full(len(t_steps), float(np.median(sd)) if sd.size else np.nan)
    return pd.DataFrame(out)


def imu_steps(imu: pd.DataFrame, odometry: pd.DataFrame, duration_s: float,
              band_hz: tuple[float, float]) -> pd.DataFrame:
    """The IMU reference's step sequence: the camera-mount accelerometer's dynamic a_z
    (m/s^2, band-passed to ``band_hz``), the gyro's pitch and roll rates (rad/s) and the
    car's own speed (``odometry``: t, speed in m/s)."""
    t_steps = step_times(duration_s)
    t = imu.t.to_numpy(float)
    acc = dynamic_acc(t, imu.cam_acc_z.to_numpy(float), band_hz)
    return pd.DataFrame({"t": t_steps, "a_z": to_steps(t_steps, t, acc),
                         "pitch_rate": to_steps(t_steps, t, imu.gyro_y.to_numpy(float)),
                         "roll_rate": to_steps(t_steps, t, imu.gyro_x.to_numpy(float)),
                         "speed": to_steps(t_steps, odometry.t.to_numpy(float), odometry.speed.to_numpy(float))})


def rough_span(t: np.ndarray, t_front: float, t_rear_end: float, duration_s: float) -> np.ndarray:
    """Bool per time in ``t`` (s): inside a rough stretch, from its front axle's entry to its
    rear axle's exit [t_front, t_rear_end), or to the drive's end ``duration_s`` where the
    rear axle never leaves it (t_rear_end NaN)."""
    end = t_rear_end if np.isfinite(t_rear_end) else duration_s
    return (np.asarray(t, float) >= t_front) & (np.asarray(t, float) < end)


def step_labels(t_steps: np.ndarray, events: pd.DataFrame, segments: pd.DataFrame, truth: pd.DataFrame,
                classes: tuple[str, ...], duration_s: float) -> pd.DataFrame:
    """``y`` (class index), ``severity_cm`` (cm, at defect steps; NaN elsewhere) and
    ``iri_m_km`` per step (on a rough stretch its own IRI, elsewhere the segment's under the
    car), from a drive's events (label, t_front, t_rear_end, amplitude_m, iri), segments
    (x_start, x_end, iri) and truth (t, x: the car's position in m)."""
    smooth, rough = classes.index("smooth"), classes.index("rough")
    y = np.full(len(t_steps), smooth, dtype=np.int64)
    sev = np.full(len(t_steps), np.nan)
    x = np.interp(t_steps, truth.t.to_numpy(float), truth.x.to_numpy(float))
    iri = np.full(len(t_steps), np.nan)
    for seg in segments.itertuples():
        iri[(x >= seg.x_start) & (x < seg.x_end)] = seg.iri
    for ev in events[events.label == "rough"].itertuples():
        on = rough_span(t_steps, ev.t_front, ev.t_rear_end, duration_s)
        y[on] = rough
        if np.isfinite(ev.iri):  # the stretch's own IRI: the axles, not the body origin, bound it
            iri[on] = ev.iri
    defects = events[events.label.isin([c for c in classes if c not in ("smooth", "rough")])]
    for ev in defects.itertuples():
        if not np.isfinite(ev.t_front):
            continue
        near = (t_steps >= ev.t_front - FRONT_HALF_S - 1e-9) & (t_steps < ev.t_front + FRONT_HALF_S - 1e-9)
        y[near] = classes.index(ev.label)
        sev[near] = 100.0 * ev.amplitude_m
    return pd.DataFrame({"y": y, "severity_cm": sev, "iri_m_km": iri})


def mark_unusable(steps: pd.DataFrame) -> pd.DataFrame:
    """Training labels with unusable steps (share of usable pairs below MIN_USABLE) set to
    -1, so the network is neither taught nor judged where the camera saw nothing."""
    if "usable" not in steps:
        return steps
    bad = steps.usable.to_numpy(float) < MIN_USABLE
    return steps.assign(y=np.where(bad, -1, steps.y.to_numpy()),
                        severity_cm=steps.severity_cm.where(~bad), iri_m_km=steps.iri_m_km.where(~bad))
