"""Benchmark: how well the camera's vertical acceleration matches the camera-mount IMU on
held-out and distribution-shifted drives, for several estimator variants in one run.

    python bench/bench_fidelity.py [--train runs/demo/data] [--held-out DIR ...]
        [--still DIR ...] [--variants NAME ...] [--drives N] [--workers 2]

Each variant (VARIANTS: MotionConfig overrides, and ``wheelbase_m``, the calibration's
wheelbase term: FeaturesConfig's) gets the DIS motion of every drive (cached under
runs/bench_fidelity/<variant>/<dataset>/<drive_id>.parquet, keyed by the features stage's
motion identity: config, method, video SHA-256, MOTION_MODEL_VERSION; a variant that moves
only the calibration reads the cache of the first variant with its motion) and a
calibration fitted on the train drives of --train (pipeline.features.calibrate). Evaluated:
the val+test drives of --train and every drive of each --held-out dataset (default: every
dataset under runs/shift/, from bench/bench_shift.py, named by its folder). Per drive:

- r, lag (s), amplitude error (%) against cam_acc_z, 0.5-8 Hz (features.fidelity);
- noise floor: std (m/s^2) of the 0.5-8 Hz camera a_z and IMU cam_acc_z over smooth ISO
  class A road, 1.5 s clear of every event and 1 s clear of the drive ends (NaN if under
  2 s remain), their ratio camera / IMU (1 = the camera adds no noise of its own), and
  ``nf_err``, the std of camera minus IMU there: the camera's error on smooth road;
- r_pitch: r of the camera's pitch rate against the IMU's gyro (pitch axis), 0.5-8 Hz at
  zero lag: how much of a_z's loss is the rotation estimate itself;
- speed_err_pct: the median over pairs of |camera speed / true speed - 1| (%), the speed
  read from the forward step (what the rear-axle rule, the 100 m rough pieces and the GPS
  height use), the truth's odometry at the pair times (pairs under 1 m/s true left out);
- unusable_share: the share of frame pairs features.quality calls unusable;
  usable_drive = unusable_share < 0.2.

``--still`` datasets are flat roads (``pipeline generate --config bench/still_scenario.toml``:
no rough segments, no defects, ``smooth_scale = 0``), where the camera-mount IMU reads
nearly nothing (0.0003 m/s^2, median over drives) and every m/s^2 of the camera's 0.5-8 Hz a_z is the
estimator's own: the issue's noise floor on a still stretch, free of the road's motion that
the class-A figure above includes. They are summarised apart ("still", per dataset and variant:
the median camera std over its drives and the share of drives at 0.15 m/s^2 or less, sliced
by surface, traffic and fps), kept out of the r summary (r means nothing there) and out of
the stage real-time factor, and plotted in a third panel: each drive's floor by surface, one
marker per still dataset, against the 0.15 m/s^2 target.

Stage real-time factor: simulated s per wall s of one drive's decode + flow + fit in one
worker (cached drives keep the time of the run that computed them).

Prints a summary per variant and slice tables (median r and camera noise floor per
variant); writes bench/results/fidelity.json and bench/results/fidelity.png: left, each
held-out drive's r grouped by dataset, one colour per variant, bars at the medians;
right, each drive's camera noise floor against the IMU's (m/s^2, log axes): points on the
diagonal mean the camera adds nothing on smooth road, points above it are estimator noise.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import re
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from features.extract import DEFAULT_METHOD, METHODS, video_motion, working_intrinsics  # noqa: E402
from features.fidelity import fidelity  # noqa: E402
from features.motion import Calibration, MotionConfig, acceleration  # noqa: E402
from features.quality import QualityConfig, mask_unusable  # noqa: E402
from features.signal import bandpass, bridged_bandpass  # noqa: E402
from features.video import VideoError  # noqa: E402
from features.wheelbase import NOMINAL_WHEELBASE_M  # noqa: E402
from pipeline import layout  # noqa: E402
from pipeline.config import ConfigError  # noqa: E402
from pipeline.dataset import Dataset  # noqa: E402
from pipeline.executor import Executor, run_tasks  # noqa: E402
from pipeline.features import (  # noqa: E402
    FIDELITY_BAND,
    FeaturesConfig,
    calibrate,
    imu_target,
    motion_identity,
    read_imu,
)
from pipeline.io import InputError, atomic_write_text, parquet_metadata, read_parquet, save_png, write_parquet  # noqa: E402

VARIANTS = {
    "baseline (v4)": {"predict": False, "mask_persistent": False, "smoother": False, "heave_prior_mps": 0.0,
                      "min_point_texture": 0.0, "photo_check_s": 0.0},
    "no heave prior": {"heave_prior_mps": 0.0},
    "heave prior 0.3 m/s": {"heave_prior_mps": 0.3},
    "no texture gate": {"min_point_texture": 0.0},
    "no photometric check (13)": {"photo_check_s": 0.0, "warp_zoom": 0.0},
    "no warp (14)": {"warp_zoom": 0.0},
    "warp above 3% zoom": {"warp_zoom": 0.03},
    "no far field (15)": {"far_field": False, "matched_corr": False},
    "far field by DIS, point-for-point correlation (f9049861)": {"far_flow": "road", "matched_corr": False},
    "far field by DIS": {"far_flow": "road"},
    "point-for-point match correlation": {"matched_corr": False},
    "photometric step not the next first guess": {"photo_guides": False},
    "flow along an edge weighed down": {"aperture_weights": True},
    "current": {},
    "wheelbase term 2.75 m": {"wheelbase_m": NOMINAL_WHEELBASE_M},
}
#: The VARIANTS key that is the calibration's, not MotionConfig's.
CALIBRATION_KEY = "wheelbase_m"
METHOD = METHODS[DEFAULT_METHOD]
CACHE = ROOT / "runs/bench_fidelity"
MIN_TRAIN = 3  # train drives kept under --drives, for the calibration
EVENT_PAD_S, END_S, MIN_QUIET_S = 1.5, 1.0, 2.0
MAX_UNUSABLE = 0.2
MIN_TRUE_SPEED_MPS = 1.0  # pairs slower than this (true) are left out of the speed error
FACTORS = ["split", "vehicle", "fps", "width", "height", "surface", "traffic", "crf", "codec", "overlay", "dusk",
           "lens", "noise_sigma", "speed_mps", "duration_s"]
SLICES = ["dataset", "surface", "traffic", "overlay", "crf_bin", "fps", "size", "dusk", "lens"]
STILL_SLICES = ["surface", "traffic", "fps"]
STILL_TARGET = 0.15  # m/s^2: the estimator issue's noise floor target on a still stretch


def slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")


def dataset_name(path: Path) -> str:
    """A dataset's name: its folder's, or its parent's when the folder is called data."""
    path = Path(path).resolve()
    return path.parent.name if path.name == "data" else path.name


def find_datasets(folder: Path) -> list[Path]:
    """Every dataset directly under ``folder``, or in a ``data`` folder of each subfolder."""
    return [d for sub in sorted(Path(folder).glob("*")) for d in (sub, sub / "data") if layout.INFO.at(d).is_file()]


def pick_drives(drives: pd.DataFrame, n: int | None, min_train: int = 0) -> pd.DataFrame:
    """The first ``n`` drives (all if None), topped up with the first ``min_train`` train drives."""
    if n is None:
        return drives
    head = drives.head(n)
    extra = drives[(drives.split == "train") & ~drives.drive_id.isin(head.drive_id)]
    extra = extra.head(max(0, min_train - int((head.split == "train").sum())))
    return pd.concat([head, extra]).sort_index()


def motion_task(video: str, cfg: MotionConfig, k, mount, video_sha256: str, out: str) -> tuple[str, float]:
    """One drive's motion, timed (wall s) and written with the identity of the code that ran
    it (this worker's MOTION_MODEL_VERSION, should the model change during a run)."""
    t0 = time.perf_counter()
    motion, _, _ = video_motion(Path(video), METHOD, intrinsics=k, mount=mount, cfg=cfg)
    wall = time.perf_counter() - t0
    identity = motion_identity(METHOD, cfg, video_sha256)
    write_parquet(motion, Path(out), layout.MOTION.schema, {"identity": identity, "wall_s": repr(wall)})
    return out, wall


def cached_motion(ds: Dataset, drives: pd.DataFrame, cfg: MotionConfig, folder: Path,
                  executor: Executor) -> tuple[dict[str, tuple[pd.DataFrame, float]], int]:
    """drive id -> (motion, wall s of its computation), computing only what the cache lacks
    (how many: the second value)."""
    todo = []
    for d in drives.itertuples():
        out = folder / f"{d.drive_id}.parquet"
        if parquet_metadata(out).get("identity") != motion_identity(METHOD, cfg, d.video_sha256):
            ds.check_video(d.drive_id)
            todo.append((str(ds.video_path(d.drive_id)), cfg, ds.intrinsics(d.drive_id), ds.mount(d.drive_id),
                         d.video_sha256, str(out)))
    folder.mkdir(parents=True, exist_ok=True)
    run_tasks(motion_task, todo, executor, folder,
              on_done=lambda r: print(f"  {Path(r[0]).stem} {r[1]:.1f} s", flush=True))
    return {d: (read_parquet(folder / f"{d}.parquet", layout.MOTION.schema),
                float(parquet_metadata(folder / f"{d}.parquet")["wall_s"])) for d in drives.drive_id}, len(todo)


def quiet_mask(t: np.ndarray, segments: pd.DataFrame, truth: pd.DataFrame, events: pd.DataFrame) -> np.ndarray:
    """Bool per time t (s): on a smooth ISO class A segment, EVENT_PAD_S clear of every event
    and END_S clear of the drive's ends. Positions (m) become times through the odometry."""
    keep = np.zeros(t.shape, bool)
    for s in segments[(segments.iso_class == "A") & (segments.label == "smooth")].itertuples():
        t0, t1 = np.interp([s.x_start, s.x_end], truth.x.to_numpy(), truth.t.to_numpy())
        keep |= (t >= t0) & (t <= t1)
    times = events[["t_front", "t_rear", "t_front_end", "t_rear_end"]].to_numpy(float)
    for row in times[np.isfinite(times).any(axis=1)]:
        keep &= (t < np.nanmin(row) - EVENT_PAD_S) | (t > np.nanmax(row) + EVENT_PAD_S)
    return keep & (t >= truth.t.iloc[0] + END_S) & (t <= truth.t.iloc[-1] - END_S)


def noise_floor(t: np.ndarray, a_z: np.ndarray, fps: float, imu: pd.DataFrame,
                keep: np.ndarray) -> tuple[float, float, float]:
    """Std (m/s^2) of the band-passed camera a_z, of the IMU cam_acc_z (at the camera's
    times) and of their difference (the camera's error), over ``keep``."""
    if keep.sum() < MIN_QUIET_S * fps or not np.isfinite(a_z).any():
        return np.nan, np.nan, np.nan
    cam = bridged_bandpass(t, a_z, fps, *FIDELITY_BAND)
    ref = imu_target(imu, t, fps, FIDELITY_BAND)
    return float(np.std(cam[keep])), float(np.std(ref[keep])), float(np.std(cam[keep] - ref[keep]))


def drive_figures(ds: Dataset, d, motion: pd.DataFrame, cal: Calibration, cfg: MotionConfig) -> dict:
    """The figures of one evaluated drive (see the module docstring)."""
    did, fps = d.drive_id, float(d.fps)
    imu = read_imu(ds.root, did)
    acc = acceleration(motion, fps, ds.mount(did), cal, fy=working_intrinsics(ds.intrinsics(did), cfg).fy)
    t, a = acc.t.to_numpy(), acc.a_z.to_numpy()
    try:
        f = fidelity(t, a, fps, imu.t.to_numpy(), imu.cam_acc_z.to_numpy(), FIDELITY_BAND)
    except ValueError:  # too few finite camera samples
        f = {"r": np.nan, "lag_s": np.nan, "amplitude_err_pct": np.nan}
    truth = layout.TRUTH.read(ds.root, columns=["t", "x", "speed"], drive_id=did)
    keep = quiet_mask(t, layout.SEGMENTS.read(ds.root, drive_id=did), truth, ds.events(did))
    nf_cam, nf_imu, nf_err = noise_floor(t, a, fps, imu, keep)
    unusable = float(np.mean(~mask_unusable(acc, motion, QualityConfig()).usable.to_numpy()))
    pitch_rate = acc.pitch_rate.to_numpy()
    gyro = np.interp(t, imu.t.to_numpy(), imu.gyro_y.to_numpy())
    r_pitch = float(np.corrcoef(bridged_bandpass(t, pitch_rate, fps, *FIDELITY_BAND),
                                bandpass(gyro, fps, *FIDELITY_BAND))[0, 1]) \
        if np.isfinite(pitch_rate).sum() > 8 else np.nan
    true_speed = np.interp(t, truth.t.to_numpy(), truth.speed.to_numpy())
    moving = true_speed >= MIN_TRUE_SPEED_MPS
    speed_err = float(np.nanmedian(np.abs(acc.speed.to_numpy()[moving] / true_speed[moving] - 1))) * 100 \
        if moving.any() else np.nan
    return {"r": f["r"], "lag_s": f["lag_s"], "amp_err_pct": f["amplitude_err_pct"], "quiet_s": keep.sum() / fps,
            "nf_cam": nf_cam, "nf_imu": nf_imu, "nf_err": nf_err, "nf_ratio": nf_cam / nf_imu if nf_imu > 0 else np.nan,
            "r_pitch": r_pitch, "speed_err_pct": speed_err,
            "unusable_share": unusable, "usable_drive": unusable < MAX_UNUSABLE}


def motion_overrides(name: str) -> dict:
    return {k: v for k, v in VARIANTS[name].items() if k != CALIBRATION_KEY}


def run_variant(name: str, cfg: MotionConfig, train: tuple[str, Dataset, pd.DataFrame],
                held_out: list[tuple[str, Dataset, pd.DataFrame]], executor: Executor,
                still_names: frozenset[str] = frozenset()) -> tuple[list[dict], dict]:
    """Per-drive rows of one variant, and its calibration and stage real-time factors (those
    over the train and held-out drives, the still datasets' ``still_names`` left out)."""
    motions, timing, computed = {}, [], 0
    cache = next(n for n in VARIANTS if motion_overrides(n) == motion_overrides(name))
    for dname, ds, drives in [train, *held_out]:
        print(f"{name}: motion of {len(drives)} drives of {dname}", flush=True)
        motions[dname], n = cached_motion(ds, drives, cfg, CACHE / slug(cache) / dname, executor)
        computed += n
        if dname not in still_names:
            timing += [(d.duration_s, motions[dname][d.drive_id][1], f"{d.width}x{d.height}")
                       for d in drives.itertuples()]
    tname, tds, tdrives = train
    fit_on = tdrives[tdrives.split == "train"]
    cal = calibrate({d.drive_id: (motions[tname][d.drive_id][0], read_imu(tds.root, d.drive_id), float(d.fps),
                                  tds.mount(d.drive_id)) for d in fit_on.itertuples()},
                    VARIANTS[name].get(CALIBRATION_KEY, FeaturesConfig().wheelbase_m))
    rows = []
    for dname, ds, drives in [(tname, tds, tdrives[tdrives.split != "train"]), *held_out]:
        for d in drives.itertuples():
            motion, wall = motions[dname][d.drive_id]
            rows.append({"variant": name, "dataset": dname, "drive_id": d.drive_id,
                         **{k: getattr(d, k) for k in FACTORS if hasattr(d, k)}, "motion_wall_s": wall,
                         "rtf": d.duration_s / wall, **drive_figures(ds, d, motion, cal, cfg)})
    sim, wall, size = (np.array(x) for x in zip(*timing, strict=True))
    rtf = {"overall": sim.sum() / wall.sum(), "320x240": sim[size == "320x240"].sum() / wall[size == "320x240"].sum()
           if (size == "320x240").any() else None, "n_drives": len(sim), "wall_s": wall.sum(),
           "n_computed_this_run": computed}
    return rows, {"calibration": cal.to_dict(), "rtf": rtf}


def crf_bin(crf: float) -> str:
    return "<=23" if crf <= 23 else "24-29" if crf <= 29 else ">=30"


def with_slices(df: pd.DataFrame) -> pd.DataFrame:
    return df.assign(crf_bin=df.crf.map(crf_bin), size=df.width.astype(str) + "x" + df.height.astype(str),
                     fps=df.fps.map(lambda f: f"{f:g}"))


def slice_table(df: pd.DataFrame, by: str) -> list[dict]:
    """Per value of ``by``: drives, and per variant the median r and camera noise floor; the IMU's."""
    med = df.groupby([by, "variant"], sort=True)[["r", "nf_cam", "nf_imu"]].median()
    n = df.groupby(by).drive_id.size() // df.variant.nunique()
    return [{"slice": by, "value": str(v), "n": int(n[v]),
             "r": {var: med.loc[(v, var), "r"] for var in df.variant.unique()},
             "nf_cam": {var: med.loc[(v, var), "nf_cam"] for var in df.variant.unique()},
             "nf_imu": float(med.loc[v].nf_imu.median())} for v in n.index]


def summary(df: pd.DataFrame) -> dict:
    use = df[df.usable_drive]
    return {"n": len(df), "r_median": df.r.median(), "r_mean": df.r.mean(), "share_r_ge_0.9": (df.r >= 0.9).mean(),
            "r_median_usable_drives": use.r.median(), "n_usable_drives": len(use),
            "amp_err_pct_median": df.amp_err_pct.median(), "nf_cam_median": df.nf_cam.median(),
            "nf_imu_median": df.nf_imu.median(), "nf_err_median": df.nf_err.median(),
            "nf_ratio_median": df.nf_ratio.median(), "r_pitch_median": df.r_pitch.median(),
            "speed_err_pct_median": df.speed_err_pct.median(),
            "share_speed_within_10pct": (df.speed_err_pct <= 10).mean(),
            "unusable_share_median": df.unusable_share.median()}


def check_still(path: Path, ds: Dataset) -> None:
    """An InputError unless ``ds`` was generated as a flat road without defects."""
    road = ds.info.config.get("road", {})
    flat = (road.get("smooth_scale") == 0 and road.get("rough_fraction") == 0
            and not any(road.get("defect_mix", {"?": 1}).values()))
    if not flat:
        raise InputError(f"--still {path}: not a flat road (its [road] needs smooth_scale = 0, rough_fraction = 0 "
                         "and no defects); make one with `pipeline generate --config bench/still_scenario.toml`")


def still_summary(df: pd.DataFrame) -> dict:
    """Per still dataset and variant, over its drives with a noise floor (``n``; ``n_without``
    those without one: under MIN_QUIET_S of quiet samples, or no finite camera a_z): the camera's noise floor
    (m/s^2) and the IMU's, overall and per slice."""
    out = {}
    for (name, v), every in df.groupby(["dataset", "variant"], sort=False):
        sub = every[np.isfinite(every.nf_cam.to_numpy(float))]
        out.setdefault(name, {})[v] = {
            "n": len(sub), "n_without": len(every) - len(sub),
            "nf_cam_median": sub.nf_cam.median(), "nf_cam_mean": sub.nf_cam.mean(),
            "nf_cam_p90": sub.nf_cam.quantile(0.9), f"share_le_{STILL_TARGET}": (sub.nf_cam <= STILL_TARGET).mean(),
            "nf_imu_median": sub.nf_imu.median(),
            "by": {by: {str(k): {"n": len(g), "nf_cam_median": g.nf_cam.median()} for k, g in sub.groupby(by)}
                   for by in STILL_SLICES}}
    return out


def print_still(still: dict) -> None:
    for name, variants in still.items():
        for v, s in variants.items():
            without = f" ({s['n_without']} more without one)" if s["n_without"] else ""
            print(f"\n[{v}] still road {name}, {s['n']} drives{without}: camera a_z std median "
                  f"{s['nf_cam_median']:.3f} m/s^2 "
                  f"(mean {s['nf_cam_mean']:.3f}, p90 {s['nf_cam_p90']:.3f}; {s[f'share_le_{STILL_TARGET}']:.0%} of "
                  f"drives at {STILL_TARGET} or less) against the IMU's {s['nf_imu_median']:.4f}")
            for by, rows in s["by"].items():
                print(f"  {by:>8}: " + ", ".join(f"{k} {r['nf_cam_median']:.3f} ({r['n']})" for k, r in rows.items()))


def print_report(summaries: dict, extra: dict, slices: list[dict], variants: list[str]) -> None:
    for v, s in summaries.items():
        rtf = extra[v]["rtf"]
        r320 = "-" if rtf["320x240"] is None else f"{rtf['320x240']:.2f}x"
        print(f"\n[{v}] {s['n']} held-out drives: r median {s['r_median']:.3f}, mean {s['r_mean']:.3f}, "
              f"r>=0.9 {s['share_r_ge_0.9']:.0%}; usable drives {s['n_usable_drives']} r median "
              f"{s['r_median_usable_drives']:.3f}; amplitude err median {s['amp_err_pct_median']:+.0f}%\n"
              f"  noise floor (smooth class A) camera {s['nf_cam_median']:.4f} vs IMU {s['nf_imu_median']:.4f} m/s^2, "
              f"error std(camera - IMU) {s['nf_err_median']:.4f} "
              f"(ratio median {s['nf_ratio_median']:.2f}); pitch rate r vs gyro median {s['r_pitch_median']:.3f}; "
              f"speed error median {s['speed_err_pct_median']:.1f}% "
              f"(within 10% on {s['share_speed_within_10pct']:.0%} of drives); "
              f"unusable pairs median {s['unusable_share_median']:.1%}; "
              f"stage RTF {rtf['overall']:.2f}x overall, {r320} at 320x240 ({rtf['n_drives']} drives, "
              f"{rtf['wall_s']:.0f} s wall; {rtf['n_computed_this_run']} computed this run)")
    head = "".join(f" | {v[:14]:>14} r  nf cam" for v in variants)
    for by in SLICES:
        print(f"\n{by:>16} {'n':>3}{head} | nf IMU")
        for row in (r for r in slices if r["slice"] == by):
            cells = "".join(f" | {row['r'][v]:16.3f} {row['nf_cam'][v]:7.4f}" for v in variants)
            print(f"{row['value'][:16]:>16} {row['n']:3d}{cells} | {row['nf_imu']:.4f}")


def plot(png: Path, everything: pd.DataFrame, variants: list[str], datasets: list[str],
         still_names: set[str] = frozenset()) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import ticker

    still = everything[everything.dataset.isin(still_names)]
    df = everything[~everything.dataset.isin(still_names)]
    panels = 3 if len(still) else 2
    fig, axes = plt.subplots(1, panels, figsize=(15 + 5 * (panels - 2), 5.5),
                             gridspec_kw={"width_ratios": [2, 1, 1][:panels]})
    ax1, ax2 = axes[:2]
    width = 0.8 / len(variants)
    rng = np.random.default_rng(0)
    for j, v in enumerate(variants):
        colour = f"C{j}"
        for i, name in enumerate(datasets):
            r = df[(df.variant == v) & (df.dataset == name)].r.to_numpy()
            x = i - 0.4 + width * (j + 0.5)
            ax1.scatter(x + rng.uniform(-1, 1, r.size) * min(0.1, width / 4), r, s=14, color=colour,
                        label=v if i == 0 else None)
            half = min(0.15, width / 3)
            ax1.hlines(np.nanmedian(r) if r.size else np.nan, x - half, x + half, color=colour, lw=2)
        sub = df[df.variant == v]
        ax2.scatter(sub.nf_imu, sub.nf_cam, s=14, color=colour, label=v)
    ax1.axhline(0.9, color="grey", ls=":", lw=1, label="r = 0.9")
    ax1.set_xticks(range(len(datasets)), [f"{d}\n(val+test)" if i == 0 else d for i, d in enumerate(datasets)],
                  rotation=30, ha="right", fontsize=8)
    ax1.set(ylabel="Pearson r (camera a_z vs camera-mount IMU)", ylim=(min(0.0, np.nanmin(df.r) - 0.05), 1.0),
            title="Per held-out drive: fidelity, 0.5-8 Hz (bars: medians)")
    ax1.legend(fontsize=8, loc="best")
    lim = [np.nanmin(df[["nf_imu", "nf_cam"]].to_numpy()) * 0.8, np.nanmax(df[["nf_imu", "nf_cam"]].to_numpy()) * 1.2]
    ax2.plot(lim, lim, "k--", lw=1, label="camera = IMU")
    ax2.set(xscale="log", yscale="log", xlabel="IMU std on smooth class-A road (m/s²)",
            ylabel="camera a_z std on the same samples (m/s²)", title="Noise floor, 0.5-8 Hz, per drive")
    for axis in (ax2.xaxis, ax2.yaxis):
        axis.set_major_locator(ticker.LogLocator(subs=(1.0, 2.0, 5.0), numticks=12))
        axis.set_major_formatter(ticker.FormatStrFormatter("%g"))
        axis.set_minor_formatter(ticker.NullFormatter())
    ax2.legend(fontsize=8)
    if len(still):
        ax3 = axes[2]
        surfaces = sorted(still.surface.unique())
        groups = [(v, name) for v in variants for name in sorted(still_names)]
        step = 0.8 / len(groups)
        for j, (v, name) in enumerate(groups):
            for i, surface in enumerate(surfaces):
                nf = still[(still.variant == v) & (still.dataset == name) & (still.surface == surface)].nf_cam
                x = i - 0.4 + step * (j + 0.5)
                ax3.scatter(x + rng.uniform(-1, 1, nf.size) * step / 4, nf, s=14, color=f"C{variants.index(v)}",
                            marker="os^Dv"[sorted(still_names).index(name) % 5],
                            label=(f"{v}: {name}" if len(variants) > 1 else name) if i == 0 else None)
        ax3.axhline(STILL_TARGET, color="grey", ls=":", lw=1, label=f"target {STILL_TARGET} m/s²")
        ax3.set_xticks(range(len(surfaces)), surfaces, rotation=30, ha="right", fontsize=8)
        ax3.set(yscale="log", ylabel="camera a_z std, 0.5-8 Hz (m/s²)",
                title="Still road (true a_z 0): noise floor per drive")
        ax3.yaxis.set_major_formatter(ticker.FormatStrFormatter("%g"))
        ax3.legend(fontsize=8)
    fig.tight_layout()
    save_png(fig, png)
    plt.close(fig)


def json_safe(x):
    """``x`` with numpy scalars as Python ones and NaN as None (strict JSON)."""
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    x = x.item() if isinstance(x, np.generic) else x
    return None if isinstance(x, float) and not np.isfinite(x) else x


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--train", type=Path, default=ROOT / "runs/demo/data", help="dataset whose train drives calibrate")
    p.add_argument("--held-out", type=Path, nargs="*",
                   help="datasets evaluated in full (default: runs/shift/*; none if given without a folder)")
    p.add_argument("--still", type=Path, nargs="*", default=[],
                   help="flat-road datasets (bench/still_scenario.toml): the noise floor where the truth is zero")
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), help=f"subset of: {', '.join(VARIANTS)}")
    p.add_argument("--drives", type=int, help="first N drives of each dataset (default all)")
    p.add_argument("--workers", type=int, default=2, help="motion processes (default 2)")
    p.add_argument("--out", type=Path, default=ROOT / "bench/results/fidelity.json")
    args = p.parse_args(argv)
    unknown = [v for v in args.variants if v not in VARIANTS]
    if unknown:
        raise ConfigError(f"--variants: unknown {', '.join(map(repr, unknown))}; allowed: {', '.join(VARIANTS)}")
    if args.drives is not None and args.drives < 1 or args.workers < 1:
        raise ConfigError("--drives and --workers: must be at least 1")
    try:
        cfgs = {v: dataclasses.replace(MotionConfig(), **motion_overrides(v)) for v in args.variants}
    except TypeError as exc:
        raise ConfigError(f"VARIANTS: {exc}") from None
    held_paths = args.held_out if args.held_out is not None else find_datasets(ROOT / "runs/shift")
    tds = Dataset.open(args.train)
    train = (dataset_name(args.train), tds, pick_drives(tds.drives, args.drives, MIN_TRAIN))
    if not (train[2].split == "train").any() or (train[2].split == "train").all():
        raise InputError(f"--train {args.train}: needs train and val/test drives")
    stills = [(h, Dataset.open(h)) for h in args.still]
    for h, ds in stills:
        check_still(h, ds)
    held_paths = [*held_paths, *args.still]
    held = [(dataset_name(h), ds, pick_drives(ds.drives, args.drives)) for h in held_paths for ds in [Dataset.open(h)]]
    still_names = {dataset_name(h) for h in args.still}
    names = [train[0]] + [h[0] for h in held]
    if len(set(names)) != len(names):
        raise InputError(f"--held-out: dataset names {names} repeat; each needs its own folder name")
    executor = Executor(workers=args.workers)
    t0 = time.perf_counter()
    rows, extra = [], {}
    for v, cfg in cfgs.items():
        r, extra[v] = run_variant(v, cfg, train, held, executor, frozenset(still_names))
        rows += r
    everything = with_slices(pd.DataFrame(rows))
    is_still = everything.dataset.isin(still_names)
    df = everything[~is_still]
    summaries = {v: summary(df[df.variant == v]) for v in cfgs}
    slices = [row for by in SLICES for row in slice_table(df, by)]
    print_report(summaries, extra, slices, list(cfgs))
    still = still_summary(everything[is_still]) if is_still.any() else {}
    print_still(still)
    meta = {"date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"), "cpu_count": os.cpu_count(),
            "command": shlex.join(["python", "bench/bench_fidelity.py", *sys.argv[1:]]),
            "method": dataclasses.asdict(METHOD),
            "train": {"name": train[0], "path": str(args.train), "drives": len(train[2])},
            "held_out": {h[0]: {"path": str(p), "drives": len(h[2])} for h, p in zip(held, held_paths, strict=True)},
            "still": sorted(still_names),
            "variants": {v: {"overrides": VARIANTS[v], "motion": dataclasses.asdict(c)} for v, c in cfgs.items()},
            "band_hz": list(FIDELITY_BAND), "wall_s": time.perf_counter() - t0}
    result = {"meta": meta, "summary": summaries, "still": still, "variants": extra, "slices": slices,
              "drives": everything.to_dict(orient="records")}
    atomic_write_text(args.out, json.dumps(json_safe(result), indent=1))
    plot(args.out.with_suffix(".png"), everything, list(cfgs), [n for n in names if n not in still_names],
         still_names)
    print(f"\nwrote {args.out} and {args.out.with_suffix('.png')} ({meta['wall_s']:.0f} s)")


if __name__ == "__main__":
    try:
        main()
    except (InputError, ConfigError, VideoError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
