"""Benchmark: does the quantizer a video was coded with tell when the codec took out the camera's
motion, and is the motion then gone from the decoded frames themselves?

    python bench/bench_codec_qp.py runs/shift5/*   [--workers 2] [--out bench/results/codec_qp.json]

Each argument is a folder holding a generated dataset in ``data/`` and its ``pipeline evaluate``
results in ``eval/`` (as ``bench/bench_shift.py --root`` leaves them). Per drive:

- ``qp``: the median over the frames of their H.264 QP, each the mean over the frame's blocks
  (``features.codec.frame_quantizers``, read from the decoder, no flow), and ``warned``:
  whether ``pipeline score`` warns about the video (both from ``Quantizers.record``, as score
  records them);
- ``r`` and ``amplitude_err_pct``: the scored a_z against the camera-mount IMU in 0.5-8 Hz
  (``features.fidelity``);
- ``frame_gain`` and ``frame_r``: flow-free, how the decoded frames' far field follows the true
  pitch. The rows from FAR_ABOVE x height above the horizon to FAR_BELOW x height below it are
  phase-correlated frame to frame (``cv2.phaseCorrelate``, Hann window); their summed vertical
  shift, band-passed to 0.5-8 Hz, is regressed on the shift the true pitch makes, -fy x pitch
  (pitch > 0 is nose down, which moves the scene up the image). A faithful video gives gain 1,
  r 1; distant scenery moves by pitch alone, so heave does not enter. The camera's roll and
  the scene's own motion (traffic, roadside parallax) keep r under 1 on any video.

A drive whose frames follow the pitch at a fraction of its size lost the motion in the codec: no
flow can read it back.

Per scored step (20 Hz) the camera could read (not ``unknown``), split by whether score marked
it ``codec_limited`` (the running median QP there is at or above the limit):
``bad_read_smooth``, the share of the steps truly rough or a defect (a defect's class within
features.steps.FRONT_HALF_S of its front-axle time) that the model read smooth;
``defect_recall``, the share of the true bumps and potholes whose front-axle step is marked
so that evaluate matched (any class, as pipeline.judge matches); and ``read_smooth``, the
share read smooth. If a smooth reading there were a measurement, the first two would match
the unmarked steps'.

Prints a table per QP band and one per marking, and writes bench/results/codec_qp.json and .png.
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from features.codec import H264_QP_LIMIT, MIN_OVER_SHARE, frame_quantizers  # noqa: E402
from features.fidelity import fidelity  # noqa: E402
from features.signal import bandpass  # noqa: E402
from features.steps import STEP_HZ  # noqa: E402
from features.video import gray_frames  # noqa: E402
from models.metrics import match_events  # noqa: E402
from pipeline import layout  # noqa: E402
from pipeline.dataset import Dataset  # noqa: E402
from pipeline.evaluate import cell, drive_table  # noqa: E402
from pipeline.io import InputError, save_png, write_records_json  # noqa: E402
from pipeline.judge import EVENT_TOLERANCE_S  # noqa: E402
from pipeline.sequences import true_defects  # noqa: E402

FAR_ABOVE, FAR_BELOW = 0.25, 0.03  # far-field rows around the horizon, as shares of the height
BAND_HZ = (0.5, 8.0)
TRIM_S = 1.0  # dropped at each end of the band-passed traces (filter edges)
QP_BANDS = (0, 30, 36, int(H264_QP_LIMIT), int(H264_QP_LIMIT) + 4, 52)  # H.264 QP bands of the table, left-closed


def far_field_rows(meta: pd.Series) -> slice:
    """Image rows (px) of the far field: around the horizon of a camera tilted by
    ``cam_tilt_deg`` (down positive) with intrinsics fy, cy and height, as the drive manifest
    gives them."""
    horizon = meta["cy"] - meta["fy"] * np.tan(np.radians(meta["cam_tilt_deg"]))
    h = meta["height"]
    top = int(np.clip(horizon - FAR_ABOVE * h, 0, h - 16))
    return slice(top, int(np.clip(horizon + FAR_BELOW * h, top + 16, h)))


def frame_follow(video: Path, rows: slice, pitch: np.ndarray, fy: float, fps: float) -> tuple[float, float]:
    """(gain, r) of the far field's summed vertical shift (px) regressed on -fy x pitch (rad,
    one per frame), both band-passed to BAND_HZ."""
    shifts, prev, window = [0.0], None, None
    for frame in gray_frames(video):
        band = frame[rows].astype(np.float32)
        if prev is not None:
            if window is None:
                window = cv2.createHanningWindow(band.shape[::-1], cv2.CV_32F)
            shifts.append(cv2.phaseCorrelate(prev, band, window)[0][1])
        prev = band
    n = min(len(shifts), len(pitch))
    y = bandpass(np.cumsum(shifts[:n]), fps, *BAND_HZ)
    p = bandpass(-fy * np.asarray(pitch[:n], float), fps, *BAND_HZ)
    keep = slice(int(TRIM_S * fps), n - int(TRIM_S * fps))
    y, p = y[keep], p[keep]
    return float(np.dot(y, p) / np.dot(p, p)), float(np.corrcoef(y, p)[0, 1])


def step_counts(ds: Dataset, did: str, eval_dir: Path) -> list[dict]:
    """Per marking (codec_limited True, False) of one scored drive's steps not ``unknown``:
    steps, steps read smooth, steps truly rough or a defect and those of them read smooth;
    and the true defects whose front-axle step (the nearest) has the marking, and those of
    them evaluate matched."""
    judged, reported = drive_table(ds, did, eval_dir)
    truth = true_defects(ds, [did]).reset_index(drop=True)
    reported = reported[reported.label.isin(layout.DEFECTS)].reset_index(drop=True)
    found = np.isin(np.arange(len(truth)), [j for _, j in match_events(reported, truth, EVENT_TOLERANCE_S,
                                                                         class_blind=True)])
    t, marked = judged.t.to_numpy(), judged.codec_limited.to_numpy(bool)
    nearest = np.searchsorted(t, truth.t_front.to_numpy(float) - 0.5 / STEP_HZ)
    at_front = marked[np.clip(nearest, 0, len(t) - 1)]
    read = judged.pred.to_numpy() != layout.UNKNOWN
    smooth = judged.pred.to_numpy() == layout.SMOOTH
    bad = judged.true.isin([layout.ROUGH, *layout.DEFECTS]).to_numpy() & read
    return [{"dataset": eval_dir.parent.name, "drive_id": did, "codec_limited": m,
             "steps": int((read & (marked == m)).sum()),
             "read_smooth": int((smooth & (marked == m)).sum()), "bad": int((bad & (marked == m)).sum()),
             "bad_read_smooth": int((bad & smooth & (marked == m)).sum()),
             "defects": int((at_front == m).sum()),
             "defects_found": int((found & (at_front == m)).sum())}
            for m in (True, False)]


def measure_drive(folder: str, did: str) -> tuple[dict, list[dict]]:
    """One drive's figures and its step_counts (runs in a worker)."""
    folder = Path(folder)
    ds = Dataset.open(folder / "data")
    meta = ds.row(did)
    video = ds.video_path(did)
    truth = layout.TRUTH.read(ds.root, columns=["t", "pitch"], drive_id=did)
    imu = layout.IMU.read(ds.root, columns=["t", "cam_acc_z"], drive_id=did)
    acc = layout.SCORE_ACCEL.read(folder / "eval" / layout.EVAL_DRIVE.format(drive_id=did), columns=["t", "a_z"])
    fps = float(meta["fps"])
    fit = fidelity(acc.t.to_numpy(), acc.a_z.to_numpy(), fps, imu.t.to_numpy(), imu.cam_acc_z.to_numpy(), band=BAND_HZ)
    gain, r = frame_follow(video, far_field_rows(meta), truth.pitch.to_numpy(), float(meta["fy"]), fps)
    codec = frame_quantizers(video, fps).record()  # as score records it
    return ({"dataset": folder.name, "drive_id": did, "crf": int(meta.get("crf", 0)), "codec": codec["codec"],
             "qp": float("nan") if codec["qp_median"] is None else codec["qp_median"],
             "warned": codec["warning"] is not None,
             "r": fit["r"], "amplitude_err_pct": fit["amplitude_err_pct"], "frame_gain": gain, "frame_r": r},
            step_counts(ds, did, folder / "eval"))


def summarise(rows: pd.DataFrame) -> pd.DataFrame:
    """Per QP band: drives, and the medians of the estimator's and the frames' figures."""
    rows = rows.assign(qp_band=pd.cut(rows.qp, QP_BANDS, right=False).astype(str))
    figures = {"n": ("drive_id", "size"), "r": ("r", "median"), "amplitude_err_pct": ("amplitude_err_pct", "median"),
               "frame_gain": ("frame_gain", "median"), "frame_r": ("frame_r", "median"), "warned": ("warned", "mean")}
    return rows.groupby("qp_band", observed=True, sort=False).agg(**figures).reset_index().sort_values(
        "qp_band", key=lambda s: s.str.extract(r"\[(\d+)", expand=False).astype(float)).reset_index(drop=True)


def by_marking(counts: pd.DataFrame) -> pd.DataFrame:
    """Pooled over the drives, per marking: the steps' share, read_smooth, bad_read_smooth and
    defect_recall (see the module docstring), with the counts they come from."""
    g = counts.groupby("codec_limited")[["steps", "read_smooth", "bad", "bad_read_smooth", "defects",
                                         "defects_found"]].sum()
    held = counts[counts.steps > 0]
    drives = (held.dataset + "/" + held.drive_id).groupby(held.codec_limited).nunique()
    g = g.assign(drives=drives.reindex(g.index, fill_value=0),
                 step_share=g.steps / g.steps.sum(), read_smooth_share=g.read_smooth / g.steps,
                 bad_read_smooth_share=g.bad_read_smooth / g.bad.where(g.bad > 0),
                 defect_recall=g.defects_found / g.defects.where(g.defects > 0))
    return g.reset_index().sort_values("codec_limited", ascending=False).reset_index(drop=True)


def print_marking(marking: pd.DataFrame) -> None:
    print(f"\n{'steps':>22} {'drives':>6} {'share':>6} {'read smooth':>11} {'bad road read smooth':>20} "
          f"{'defects':>7} {'found':>6}")
    for m in marking.itertuples():
        name = f"codec-limited (QP ≥ {H264_QP_LIMIT:g})" if m.codec_limited else "not codec-limited"
        print(f"{name:>22} {int(m.drives):6d} {m.step_share:6.1%} {cell(m.read_smooth_share, '11.0%')} "
              f"{cell(m.bad_read_smooth_share, '13.0%')} of {int(m.bad):4d} {int(m.defects):7d} "
              f"{cell(m.defect_recall, '6.0%')}")


def print_table(summary: pd.DataFrame) -> None:
    print(f"{'H.264 QP':>10} {'drives':>6} {'a_z r':>6} {'amplitude':>9} {'frames gain':>11} {'frames r':>8} "
          f"{'warned':>6}")
    for s in summary.itertuples():
        print(f"{s.qp_band:>10} {int(s.n):6d} {cell(s.r, '6.2f')} {cell(s.amplitude_err_pct, '+8.0f')}% "
              f"{cell(s.frame_gain, '11.2f')} {cell(s.frame_r, '8.2f')} {cell(s.warned, '6.0%')}")


def plot(rows: pd.DataFrame, marking: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax_m) = plt.subplots(1, 2, figsize=(12.0, 4.6), gridspec_kw={"width_ratios": [1.5, 1]})
    jitter = np.random.default_rng(0).uniform(-0.25, 0.25, len(rows))
    ax.scatter(rows.qp + jitter, 1 + rows.amplitude_err_pct / 100, s=18, color="tab:blue", alpha=0.7,
               label="camera a_z amplitude / IMU's (0.5-8 Hz)")
    ax.scatter(rows.qp + jitter, rows.frame_gain, s=18, marker="^", color="tab:orange", alpha=0.7,
               label="decoded frames' far-field shift / true pitch's (no flow)")
    ax.axhline(1.0, color="0.5", lw=0.8)
    ax.axvline(H264_QP_LIMIT - 0.5, color="tab:red", ls=":", lw=1,
               label=f"QP {H264_QP_LIMIT:g}: score warns where {MIN_OVER_SHARE:.0%} of a video is at or above it")
    ax.set(title="How much of the camera's motion survives H.264 compression",
           xlabel="H.264 QP of the video (median over frames of the mean over blocks)",
           ylabel="measured / true (1: all of it)", ylim=(0, 2.0))
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)
    plot_marking(ax_m, marking)
    fig.tight_layout()
    save_png(fig, path, dpi=110)
    plt.close(fig)


def plot_marking(ax, marking: pd.DataFrame) -> None:
    """Bars: per marking, the truly bad road read smooth and the defects found."""
    figures = (("bad_read_smooth_share", "rough or defect steps read smooth"), ("defect_recall", "defects found"))
    x = np.arange(len(figures))
    for i, m in enumerate(marking.itertuples()):
        name = f"codec-limited steps (QP ≥ {H264_QP_LIMIT:g})" if m.codec_limited else "other steps"
        values = [getattr(m, f) for f, _ in figures]
        ax.bar(x + (i - 0.5) * 0.38, values, 0.38, color="tab:red" if m.codec_limited else "tab:green",
               label=f"{name}: {m.step_share:.0%} of the steps")
    ax.set_xticks(x, [label for _, label in figures])
    ax.set(title="The model's reading where score marks the codec", ylabel="share", ylim=(0, 1))
    ax.legend(fontsize=7, loc="upper center")
    ax.grid(alpha=0.3, axis="y")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folders", nargs="+", type=Path,
                   help="folders each holding data/ (pipeline generate) and eval/ (pipeline evaluate of it)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=ROOT / "bench/results/codec_qp.json")
    args = p.parse_args()
    jobs = []
    try:
        for folder in args.folders:
            ds = Dataset.open(folder / "data")
            ids = ds.ids()
            missing = [d for d in ids if not layout.SCORE_ACCEL.at(
                folder / "eval" / layout.EVAL_DRIVE.format(drive_id=d)).is_file()]
            if missing:
                raise InputError(f"{folder}: {len(missing)} drives lack scored acceleration in eval/ ({missing[0]} "
                                 f"first); run `pipeline evaluate {folder}/data --split all --out {folder}/eval`")
            for d in ids:  # steps of this schema (codec_limited): an older score lacks them
                try:
                    layout.SCORE_STEPS.read(folder / "eval" / layout.EVAL_DRIVE.format(drive_id=d), columns=["t"])
                except InputError as exc:
                    raise InputError(f"{exc}; rescore with `pipeline evaluate {folder}/data --split all "
                                     f"--out {folder}/eval --force`") from None
            jobs += [(str(folder), d) for d in ids]
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    with ProcessPoolExecutor(args.workers) as ex:
        done = tqdm(ex.map(measure_drive, *zip(*jobs, strict=True)), total=len(jobs), unit="drive", desc="codec qp")
        results = list(done)
    rows = pd.DataFrame([r for r, _ in results])
    marking = by_marking(pd.DataFrame([c for _, counts in results for c in counts]))
    summary = summarise(rows)
    print_table(summary)
    print_marking(marking)
    write_records_json(args.out, {"folders": [str(f) for f in args.folders], "qp_limit": H264_QP_LIMIT},
                       summary=summary, by_marking=marking, drives=rows)
    plot(rows, marking, args.out.with_suffix(".png"))
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
