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
flow can read it back. Prints a table per QP band and writes bench/results/codec_qp.json and .png.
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
from features.video import gray_frames  # noqa: E402
from pipeline import layout  # noqa: E402
from pipeline.dataset import Dataset  # noqa: E402
from pipeline.evaluate import cell  # noqa: E402
from pipeline.io import InputError, save_png, write_records_json  # noqa: E402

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


def measure_drive(folder: str, did: str) -> dict:
    """One drive's figures (runs in a worker)."""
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
    return {"dataset": folder.name, "drive_id": did, "crf": int(meta.get("crf", 0)), "codec": codec["codec"],
            "qp": float("nan") if codec["qp_median"] is None else codec["qp_median"],
            "warned": codec["warning"] is not None,
            "r": fit["r"], "amplitude_err_pct": fit["amplitude_err_pct"], "frame_gain": gain, "frame_r": r}


def summarise(rows: pd.DataFrame) -> pd.DataFrame:
    """Per QP band: drives, and the medians of the estimator's and the frames' figures."""
    rows = rows.assign(qp_band=pd.cut(rows.qp, QP_BANDS, right=False).astype(str))
    figures = {"n": ("drive_id", "size"), "r": ("r", "median"), "amplitude_err_pct": ("amplitude_err_pct", "median"),
               "frame_gain": ("frame_gain", "median"), "frame_r": ("frame_r", "median"), "warned": ("warned", "mean")}
    return rows.groupby("qp_band", observed=True, sort=False).agg(**figures).reset_index().sort_values(
        "qp_band", key=lambda s: s.str.extract(r"\[(\d+)", expand=False).astype(float)).reset_index(drop=True)


def print_table(summary: pd.DataFrame) -> None:
    print(f"{'H.264 QP':>10} {'drives':>6} {'a_z r':>6} {'amplitude':>9} {'frames gain':>11} {'frames r':>8} "
          f"{'warned':>6}")
    for s in summary.itertuples():
        print(f"{s.qp_band:>10} {int(s.n):6d} {cell(s.r, '6.2f')} {cell(s.amplitude_err_pct, '+8.0f')}% "
              f"{cell(s.frame_gain, '11.2f')} {cell(s.frame_r, '8.2f')} {cell(s.warned, '6.0%')}")


def plot(rows: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.6))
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
    fig.tight_layout()
    save_png(fig, path, dpi=110)
    plt.close(fig)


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
            jobs += [(str(folder), d) for d in ids]
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    with ProcessPoolExecutor(args.workers) as ex:
        done = tqdm(ex.map(measure_drive, *zip(*jobs, strict=True)), total=len(jobs), unit="drive", desc="codec qp")
        rows = pd.DataFrame(list(done))
    summary = summarise(rows)
    print_table(summary)
    write_records_json(args.out, {"folders": [str(f) for f in args.folders], "qp_limit": H264_QP_LIMIT},
                       summary=summary, drives=rows)
    plot(rows, args.out.with_suffix(".png"))
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
