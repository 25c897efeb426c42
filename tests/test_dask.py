"""Dask: a 2-worker LocalCluster gives the same dataset and features as the local pool."""

import shutil

import numpy as np
import pandas as pd
import pytest

from features.video import gray_frames
from pipeline import layout
from pipeline.cli import main

DRIVES = ("drive_00000", "drive_00001", "drive_00002")


@pytest.fixture(scope="module")
def cluster():
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as c:
        yield c


def test_generate_and_features_on_a_dask_cluster_equal_the_local_run(tiny_dataset, cluster, tmp_path):
    local, cfg = tiny_dataset  # made by the local pool, 2 workers, seed 7
    remote = tmp_path / "dask"
    assert main(["generate", "--out", str(remote), "--drives", "3", "--seed", "7", "--config", str(cfg),
                 "--scheduler", cluster.scheduler_address]) == 0
    assert main(["validate", str(remote)]) == 0
    pd.testing.assert_frame_equal(pd.read_parquet(layout.DRIVES.at(local)),
                                  pd.read_parquet(layout.DRIVES.at(remote)))
    for did in DRIVES:
        for table in layout.DRIVE_TABLES:
            pd.testing.assert_frame_equal(pd.read_parquet(table.at(local, drive_id=did)),
                                          pd.read_parquet(table.at(remote, drive_id=did)))
        a = list(gray_frames(layout.drive_dir(local, did) / "video.mp4"))
        b = list(gray_frames(layout.drive_dir(remote, did) / "video.mp4"))
        assert len(a) == len(b) > 0 and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True)), did

    # Features: LocalCluster started by the CLI (--executor dask) against one local process.
    copy = tmp_path / "local"
    shutil.copytree(local, copy)
    assert main(["features", "--data", str(copy), "--workers", "1"]) == 0
    assert main(["features", "--data", str(remote), "--executor", "dask", "--workers", "2"]) == 0
    for did in DRIVES:
        pd.testing.assert_frame_equal(pd.read_parquet(copy / "features" / "dis" / "motion" / f"{did}.parquet"),
                                      pd.read_parquet(remote / "features" / "dis" / "motion" / f"{did}.parquet"))
    pd.testing.assert_frame_equal(pd.read_parquet(copy / "features" / "dis" / "windows.parquet"),
                                  pd.read_parquet(remote / "features" / "dis" / "windows.parquet"))


def test_an_unreachable_scheduler_is_one_clear_line(tiny_dataset, tmp_path, capsys):
    _, cfg = tiny_dataset
    out = tmp_path / "nowhere"
    assert main(["generate", "--out", str(out), "--drives", "1", "--config", str(cfg),
                 "--scheduler", "tcp://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err
    assert "cannot reach a Dask scheduler at tcp://127.0.0.1:9" in err and "Traceback" not in err


def die(code):
    """A task whose worker process dies (as on an out-of-memory kill)."""
    import os

    os._exit(code)


@pytest.mark.parametrize("where", ["local pool", "dask"])
def test_a_worker_that_dies_is_one_clear_error(cluster, tmp_path, where):
    from pipeline.executor import Executor, ExecutorError, run_tasks

    ex = Executor(workers=2) if where == "local pool" else Executor(kind="dask", scheduler=cluster.scheduler_address)
    with pytest.raises(ExecutorError, match="a worker process died while running a task"):
        run_tasks(die, [(3,)], ex, tmp_path)
