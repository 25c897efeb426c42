"""Benchmark: when the camera reads a moving car as nearly still on lossy video, is the motion
still in the decoded frames, or did the codec take it out?

    python bench/bench_codec_freeze.py --data runs/fresh/data [--drives N] [--pairs 40] [--workers 2]

For ``--pairs`` frame pairs of each drive, evenly spaced among those whose true speed is at
least MIN_SPEED_MPS, a photometric scan that uses no optical flow. Both frames are blurred
as the quality statistics are (features.quality.smooth). Pixels around the road band's grid
points on the road itself (road_samples: the patches the tracker's own photometric check,
features.road_tracker.PhotoCheck, correlates) are mapped into the second frame through the road
plane's homography for a straight forward step of ratio x the true one (RATIOS), each also
shifted by DY_PX rows (a pitch moves the band almost uniformly), and their gray levels are
correlated with the first frame's. The ratio with the best correlation (over the shifts) is
the speed the decoded frames themselves support. (Correlation, not a gray difference: the
simulated camera's exposure drifts from frame to frame. Roadside pixels are left out: not
on the plane, they favour a still camera.) A pair whose best and worst correlations differ
by less than FLAT_CORR has nothing on the road to match and is left out. Per drive:

- ``photo_ratio``: the median supported ratio (1: the road moves as the car does; 0: the
  band is best explained as standing still);
- ``still_share``: the share of pairs whose supported ratio is under STILL_RATIO;
- ``camera_ratio``: the median over the same pairs of the estimator's speed (the features
  stage's cached accel, so run ``pipeline features`` first) over the true speed.

A drive whose camera ratio is under STILL_RATIO while its photo ratio is not lost motion the
frames hold (the tracker's failure); one whose photo ratio is under it too had the motion
taken out by the codec. Prints a table per H.264 CRF band; writes
bench/results/codec_freeze.json and .png.
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from features import quality  # noqa: E402
from features.extract import DEFAULT_METHOD, video_camera, working_frames  # noqa: E402
from features.motion import MotionConfig, RoadPlane  # noqa: E402
from features.road_tracker import PhotoCheck, RoadBand, speed_hypothesis, through_homography  # noqa: E402
from pipeline import layout  # noqa: E402
from pipeline.dataset import Dataset  # noqa: E402
from pipeline.evaluate import FACTORS, cell  # noqa: E402
from pipeline.io import InputError, save_png, write_records_json  # noqa: E402

RATIOS = np.round(np.arange(0.0, 1.51, 0.1), 2)  # forward step / true forward step, scanned
DY_PX = (-2.0, -1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0)  # rows: vertical shifts tried with each ratio (pitch)
MIN_SPEED_MPS = 3.0  # pairs slower than this (true) are not sampled: a still band is then plausible
FLAT_CORR = 0.002  # a pair whose correlation varies less than this over the scan is featureless
STILL_RATIO = 0.5  # a supported (or read) speed under this share of the truth counts as still
CRF_BANDS = FACTORS["crf"][1]


def road_samples(plane: RoadPlane) -> np.ndarray:
    """(M, 2) px: the pixels the tracker's photometric check correlates (PhotoCheck: a patch
    around each road-band grid point on the road itself), none masked."""
    return PhotoCheck(plane, 0).samples(np.zeros(len(plane.points), bool))


def supported_ratio(prev: np.ndarray, nxt: np.ndarray, plane: RoadPlane, samples: np.ndarray, step_m: float) -> float:
    """The ratio of RATIOS (x the true forward step ``step_m``, m) whose warp, at its best
    shift of DY_PX, correlates the road ``samples`` (road_samples) of the two frames best;
    NaN if no ratio beats another by FLAT_CORR (nothing on the road to match)."""
    prev, nxt = quality.smooth(prev), quality.smooth(nxt)
    before = quality.sample_gray(prev, samples)
    best = np.empty(len(RATIOS))
    for i, ratio in enumerate(RATIOS):
        after = through_homography(plane.homography(speed_hypothesis(ratio * step_m)), samples)
        best[i] = max(quality.correlation(before, quality.sample_gray(nxt, after + np.array([0.0, dy])))
                      for dy in DY_PX)
    if not np.isfinite(best).any() or np.nanmax(best) - np.nanmin(best) < FLAT_CORR:
        return float("nan")
    return float(RATIOS[np.nanargmax(best)])


def sample_pairs(true_speed: np.ndarray, n: int) -> np.ndarray:
    """Indices of at most ``n`` pairs, evenly spaced among those at MIN_SPEED_MPS or faster."""
    fast = np.flatnonzero(true_speed >= MIN_SPEED_MPS)
    if fast.size <= n:
        return fast
    return fast[np.round(np.linspace(0, fast.size - 1, n)).astype(int)]


def measure_drive(data: str, did: str, n_pairs: int) -> dict:
    """One drive's photo_ratio, still_share and camera_ratio (runs in a worker)."""
    ds = Dataset.open(Path(data))
    path = ds.video_path(did)
    cfg = MotionConfig()
    info, cam, pinhole = video_camera(path, ds.intrinsics(did), cfg)
    mount = ds.mount(did)
    road = RoadBand.of(pinhole, mount, cfg)
    plane = RoadPlane(road.points, pinhole, mount)
    samples = road_samples(plane)
    truth = layout.TRUTH.read(ds.root, columns=["t", "speed"], drive_id=did)
    accel = layout.ACCEL.read(ds.root, columns=["t", "speed"], method=DEFAULT_METHOD, drive_id=did)
    t = accel.t.to_numpy(float)
    true = np.interp(t, truth.t.to_numpy(float), truth.speed.to_numpy(float))
    picked = sample_pairs(true, n_pairs)
    first = dict(zip(np.round(t[picked] * info.fps - 0.5).astype(int).tolist(), picked.tolist(), strict=True))
    photo, prev = {}, None  # accel row -> supported ratio
    for i, frame in enumerate(working_frames(path, cam, pinhole)):
        j = first.get(i - 1)
        if prev is not None and j is not None:
            photo[j] = supported_ratio(prev, frame, plane, samples, true[j] / info.fps)
        prev = frame
    ratio = np.array([photo.get(j, np.nan) for j in picked])
    cam_ratio = accel.speed.to_numpy(float)[picked] / true[picked]
    row = ds.row(did)
    judged = np.isfinite(ratio)
    return {"drive_id": did, "crf": float(row.get("crf", np.nan)), "fps": float(row.fps), "pairs": int(judged.sum()),
            "photo_ratio": float(np.median(ratio[judged])) if judged.any() else float("nan"),
            "still_share": float(np.mean(ratio[judged] < STILL_RATIO)) if judged.any() else float("nan"),
            "camera_ratio": float(np.nanmedian(cam_ratio)) if np.isfinite(cam_ratio).any() else float("nan")}


def summarise(rows: pd.DataFrame) -> pd.DataFrame:
    """Per CRF band (and all): drives, median photo and camera ratios, and the shares of drives
    the camera reads as still, split by whether the frames still hold the motion."""
    cam_still = rows.camera_ratio < STILL_RATIO
    photo_still = rows.photo_ratio < STILL_RATIO
    rows = rows.assign(crf_band=pd.cut(rows.crf, CRF_BANDS, right=False).astype(str),
                       camera_still=cam_still, codec_froze=cam_still & photo_still,
                       tracker_lost=cam_still & ~photo_still)
    figures = {"n": ("drive_id", "size"), "photo_ratio": ("photo_ratio", "median"),
               "camera_ratio": ("camera_ratio", "median"), "still_share": ("still_share", "median"),
               **{c: (c, "mean") for c in ("camera_still", "codec_froze", "tracker_lost")}}
    out = rows.groupby("crf_band", observed=True).agg(**figures).reset_index()
    every = rows.assign(crf_band="all").groupby("crf_band").agg(**figures).reset_index()
    return pd.concat([out, every], ignore_index=True)


def print_table(summary: pd.DataFrame) -> None:
    print(f"{'CRF':>10} {'drives':>6} {'photo ratio':>11} {'camera ratio':>12} {'pairs still':>11} "
          f"{'camera still':>12} {'codec froze':>11} {'tracker lost':>12}")
    for r in summary.itertuples():
        print(f"{r.crf_band:>10} {int(r.n):6d} {cell(r.photo_ratio, '11.2f')} {cell(r.camera_ratio, '12.2f')} "
              f"{cell(r.still_share, '11.0%')} {cell(r.camera_still, '12.0%')} {cell(r.codec_froze, '11.0%')} "
              f"{cell(r.tracker_lost, '12.0%')}")


def plot(rows: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    points = ax.scatter(rows.photo_ratio, rows.camera_ratio, c=rows.crf, cmap="viridis", s=22, edgecolor="k", lw=0.3)
    fig.colorbar(points, ax=ax, label="H.264 CRF (higher: lossier)")
    ax.plot([0, 1.5], [0, 1.5], color="0.5", lw=0.8, label="camera reads what the frames hold")
    ax.axhline(STILL_RATIO, color="tab:red", ls=":", lw=0.8,
               label=f"read as still (under {STILL_RATIO:.0%} of the truth)")
    ax.set(title="Speed the decoded frames support against the speed the camera reads",
           xlabel="photometric scan: supported speed / true speed (median over pairs)",
           ylabel="estimator: camera speed / true speed (median)", xlim=(-0.05, 1.55), ylim=(-0.05, 1.55))
    ax.title.set_fontsize(9)
    ax.legend(fontsize=7, loc="upper left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_png(fig, path, dpi=110)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True,
                   help="a dataset from `pipeline generate`, after `pipeline features`")
    p.add_argument("--drives", type=int, help="the first N drives (default all)")
    p.add_argument("--pairs", type=int, default=40, help="frame pairs scanned per drive (default 40)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=ROOT / "bench/results/codec_freeze.json")
    args = p.parse_args()
    try:
        ds = Dataset.open(args.data)
        for name in ("drives", "pairs"):
            if getattr(args, name) is not None and getattr(args, name) < 1:
                raise InputError(f"--{name}: {getattr(args, name)}: must be at least 1")
        ids = ds.ids()[:args.drives]
        missing = [d for d in ids if not layout.ACCEL.at(ds.root, method=DEFAULT_METHOD, drive_id=d).is_file()]
        if missing:
            raise InputError(f"{args.data}: {len(missing)} drives lack cached motion ({missing[0]} first); "
                             f"run `pipeline features --data {args.data}` first")
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    with ProcessPoolExecutor(args.workers) as ex:
        done = tqdm(ex.map(measure_drive, [str(args.data)] * len(ids), ids, [args.pairs] * len(ids)), total=len(ids),
                    unit="drive", desc="codec freeze")
        rows = pd.DataFrame(list(done))
    summary = summarise(rows)
    print_table(summary)
    write_records_json(args.out, {"data": str(args.data.resolve()), "pairs": args.pairs}, summary=summary, drives=rows)
    plot(rows, args.out.with_suffix(".png"))
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
