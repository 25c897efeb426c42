"""Benchmark: which defects a body-motion sensor can feel, by the speed they are crossed at.

    python bench/bench_detectability.py [MODEL] [--data runs/bundle/data] [--split test|val|train|all]

On held-out drives of a dataset with cached features (default: the one `pipeline bundle`
makes), the camera model and its IMU reference (imu_model.pt beside it) are judged as
`pipeline train` judges them (``pipeline.judge``, the card's event rules), and each true
bump and pothole is placed in a band of the car's speed at its front-axle crossing
(``pipeline.judge.SPEED_BANDS_MPS``). Per class and band it reports the share of true defects
found by each, and the median peak |a_z| (m/s^2) within EVENT_TOLERANCE_S of the crossing:
the camera's, the IMU's in the band the models read (the card's ``imu_band_hz``), and the raw
IMU's (its own rate, gravity removed), which shows where the jolt's energy lies. And,
whatever the model makes of it, how well the signal alone tells a crossing from smooth road:
the AUC of the camera's (and the IMU's) peak |a_z| at the true crossings on smooth road
against the same peak at times on truly smooth road driven in the same band of speed (every
step within QUIET_S of it smooth, no rear axle crossing that close), the chance that a
crossing's peak is the larger. Found shares are also given by the
road under the crossing (smooth, or a rough stretch). Prints a table, writes bench/results/detectability.json and
.png; with the bundled model on the test split of its own training dataset, its CARD.md gains
the table.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline import layout  # noqa: E402
from pipeline.bundle import matching_result, write_card  # noqa: E402
from pipeline.evaluate import cell  # noqa: E402
from pipeline.io import InputError, atomic_write_text, file_sha256, save_png  # noqa: E402
from pipeline.judge import EVENT_TOLERANCE_S, judge  # noqa: E402

KINDS = {"camera": layout.MODEL, "imu": layout.IMU_MODEL}
SMOOTH = layout.CLASSES.index("smooth")
QUIET_S = 1.5  # s: a smooth-road reference time has only smooth steps this close
QUIET_EVERY_S = 0.5  # s between smooth-road reference times


def peak_near(t: np.ndarray, x: np.ndarray, at: np.ndarray, half_s: float = EVENT_TOLERANCE_S) -> np.ndarray:
    """Per time in ``at`` (s): the largest |x| at times t within ``half_s`` of it (NaN where none
    is finite)."""
    out = np.full(len(at), np.nan)
    for i, t0 in enumerate(at):
        v = np.abs(x[(np.abs(t - t0) <= half_s) & np.isfinite(x)])
        if v.size:
            out[i] = v.max()
    return out


def quiet_times(t: np.ndarray, y: np.ndarray, avoid: np.ndarray | None = None, quiet_s: float = QUIET_S,
                every_s: float = QUIET_EVERY_S) -> np.ndarray:
    """Step times (s; ``t`` evenly spaced) at which every step within ``quiet_s`` is truly
    smooth (``y``: class index per step) and no time of ``avoid`` (s; the rear-axle crossings,
    which the step labels leave smooth) lies that close, one per ``every_s`` at most."""
    dt = float(np.median(np.diff(t)))
    half = int(round(quiet_s / dt))
    if len(t) <= 2 * half:  # a drive too short to hold one reference span
        return np.array([])
    other = np.convolve((np.asarray(y) != SMOOTH).astype(float), np.ones(2 * half + 1), mode="same") > 0
    avoid = np.asarray([] if avoid is None else avoid, dtype=float)
    avoid = avoid[np.isfinite(avoid)]
    if avoid.size:
        other |= (np.abs(t[:, None] - avoid[None, :]) <= quiet_s).any(axis=1)
    ok = ~other
    ok[:half], ok[len(ok) - half:] = False, False  # a reference needs the whole span inside the drive
    idx = np.flatnonzero(ok)
    return t[idx[::max(1, int(round(every_s / dt)))]] if idx.size else np.array([])


def finite_or_none(x: np.ndarray) -> list:
    """``x`` as a JSON-able list, None where not finite (JSON has no NaN)."""
    return [float(v) if np.isfinite(v) else None for v in np.asarray(x, dtype=float)]


def auc(pos, neg) -> float | None:
    """The chance that a value of ``pos`` exceeds one of ``neg`` (ties count half; NaN left
    out): the area under the ROC curve of telling them apart by size. None if either is empty."""
    pos = np.asarray(pos, dtype=float)
    neg = np.sort(np.asarray(neg, dtype=float)[np.isfinite(neg)])
    pos = pos[np.isfinite(pos)]
    if not pos.size or not neg.size:
        return None
    below = np.searchsorted(neg, pos, side="left")
    ties = np.searchsorted(neg, pos, side="right") - below
    return float(np.mean(below + 0.5 * ties) / neg.size)


def measure(model_dir: Path, data: Path, split: str) -> dict:
    """Found shares and peak responses per class and band of crossing speed (module docstring)."""
    from models import checkpoint
    from models.train import predict_steps
    from pipeline.card import ModelCard
    from pipeline.dataset import Dataset
    from pipeline.sequences import drive_sequence, true_defects
    from pipeline.train import predict_events

    ds = Dataset.open(data)
    ids = ds.ids(None if split == "all" else split)
    if not ids:
        raise InputError(f"{data}: no drives in split {split!r}")
    truth = true_defects(ds, ids)
    result = {"data": str(Path(data).resolve()), "split": split, "n_drives": len(ids), "quiet_s": QUIET_S,
              "found": {}, "found_by_road": {}, "peaks": {}, "smooth_peaks": {}}
    by_drive = {did: truth[truth.drive_id == did] for did in ids}
    quiet, quiet_speed = {}, []  # each drive's smooth-road reference times, and the car's speed at them
    for kind, file in KINDS.items():
        net, norm, payload = checkpoint.load(file.at(model_dir))
        card = ModelCard.from_dict(payload["card"], file.at(model_dir))
        try:
            seqs = [drive_sequence(ds, did, card.method, kind, card.quality, card.imu_band_hz) for did in ids]
        except FileNotFoundError as exc:
            raise InputError(f"{data}: no cached features ({exc.filename}); run `pipeline features --data "
                             f"{data} --method {card.method}`") from None
        m = judge(*predict_events(lambda df, net=net, norm=norm: predict_steps(net, norm, df), seqs, card.rules),
                  truth)
        result["found"][kind] = m["found_by_speed"]
        result["found_by_road"][kind] = m["found_by_road"]
        if not quiet:  # the same steps and labels for every kind
            for did, seq in zip(ids, seqs, strict=True):
                quiet[did] = quiet_times(seq.t.to_numpy(), seq.y_all.to_numpy(), by_drive[did].t_rear.to_numpy())
                odo = layout.TRUTH.read(ds.root, columns=["t", "speed"], drive_id=did)
                quiet_speed.append(np.interp(quiet[did], odo.t, odo.speed))
        a_z = {did: (seq.t.to_numpy(), seq.a_z.to_numpy(dtype=float)) for did, seq in zip(ids, seqs, strict=True)}
        result["peaks"][kind] = finite_or_none(np.concatenate(
            [peak_near(*a_z[did], by_drive[did].t_front.to_numpy()) for did in ids]))
        result["smooth_peaks"][kind] = finite_or_none(np.concatenate([peak_near(*a_z[did], quiet[did]) for did in ids]))
    result["smooth_speed_mps"] = np.concatenate(quiet_speed).tolist()
    raw = []
    for did in ids:
        imu = layout.IMU.read(ds.root, columns=["t", "cam_acc_z"], drive_id=did)
        acc = imu.cam_acc_z.to_numpy(dtype=float)
        raw.append(peak_near(imu.t.to_numpy(), acc - np.median(acc), by_drive[did].t_front.to_numpy()))
    result["peaks"]["imu_raw"] = finite_or_none(np.concatenate(raw))
    result["truth"] = {"label": truth.label.tolist(), "speed_mps": truth.speed_mps.tolist(),
                       "road": truth.road.tolist()}
    result["own_dataset"] = ds.info.identity == card.training_data.identity
    result["band_hz"] = list(card.imu_band_hz)
    result["rows"] = table_rows(result)
    return result


def table_rows(result: dict) -> list[dict]:
    """Per class and band of crossing speed: label, lo_mps, hi_mps, n, the share found by the
    camera and by the IMU model, the median peak |a_z| (m/s^2) of the camera, the IMU in
    the models' band and the raw IMU, and the camera's and the IMU's AUC of the crossings on
    smooth road (n_on_smooth) against smooth road in the same band (None where either is
    empty)."""
    label = np.array(result["truth"]["label"])
    speed = np.array(result["truth"]["speed_mps"])
    road = np.array(result["truth"]["road"])
    peaks = {source: np.array(v, dtype=float) for source, v in result["peaks"].items()}
    smooth_peaks = {kind: np.array(v, dtype=float) for kind, v in result["smooth_peaks"].items()}
    quiet_speed = np.array(result["smooth_speed_mps"], dtype=float)
    rows = []
    for i, found in enumerate(result["found"]["camera"]):
        sel = (label == found["label"]) & (speed >= found["lo_mps"]) & (speed < found["hi_mps"])
        row = {k: found[k] for k in ("label", "lo_mps", "hi_mps", "n")}
        row |= {"camera_found": found["found"], "imu_found": result["found"]["imu"][i]["found"]}
        for source, v in peaks.items():
            v = v[sel][np.isfinite(v[sel])]
            row[f"{source}_peak"] = float(np.median(v)) if v.size else None
        on_smooth = sel & (road == layout.SMOOTH)  # a crossing on a rough stretch also carries the roughness
        row["n_on_smooth"] = int(on_smooth.sum())
        same_band = (quiet_speed >= found["lo_mps"]) & (quiet_speed < found["hi_mps"])  # road noise grows with speed
        for kind, neg in smooth_peaks.items():
            row[f"{kind}_auc"] = auc(peaks[kind][on_smooth], neg[same_band])
        rows.append(row)
    return rows


def print_table(result: dict) -> None:
    print(f"{'class':>8} {'speed m/s':>9} {'n':>4} {'camera found':>12} {'IMU found':>9} "
          f"{'camera |a_z|':>12} {'IMU |a_z|':>9} {'raw IMU |a_z|':>13} {'on smooth':>9} "
          f"{'camera AUC':>10} {'IMU AUC':>7}"
          "   (median peaks, m/s^2; AUC: crossings on smooth road against smooth road)")
    for r in result["rows"]:
        band = f"{r['lo_mps']:g}-{r['hi_mps']:g}"
        print(f"{r['label']:>8} {band:>9} {r['n']:4d} {cell(r['camera_found'], '12.0%')} "
              f"{cell(r['imu_found'], '9.0%')} {cell(r['camera_peak'], '12.2f')} "
              f"{cell(r['imu_peak'], '9.2f')} {cell(r['imu_raw_peak'], '13.2f')} {r['n_on_smooth']:9d} "
              f"{cell(r['camera_auc'], '10.2f')} "
              f"{cell(r['imu_auc'], '7.2f')}")
    for cam, imu in zip(result["found_by_road"]["camera"], result["found_by_road"]["imu"], strict=True):
        print(f"{cam['label']:>8} on {cam['road']} road: {cam['n']} true, camera found {cell(cam['found'], '.0%')}, "
              f"IMU found {cell(imu['found'], '.0%')}")
    for kind, v in result["smooth_peaks"].items():
        v = np.array(v, dtype=float)
        print(f"smooth road, {kind}: peak |a_z| median {np.nanmedian(v):.2f}, p95 {np.nanpercentile(v, 95):.2f} m/s^2 "
              f"({np.isfinite(v).sum()} times)")


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(16, 4.4))
    bands = list(dict.fromkeys((r["lo_mps"], r["hi_mps"]) for r in result["rows"]))
    x = np.arange(len(bands))
    styles = {"bump": "-", "pothole": "--"}
    colours = {"camera": "tab:blue", "imu": "tab:orange", "imu_raw": "tab:grey"}

    def series(lab: str, key: str) -> list[float]:
        return [np.nan if r[key] is None else r[key] for r in result["rows"] if r["label"] == lab]

    for lab in layout.DEFECTS:
        for kind in ("camera", "imu"):
            axes[0].plot(x, series(lab, f"{kind}_found"), styles[lab], color=colours[kind], marker="o",
                         label=f"{lab}, {kind} model")
        for source in colours:
            axes[1].plot(x, series(lab, f"{source}_peak"), styles[lab], color=colours[source], marker="o",
                         label=f"{lab}, {source.replace('_', ' ')}")
        for kind in ("camera", "imu"):
            axes[2].plot(x, series(lab, f"{kind}_auc"), styles[lab], color=colours[kind], marker="o",
                         label=f"{lab}, {kind}")
    axes[0].set(title="True defects found, by crossing speed\n(reported as a bump or pothole)", ylabel="share found",
                ylim=(0, 1.05))
    lo, hi = result["band_hz"]
    axes[1].set(title=f"Median peak |a_z| at the crossing\n(camera and IMU in the models' {lo:g}-{hi:g} Hz; raw IMU)",
                ylabel="m/s²", yscale="log")
    axes[2].axhline(0.5, color="k", lw=0.8, ls=":", label="chance")
    axes[2].set(title=f"Crossings on smooth road against smooth road\n(AUC of the peak |a_z|, same speed band, "
                f"{result['quiet_s']:g} s clear)", ylabel="AUC", ylim=(0.4, 1.02))
    for ax in axes:
        ax.set_xticks(x, [f"{lo:g}-{hi:g}" for lo, hi in bands])
        ax.set_xlabel("speed at the crossing (m/s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    save_png(fig, path, dpi=110)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("model", type=Path, nargs="?", default=layout.BUNDLED_MODEL_DIR,
                   help="model folder from `pipeline train` (default: the bundled model)")
    p.add_argument("--data", type=Path, default=ROOT / "runs" / "bundle" / "data",
                   help="a dataset with cached features whose --split drives the model never saw")
    p.add_argument("--split", default="test", choices=(*layout.SPLITS, "all"),
                   help="drives to judge (default test; all: every drive, for a dataset the model never saw)")
    p.add_argument("--out", type=Path, default=ROOT / "bench/results/detectability.json")
    args = p.parse_args()
    from models import checkpoint

    try:
        for file in KINDS.values():
            checkpoint.load(file.at(args.model))
        result = measure(args.model, args.data, args.split)
    except (checkpoint.CheckpointError, InputError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    result = {"model": str(args.model.resolve()), "model_sha256": file_sha256(layout.MODEL.at(args.model)), **result}
    print_table(result)
    atomic_write_text(args.out, json.dumps(result))
    plot(result, args.out.with_suffix(".png"))
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")
    if args.model.resolve() == layout.BUNDLED_MODEL_DIR.resolve() and args.split == "test" and result["own_dataset"]:
        shift = matching_result(ROOT / "bench/results/shift.json", result["model_sha256"])
        print(f"updated {write_card(layout.BUNDLED_MODEL_DIR, shift, result)}")


if __name__ == "__main__":
    main()
