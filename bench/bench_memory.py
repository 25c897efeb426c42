"""Benchmark: peak memory of `pipeline score` on a long 640x480 video.

    python bench/bench_memory.py --model runs/demo/model            # a simulated 10-min drive
    python bench/bench_memory.py --model runs/demo/model --source synthetic   # quick

The video is a simulated drive (``pipeline generate``, one drive at 640x480; about ten
minutes of CPU to make, kept in --work for reruns) or, with ``--source synthetic``, a
texture sliding with a bounce. `pipeline score` runs in a child process on the first
minute and on the whole video; its peak resident memory comes from the kernel
(``wait4``'s ru_maxrss) and its RSS is sampled every 0.25 s for the plot. Streaming means
the two peaks are nearly equal: the 10-min / 1-min ratio is the figure that matters, the
absolute one is mostly the libraries (torch, OpenCV, pandas, matplotlib).
Target: peak under 500 MB on the 10-minute video.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline import layout  # noqa: E402
from pipeline.dataset import Dataset  # noqa: E402
from pipeline.io import atomic_write_text  # noqa: E402

TARGET_MB = 500.0
FPS = 30


def simulated_video(work: Path, minutes: float, size: tuple[int, int]) -> Path:
    """One simulated drive of ``minutes`` at ``size`` (made once, then reused)."""
    data = work / f"sim-{size[0]}x{size[1]}-{minutes:g}min"
    cfg = work / f"sim-{size[0]}x{size[1]}.toml"
    cfg.parent.mkdir(parents=True, exist_ok=True)
    cfg.write_text(f"[camera]\nwidth = {size[0]}\nheight = {size[1]}\n[variety]\nenabled = false\n"
                   "[imaging]\nenabled = false\n")
    subprocess.run([sys.executable, "-m", "pipeline", "generate", "--out", str(data), "--drives", "1",
                    "--seed", "11", "--config", str(cfg), "--duration", str(60 * minutes)], check=True)
    ds = Dataset.open(data)
    return ds.video_path(ds.ids()[0])


def synthetic_frames(n: int, size: tuple[int, int]):
    w, h = size
    rng = np.random.default_rng(0)
    import cv2

    base = cv2.GaussianBlur((rng.random((h + 64, w)) * 255).astype(np.uint8), (0, 0), 2.0)
    for i in range(n):
        y = int(round(32 + 10 * np.sin(2 * np.pi * 1.3 * i / FPS)))
        yield cv2.cvtColor(base[y:y + h], cv2.COLOR_GRAY2RGB)


def write_h264(path: Path, frames, size: tuple[int, int]) -> Path:
    """RGB frames to ``path`` with the generator's own (luma-lossless H.264) writer."""
    from sim.video import VideoWriter

    path.parent.mkdir(parents=True, exist_ok=True)
    with VideoWriter(path, FPS, *size, codec="h264") as w:
        for f in frames:
            w.write(f)
    return path


def first_minute(video: Path, out: Path) -> Path:
    """The first 60 s of ``video``, re-encoded losslessly."""
    import av

    def frames():
        with av.open(str(video)) as c:
            for i, f in enumerate(c.decode(video=0)):
                if i >= 60 * FPS:
                    return
                yield f.to_ndarray(format="rgb24")

    with av.open(str(video)) as c:
        st = c.streams.video[0]
        size = (st.width, st.height)
    return write_h264(out, frames(), size)


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def measure(cmd: list[str]) -> dict:
    """Run ``cmd``; its peak RSS (MB, from the kernel), wall time and RSS samples."""
    t0 = time.perf_counter()
    log = tempfile.TemporaryFile()  # not a pipe: the progress bar would fill it and block the child
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=log)
    samples = []
    while True:
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            break
        if (r := rss_mb(proc.pid)) is not None:
            samples.append((time.perf_counter() - t0, r))
        time.sleep(0.25)
    proc.returncode = os.waitstatus_to_exitcode(status)
    log.seek(0)
    err = log.read().decode(errors="replace")
    log.close()
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{err[-2000:]}")
    return {"peak_rss_mb": usage.ru_maxrss / 1024, "wall_s": time.perf_counter() - t0, "samples": samples}


def plot(path: Path, runs: dict[str, dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4), constrained_layout=True)
    for name, r in runs.items():
        t, m = zip(*r["samples"], strict=True) if r["samples"] else ((), ())
        ax.plot(t, m, label=f"{name}: peak {r['peak_rss_mb']:.0f} MB")
    ax.axhline(TARGET_MB, color="k", ls="--", lw=1, label=f"target {TARGET_MB:.0f} MB")
    ax.set(xlabel="time since start (s)", ylabel="resident memory (MB)", title="pipeline score: memory over a run")
    ax.set_ylim(bottom=0)
    ax.legend()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", type=Path, default=ROOT / "runs" / "demo" / "model")
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--size", default="640x480", help="WxH px")
    p.add_argument("--source", choices=("sim", "synthetic"), default="sim")
    p.add_argument("--work", type=Path, default=ROOT / "runs" / "bench-memory", help="where videos are kept")
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "memory.json")
    args = p.parse_args()
    if not layout.MODEL.at(args.model).is_file():
        raise SystemExit(f"{args.model}: no {layout.MODEL.path}; run `pipeline demo --out runs/demo` first")
    size = tuple(int(v) for v in args.size.lower().split("x"))
    if args.source == "sim":
        video = simulated_video(args.work, args.minutes, size)
    else:
        video = args.work / f"synthetic-{args.size}-{args.minutes:g}min.mp4"
        if not video.is_file():
            write_h264(video, synthetic_frames(int(args.minutes * 60 * FPS), size), size)
    short = first_minute(video, args.work / f"{video.stem}-{args.source}-first-minute.mp4")

    base = measure([sys.executable, "-c", "import pipeline.cli, pipeline.score"])
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, v in (("1 min", short), (f"{args.minutes:g} min", video)):
            runs[name] = measure([sys.executable, "-m", "pipeline", "score", str(v), "--model", str(args.model),
                                  "--out", str(Path(tmp) / name.replace(" ", "")), "--force"])
    long = runs[f"{args.minutes:g} min"]
    ratio = long["peak_rss_mb"] / runs["1 min"]["peak_rss_mb"]
    print(f"{'run':>16} {'peak RSS MB':>12} {'wall s':>8}")
    print(f"{'imports only':>16} {base['peak_rss_mb']:12.0f} {base['wall_s']:8.1f}")
    for name, r in runs.items():
        print(f"{name:>16} {r['peak_rss_mb']:12.0f} {r['wall_s']:8.1f}")
    verdict = "met" if long["peak_rss_mb"] < TARGET_MB else "MISSED"
    print(f"{args.minutes:g}-min / 1-min peak: {ratio:.2f}; target < {TARGET_MB:.0f} MB on {args.minutes:g} min: "
          f"{verdict}")
    png = args.out.with_suffix(".png")
    plot(png, runs)
    meta = {"date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            "cpu_count": os.cpu_count(), "video": str(video), "source": args.source, "size": args.size,
            "minutes": args.minutes, "model": str(args.model)}
    result = {"meta": meta, "imports_only_mb": base["peak_rss_mb"], "target_mb": TARGET_MB, "ratio_long_to_1min": ratio,
              "runs": {k: {"peak_rss_mb": r["peak_rss_mb"], "wall_s": r["wall_s"]} for k, r in runs.items()}}
    atomic_write_text(args.out, json.dumps(result, indent=2))
    print(f"wrote {args.out} and {png}")


if __name__ == "__main__":
    main()
