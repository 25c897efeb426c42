"""A dataset's drives as labeled step sequences (features.steps), the detector's training
and judging data, read from the cached motion and acceleration of `pipeline features`.

The camera sequence is built exactly as `pipeline score` builds it from a video (the same
unusable-pair mask, the same resampling); the IMU reference's from the drive's IMU and
odometry. Labels come from the drive's exact events, segments and truth.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from features.quality import QualityConfig, mask_unusable
from features.steps import camera_steps, imu_steps, mark_unusable, rough_span, step_labels
from pipeline import layout
from pipeline.dataset import Dataset

#: Input kinds a detector is trained on: the camera, or the IMU reference.
KINDS = ("camera", "imu")


def drive_sequence(ds: Dataset, did: str, method: str, kind: str, quality: QualityConfig,
                   band_hz: tuple[float, float]) -> pd.DataFrame:
    """One drive's labeled step sequence: inputs, ``y``, ``severity_cm`` and ``iri_m_km``
    (unusable steps ignored) and ``y_all``, ``iri_all`` (every step's class and IRI)."""
    duration = float(ds.row(did).duration_s)
    if kind == "camera":
        motion = layout.MOTION.read(ds.root, method=method, drive_id=did)
        acc = layout.ACCEL.read(ds.root, method=method, drive_id=did)
        steps = camera_steps(mask_unusable(acc, motion, quality), motion, duration, ds.fps(did))
    elif kind == "imu":
        imu = layout.IMU.read(ds.root, drive_id=did)
        truth = layout.TRUTH.read(ds.root, columns=["t", "speed"], drive_id=did)
        steps = imu_steps(imu, truth, duration, band_hz)
    else:
        raise ValueError(f"unknown input kind {kind!r}; allowed: {', '.join(KINDS)}")
    labels = drive_labels(ds, did, steps.t.to_numpy())
    # y_all, iri_all keep every step's truth for judging; y, iri_m_km (the loss's) ignore unusable steps.
    return mark_unusable(pd.concat([steps, labels], axis=1)).assign(drive_id=did, y_all=labels.y.to_numpy(),
                                                                     iri_all=labels.iri_m_km.to_numpy())


def drive_labels(ds: Dataset, did: str, t_steps: np.ndarray) -> pd.DataFrame:
    """features.steps.step_labels of one drive at step times ``t_steps`` (s), from its
    events, segments and truth."""
    return step_labels(t_steps, ds.events(did), layout.SEGMENTS.read(ds.root, drive_id=did),
                       layout.TRUTH.read(ds.root, columns=["t", "x"], drive_id=did), layout.CLASSES,
                       float(ds.row(did).duration_s))


def true_defects(ds: Dataset, ids: list[str]) -> pd.DataFrame:
    """Every bump and pothole of the drives: drive_id, label, kind, t_front (s), t_rear (s),
    severity_cm (bump height or pothole depth, cm), speed_mps (the car's speed at t_front,
    m/s) and road ("rough" where t_front lies on a rough stretch, as the step labels have it,
    else "smooth")."""
    rows = []
    for did in ids:
        everything = ds.events(did)
        ev = everything[everything.label.isin(layout.DEFECTS) & np.isfinite(everything.t_front)]
        truth = layout.TRUTH.read(ds.root, columns=["t", "speed"], drive_id=did)
        duration = float(ds.row(did).duration_s)
        on_rough = np.zeros(len(ev), bool)
        for r in everything[everything.label == layout.ROUGH].itertuples():
            on_rough |= rough_span(ev.t_front.to_numpy(float), r.t_front, r.t_rear_end, duration)
        road = np.where(on_rough, layout.ROUGH, layout.SMOOTH)
        rows.append(pd.DataFrame({"drive_id": did, "label": ev.label, "kind": ev.kind, "t_front": ev.t_front,
                                  "t_rear": ev.t_rear, "severity_cm": 100.0 * ev.amplitude_m,
                                  "speed_mps": np.interp(ev.t_front, truth.t, truth.speed), "road": road}))
    cols = ["drive_id", "label", "kind", "t_front", "t_rear", "severity_cm", "speed_mps", "road"]
    return pd.concat(rows, ignore_index=True) if rows else pd.DataFrame(columns=cols)
