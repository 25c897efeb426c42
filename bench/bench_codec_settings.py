"""Benchmark: does the quantizer limit (features.codec.H264_QP_LIMIT) hold for H.264 encoders
set up otherwise than the simulator's?

    python bench/bench_codec_settings.py runs/lossless/data   [--drives 6] [--workers 2]
                                                             [--out bench/results/codec_settings.json]

DATA holds lossless drives (``pipeline generate --config bench/lossless_scenario.toml``). Each
drive's video is coded again by libx264 under each of SETTINGS, the ways encoders differ in
what they spend bits on and how hard they search for motion: the simulator's own (superfast,
CRF); x264's default (medium: a finer motion search); medium with adaptive quantization off, no
B-frames and no macroblock tree (the uniform QP of simple hardware encoders); medium with
auto-variance and dark-biased adaptive quantization (aq-mode 2 and 3); and a constant bitrate
at ultrafast without B-frames (what dashcams and phones do), from 0.1 down to 0.005 bits per
pixel. Per encode, as bench_codec_qp measures a drive: the median over the frames of their QP
(``features.codec``, as score records it), whether score warns, and, flow-free, how the decoded
frames' far field follows the true pitch (``frame_follow``: gain 1 keeps all of it).

If the limit is a property of the QP and not of the simulator's encoder, every setting's gain
falls at about the same QP. Prints a table per setting and QP band and writes
bench/results/codec_settings.json and .png.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench_codec_qp import QP_BANDS, far_field_rows, frame_follow  # noqa: E402

from features.codec import H264_QP_LIMIT, frame_quantizers  # noqa: E402
from pipeline import layout  # noqa: E402
from pipeline.dataset import Dataset  # noqa: E402
from pipeline.evaluate import cell  # noqa: E402
from pipeline.io import InputError, save_png, write_records_json  # noqa: E402

#: name -> (libx264 options, the levels tried: CRFs, or bits per pixel for a bitrate).
CRFS = ("crf", (36, 40, 44, 48))
SETTINGS = {
    "simulator's (superfast, CRF)": ({"preset": "superfast"}, CRFS),
    "x264 default (medium, CRF)": ({"preset": "medium"}, CRFS),
    "medium, no AQ, no B-frames, no mbtree": ({"preset": "medium", "x264-params": "aq-mode=0:mbtree=0:bframes=0"},
                                              CRFS),
    "medium, aq-mode 2 (auto-variance)": ({"preset": "medium", "x264-params": "aq-mode=2"}, CRFS),
    "medium, aq-mode 3 (dark bias)": ({"preset": "medium", "x264-params": "aq-mode=3"}, CRFS),
    "constant bitrate (ultrafast, no B-frames)": ({"preset": "ultrafast", "x264-params": "bframes=0:nal-hrd=cbr"},
                                                  ("bpp", (0.1, 0.03, 0.01, 0.005))),
}
#: A frames' gain under this counts as the motion lost (bench_codec_qp: under 0.6 is a fifth kept).
LOST_GAIN = 0.6


def encode(src: Path, dst: Path, options: dict, kind: str, level: float) -> None:
    """``src`` coded again by libx264 with ``options`` at CRF ``level``, or at a constant
    bitrate of ``level`` bits per pixel (with a one-second buffer)."""
    import av

    with av.open(str(src)) as inp, av.open(str(dst), "w") as out:
        s_in = inp.streams.video[0]
        rate = s_in.average_rate
        opts = dict(options)
        if kind == "crf":
            opts["crf"] = str(level)
        else:
            bits = int(level * s_in.width * s_in.height * float(rate))
            opts.update(b=str(bits), maxrate=str(bits), bufsize=str(bits))
        s_out = out.add_stream("libx264", rate=rate, options=opts)
        s_out.width, s_out.height, s_out.pix_fmt = s_in.width, s_in.height, "yuv420p"
        for i, frame in enumerate(inp.decode(s_in)):
            frame = frame.reformat(format="yuv420p")
            frame.pts, frame.time_base = i, 1 / rate
            out.mux(s_out.encode(frame))
        out.mux(s_out.encode())


def measure(data: str, did: str, setting: str, level: float) -> dict:
    """One drive coded under one setting at one level (runs in a worker)."""
    ds = Dataset.open(Path(data))
    meta = ds.row(did)
    options, (kind, _) = SETTINGS[setting]
    truth = layout.TRUTH.read(ds.root, columns=["pitch"], drive_id=did)
    with tempfile.TemporaryDirectory() as tmp:
        video = Path(tmp) / "coded.mp4"
        encode(ds.video_path(did), video, options, kind, level)
        record = frame_quantizers(video, float(meta["fps"])).record()
        gain, r = frame_follow(video, far_field_rows(meta), truth.pitch.to_numpy(), float(meta["fy"]),
                               float(meta["fps"]))
        size = video.stat().st_size
    return {"setting": setting, "kind": kind, "level": level, "drive_id": did,
            "qp": np.nan if record["qp_median"] is None else record["qp_median"],
            "warned": record["warning"] is not None, "frame_gain": gain, "frame_r": r,
            "kbps": size * 8 / 1000 / float(meta["duration_s"])}


def summarise(rows: pd.DataFrame) -> pd.DataFrame:
    """Per setting and QP band: encodes, the frames' median gain and r, the share warned."""
    rows = rows.assign(qp_band=pd.cut(rows.qp, QP_BANDS, right=False).astype(str))
    out = rows.groupby(["setting", "qp_band"], observed=True, sort=False).agg(
        n=("drive_id", "size"), frame_gain=("frame_gain", "median"), frame_r=("frame_r", "median"),
        warned=("warned", "mean")).reset_index()
    order = {s: i for i, s in enumerate(SETTINGS)}
    return out.sort_values(["setting", "qp_band"], key=lambda s: s.map(order) if s.name == "setting" else
                           s.str.extract(r"\[(\d+)", expand=False).astype(float)).reset_index(drop=True)


def limit_check(rows: pd.DataFrame) -> pd.DataFrame:
    """Per setting: the encodes under and at or over the limit, the share of each whose frames
    lost the motion (gain under LOST_GAIN), and the share of each score warns about."""
    out = []
    for setting, g in rows.groupby("setting", sort=False):
        over = g.qp >= H264_QP_LIMIT
        out.append({"setting": setting, "n_under": int((~over).sum()), "n_over": int(over.sum()),
                    "lost_under": float((g.frame_gain[~over] < LOST_GAIN).mean()) if (~over).any() else np.nan,
                    "lost_over": float((g.frame_gain[over] < LOST_GAIN).mean()) if over.any() else np.nan,
                    "warned_under": float(g.warned[~over].mean()) if (~over).any() else np.nan,
                    "warned_over": float(g.warned[over].mean()) if over.any() else np.nan})
    return pd.DataFrame(out)


def print_tables(summary: pd.DataFrame, check: pd.DataFrame) -> None:
    print(f"{'setting':>42} {'H.264 QP':>9} {'encodes':>7} {'frames gain':>11} {'frames r':>8} {'warned':>6}")
    for s in summary.itertuples():
        print(f"{s.setting:>42} {s.qp_band:>9} {int(s.n):7d} {cell(s.frame_gain, '11.2f')} {cell(s.frame_r, '8.2f')} "
              f"{cell(s.warned, '6.0%')}")
    print(f"\n{'setting':>42} {'QP < ' + format(H264_QP_LIMIT, 'g'):>8} {'lost':>5} {'warned':>6} "
          f"{'QP ≥ ' + format(H264_QP_LIMIT, 'g'):>8} {'lost':>5} {'warned':>6}   "
          f"(lost: frames' gain under {LOST_GAIN:g})")
    for c in check.itertuples():
        print(f"{c.setting:>42} {c.n_under:8d} {cell(c.lost_under, '5.0%')} {cell(c.warned_under, '6.0%')} "
              f"{c.n_over:8d} {cell(c.lost_over, '5.0%')} {cell(c.warned_over, '6.0%')}")


def plot(rows: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8.0, 4.8))
    for (setting, g), marker in zip(rows.groupby("setting", sort=False), "os^vDP", strict=False):
        ax.scatter(g.qp, g.frame_gain, s=20, marker=marker, alpha=0.75, label=setting)
    ax.axvline(H264_QP_LIMIT - 0.5, color="tab:red", ls=":", lw=1,
               label=f"the limit score judges by: QP {H264_QP_LIMIT:g}")
    ax.axhline(LOST_GAIN, color="0.5", ls="--", lw=0.8, label=f"frames' gain {LOST_GAIN:g}")
    ax.set(title="Camera pitch kept in the decoded frames, by libx264 setting",
           xlabel="H.264 QP of the encode (median over frames of the mean over blocks)",
           ylabel="decoded frames' far-field shift / true pitch's", ylim=(0, 1.6))
    ax.legend(fontsize=7, loc="lower left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_png(fig, path, dpi=110)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("data", type=Path, help="a dataset of lossless drives (bench/lossless_scenario.toml)")
    p.add_argument("--drives", type=int, default=6)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=ROOT / "bench/results/codec_settings.json")
    args = p.parse_args()
    try:
        ds = Dataset.open(args.data)
        lossless = [d for d in ds.ids() if ds.row(d)["codec"] == "h264"][:args.drives]
        if not lossless:
            raise InputError(f"{args.data}: no lossless drive; generate with --config bench/lossless_scenario.toml")
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    jobs = [(str(args.data), d, s, lv) for d in lossless for s, (_, (_, levels)) in SETTINGS.items() for lv in levels]
    with ProcessPoolExecutor(args.workers) as ex:
        rows = pd.DataFrame(list(tqdm(ex.map(measure, *zip(*jobs, strict=True)), total=len(jobs), unit="encode",
                                      desc="codec settings")))
    summary, check = summarise(rows), limit_check(rows)
    print_tables(summary, check)
    write_records_json(args.out, {"data": str(args.data), "drives": lossless, "qp_limit": H264_QP_LIMIT,
                                  "lost_gain": LOST_GAIN}, summary=summary, limit=check, encodes=rows)
    plot(rows, args.out.with_suffix(".png"))
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
