"""Benchmark: throughput of the Dask executor against the local process pool.

    python bench/bench_dask.py --drives 6 --duration 20 --workers 2

`pipeline generate` and then `pipeline features` run on the same drives with the local
pool (``--workers N``) and with a Dask LocalCluster of N one-thread workers
(``--executor dask --workers N``), each into a fresh folder, in the order local, dask,
dask, local (so a drift in machine load cancels). The cluster's start-up is inside the
Dask time: that is what a user pays. Throughput is simulated (or featured) seconds per
wall second; the ratio dask / local is the figure. The two datasets are also checked to
be equal, drive by drive.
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

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from features.extract import DEFAULT_METHOD  # noqa: E402
from pipeline import layout  # noqa: E402
from pipeline.dataset import Dataset  # noqa: E402
from pipeline.io import atomic_write_text  # noqa: E402

ORDER = ("local", "dask", "dask", "local")


def timed(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr[-2000:]}")
    return time.perf_counter() - t0


def executor_args(kind: str, workers: int) -> list[str]:
    return ["--workers", str(workers)] + (["--executor", "dask"] if kind == "dask" else [])


def same_dataset(a: Path, b: Path, method: str = DEFAULT_METHOD) -> bool:
    """Every drive table and the method's windows equal in the two datasets."""
    ids = Dataset.open(a).ids()
    if ids != Dataset.open(b).ids():
        return False
    for did in ids:
        for t in layout.DRIVE_TABLES:
            if not t.read(a, drive_id=did).equals(t.read(b, drive_id=did)):
                return False
    return layout.WINDOWS.read(a, method=method).equals(layout.WINDOWS.read(b, method=method))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--drives", type=int, default=6)
    p.add_argument("--duration", type=float, default=20.0, help="s per drive")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "dask.json")
    args = p.parse_args()
    sim_s = args.drives * args.duration
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, kind in enumerate(ORDER):
            data = Path(tmp) / f"{i}-{kind}"
            ex = executor_args(kind, args.workers)
            gen = timed([sys.executable, "-m", "pipeline", "generate", "--out", str(data), "--drives",
                         str(args.drives), "--seed", "5", "--duration", str(args.duration), *ex])
            feat = timed([sys.executable, "-m", "pipeline", "features", "--data", str(data), *ex])
            rows.append({"run": i, "executor": kind, "generate_s": gen, "features_s": feat})
            print(f"run {i} {kind:>5}: generate {gen:6.1f} s, features {feat:6.1f} s")
        equal = same_dataset(Path(tmp) / "0-local", Path(tmp) / "1-dask")
    df = pd.DataFrame(rows)
    mean = df.groupby("executor")[["generate_s", "features_s"]].mean()
    ratio = {stage: float(mean.loc["local", f"{stage}_s"] / mean.loc["dask", f"{stage}_s"])
             for stage in ("generate", "features")}
    print(f"\n{'stage':>9} {'local s':>8} {'dask s':>8} {'local sim-s/s':>14} {'dask sim-s/s':>13} {'dask/local':>10}")
    for stage in ("generate", "features"):
        lo, da = mean.loc["local", f"{stage}_s"], mean.loc["dask", f"{stage}_s"]
        print(f"{stage:>9} {lo:8.1f} {da:8.1f} {sim_s / lo:14.2f} {sim_s / da:13.2f} {ratio[stage]:10.2f}")
    print(f"dask output equals local output: {equal}")
    meta = {"date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"), "cpu_count": os.cpu_count(),
            "drives": args.drives, "duration_s": args.duration, "workers": args.workers, "order": list(ORDER)}
    result = {"meta": meta, "runs": rows, "throughput_ratio_dask_over_local": ratio, "outputs_equal": equal}
    atomic_write_text(args.out, json.dumps(result, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
