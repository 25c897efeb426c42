"""Benchmark: what limits the camera's a_z against the camera-mount IMU.

    python bench/bench_az_ceiling.py [--data runs/fresh/data] [--split held-out] [--method dis]

The mount's vertical acceleration is the body's heave at its centre of mass less lever x its
pitch acceleration (pitch > 0 is nose down, ``sim.drive``). On simulated drives with cached
motion (`pipeline features`) this bench scores, against the camera-mount IMU (r in 0.5-8 Hz,
``features.fidelity``, as the features stage's fidelity line does):

- the simulator's exact body motion (truth.parquet at the frame times, differentiated twice):
  pitch alone (-lever x pitch''), the body's heave alone (truth's ``heave``, the chassis
  origin's height, within a few cm of the sprung centre of mass on the drawn vehicles the
  lever is measured from), and both: what an estimator reading each could reach at best at
  that frame rate;
- the exact pitch through the wheelbase relation: if the rear axle's body height repeats the
  front's wheelbase / speed later, the heave follows from the pitch's history
  (``wheelbase_heave``, the drive's own wheelbase, axle loads and speed);
- the camera: its a_z (the features' accel) and its pitch term alone;

and which part of the body's motion the camera's heave step follows: the least-squares
weights of the exact heave step and -lever x pitch step in it (1 and 1 for a camera that
sees the mount's translation; 0 for what it does not see). Prints a table, writes
bench/results/az_ceiling.json and .png.
"""

from __future__ import annotations

import argparse
import json
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from features.fidelity import fidelity  # noqa: E402
from features.signal import bandpass, nyquist_cap  # noqa: E402
from features.wheelbase import LEAK, front_heave  # noqa: E402
from pipeline import layout  # noqa: E402
from pipeline.dataset import Dataset  # noqa: E402
from pipeline.io import InputError, atomic_write_text, save_png  # noqa: E402

BAND_HZ = (0.5, 8.0)
SPEED_BANDS_MPS = (0.0, 10.0, 20.0, 40.0)
PROXIES = {
    "exact_pitch": "exact pitch only (-lever x pitch'')",
    "exact_heave": "exact heave only (centre of mass)",
    "exact_both": "exact heave - lever x pitch (the mount)",
    "exact_wheelbase": "exact pitch + heave from its history (wheelbase relation)",
    "camera_pitch": "camera pitch only",
    "camera_a_z": "camera a_z (features)",
}


def second_derivative(x: np.ndarray, fps: float) -> np.ndarray:
    dt = 1.0 / fps
    return np.gradient(np.gradient(np.asarray(x, dtype=float), dt), dt)


def wheelbase_heave(pitch: np.ndarray, fps: float, speed_mps, wheelbase_m: float,
                    cg_to_front_m: float) -> np.ndarray:
    """Heave (m) of the centre of mass implied by a pitch trace (rad, nose down > 0, one per
    frame) if the body's height over the rear axle repeats that over the front one a
    wheelbase later (``features.wheelbase.front_heave``, at ``speed_mps``: m/s, one value or
    one per frame), and heave = z_f + cg_to_front x pitch."""
    pitch = np.asarray(pitch, dtype=float)
    speed = np.broadcast_to(np.asarray(speed_mps, dtype=float), pitch.shape)
    rate = np.diff(pitch, prepend=pitch[0]) * fps  # per-frame increments: their running sum is the pitch
    return front_heave(rate, speed, fps, wheelbase_m) + cg_to_front_m * (pitch - pitch.mean())


def heave_composition(camera_heave: np.ndarray, heave: np.ndarray, lever_pitch: np.ndarray,
                      fps: float) -> tuple[float, float, float]:
    """Least-squares weights (on the exact heave step, on -lever x the exact pitch step) of
    the camera's heave step, all band-passed to BAND_HZ, and the share of its variance they
    explain."""
    hi = nyquist_cap(BAND_HZ[1], fps)
    y, a, b = (bandpass(np.asarray(v) - np.mean(v), fps, BAND_HZ[0], hi) for v in (camera_heave, heave, lever_pitch))
    x = np.column_stack([a, b])
    coef = np.linalg.lstsq(x, y, rcond=None)[0]
    explained = 1.0 - np.var(y - x @ coef) / np.var(y)
    return float(coef[0]), float(coef[1]), float(explained)


def measure_drive(ds: Dataset, did: str, method: str) -> dict | None:
    """One drive's r per proxy and its camera's heave composition; None if its motion is
    mostly missing (unusable video)."""
    meta = json.loads(layout.DRIVE_META.at(ds.root, drive_id=did).read_text())
    if "wheelbase_m" not in meta or "front_weight" not in meta:
        raise InputError(f"{did}: drive.json has no wheelbase_m / front_weight (a preset vehicle); "
                         "this bench needs varied drives")
    fps, lever = float(meta["fps"]), float(meta["cam_lever_m"])
    truth = layout.TRUTH.read(ds.root, drive_id=did)
    imu = layout.IMU.read(ds.root, columns=["t", "cam_acc_z"], drive_id=did)
    motion = layout.MOTION.read(ds.root, drive_id=did, method=method)
    accel = layout.ACCEL.read(ds.root, drive_id=did, method=method)
    ok = np.isfinite(motion.pitch.to_numpy()) & np.isfinite(motion.heave.to_numpy())
    if ok.mean() < 0.9:
        return None
    t = truth.t.to_numpy()
    pitch, heave = truth.pitch.to_numpy(), truth.heave.to_numpy()
    wheelbase = float(meta["wheelbase_m"])
    proxies = {
        "exact_pitch": -lever * second_derivative(pitch, fps),
        "exact_heave": second_derivative(heave, fps),
        "exact_both": second_derivative(heave - lever * pitch, fps),
        "exact_wheelbase": second_derivative(
            wheelbase_heave(pitch, fps, truth.speed.to_numpy(), wheelbase,
                            wheelbase * (1 - float(meta["front_weight"]))) - lever * pitch, fps),
    }
    row = {"drive_id": did, "fps": fps, "speed_mps": float(meta["speed_mps"]), "lever_m": lever}
    imu_t, imu_a = imu.t.to_numpy(), imu.cam_acc_z.to_numpy()
    for name, a in proxies.items():
        row[name] = fidelity(t, a, fps, imu_t, imu_a, BAND_HZ)["r"]
    mt = motion.t.to_numpy()
    cam_pitch_rate = np.interp(mt, mt[ok], motion.pitch.to_numpy()[ok]) * fps
    row["camera_pitch"] = fidelity(mt, -lever * np.gradient(cam_pitch_rate, 1.0 / fps), fps, imu_t, imu_a,
                                   BAND_HZ)["r"]
    row["camera_a_z"] = fidelity(accel.t.to_numpy(), accel.a_z.to_numpy(), fps, imu_t, imu_a, BAND_HZ)["r"]
    # Per pair: the exact steps between frames i and i + 1, at the pair's time.
    mid = 0.5 * (t[1:] + t[:-1])
    cam_heave = np.interp(mid, mt[ok], motion.heave.to_numpy()[ok])
    row["heave_weight"], row["lever_pitch_weight"], row["heave_explained"] = heave_composition(
        cam_heave, np.diff(heave), -lever * np.diff(pitch), fps)
    return row


def measure(data: Path, split: str, method: str) -> list[dict]:
    ds = Dataset.open(data)
    ids = ds.ids() if split == "all" else ([*ds.ids("val"), *ds.ids("test")] if split == "held-out" else ds.ids(split))
    if not ids:
        raise InputError(f"{data}: no drives in split {split!r}")
    missing = [did for did in ids if not layout.MOTION.at(ds.root, drive_id=did, method=method).is_file()]
    if missing:
        raise InputError(f"{data}: no cached {method} motion for {missing[0]} (and {len(missing) - 1} more); "
                         f"run `pipeline features --data {data} --method {method}`")
    from tqdm import tqdm

    rows = [r for did in tqdm(ids, unit="drive", desc="az ceiling") if (r := measure_drive(ds, did, method))]
    if not rows:
        raise InputError(f"{data}: none of the {len(ids)} drives has usable motion on 90 % of its pairs")
    return rows


def summary(rows: list[dict]) -> list[dict]:
    """Median r per proxy over all drives and per band of speed, with the heave weights."""
    df = pd.DataFrame(rows)
    edges = SPEED_BANDS_MPS
    names = [f"{a:g}-{b:g}" for a, b in zip(edges[:-1], edges[1:], strict=True)]
    df["speed_band"] = pd.cut(df.speed_mps, edges, right=False, labels=names)
    out = []
    for band, group in [("all", df), *((str(k), g) for k, g in df.groupby("speed_band", observed=True))]:
        out.append({"speed_band": band, "n": int(len(group)),
                    **{k: float(group[k].median()) for k in (*PROXIES, "heave_weight", "lever_pitch_weight",
                                                             "heave_explained")}})
    return out


def print_table(table: list[dict]) -> None:
    bands = [r["speed_band"] if r["speed_band"] == "all" else f"{r['speed_band']} m/s" for r in table]
    print(f"{'proxy (r median, 0.5-8 Hz)':<60}" + "".join(f"{b:>14}" for b in bands))
    print(f"{'drives':<60}" + "".join(f"{r['n']:14d}" for r in table))
    for key, label in PROXIES.items():
        print(f"{label:<60}" + "".join(f"{r[key]:14.3f}" for r in table))
    for key, label in (("heave_weight", "camera heave step: weight of the exact heave step"),
                       ("lever_pitch_weight", "camera heave step: weight of -lever x pitch step"),
                       ("heave_explained", "camera heave step: variance the two explain")):
        print(f"{label:<60}" + "".join(f"{r[key]:14.3f}" for r in table))


def plot(table: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(11, 4.8))
    width = 0.8 / len(table)
    x = np.arange(len(PROXIES))
    for i, r in enumerate(table):
        label = "all drives" if r["speed_band"] == "all" else f"speed {r['speed_band']} m/s"
        ax.bar(x + (i - (len(table) - 1) / 2) * width, [r[k] for k in PROXIES], width, label=f"{label} ({r['n']})")
    ax.axhline(0.95, color="k", ls=":", lw=1, label="issue target r 0.95")
    ax.set_xticks(x, [textwrap.fill(v, 24) for v in PROXIES.values()], fontsize=7)
    ax.set(title="Correlation with the camera-mount IMU a_z (0.5-8 Hz), median over drives:\n"
           "the simulator's exact body motion read as each term, against the camera's estimate",
           ylabel="r", ylim=(0, 1.05))
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    save_png(fig, path, dpi=110)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=ROOT / "runs" / "fresh" / "data",
                   help="a simulated dataset with cached motion (pipeline features)")
    p.add_argument("--split", default="held-out", choices=("held-out", *layout.SPLITS, "all"),
                   help="drives to measure (default held-out: val and test)")
    p.add_argument("--method", default="dis", help="the features method whose motion to read")
    p.add_argument("--out", type=Path, default=ROOT / "bench/results/az_ceiling.json")
    args = p.parse_args()
    try:
        rows = measure(args.data, args.split, args.method)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    table = summary(rows)
    print_table(table)
    atomic_write_text(args.out, json.dumps({"data": str(args.data.resolve()), "split": args.split,
                                            "method": args.method, "band_hz": list(BAND_HZ), "leak": LEAK,
                                            "summary": table, "drives": rows}, indent=1))
    plot(table, args.out.with_suffix(".png"))
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
