"""`pipeline generate` and `pipeline inspect` end to end, on tiny drives."""

import json
import os

import cv2
import duckdb
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from conftest import temp_name

from pipeline import layout
from pipeline.cli import main
from pipeline.dataset import InfoJson
from pipeline.generate import split_pattern
from sim.vehicle import G


@pytest.fixture(scope="module")
def dataset(tiny_dataset):
    return tiny_dataset


def test_layout_and_manifest(dataset):
    out, _ = dataset
    info = InfoJson.load(out)
    assert info.format_version == layout.DATASET_FORMAT and info.codebase_version == layout.package_version()
    drives = pd.read_parquet(layout.DRIVES.at(out))
    assert (drives.width == 160).all() and (drives.height == 120).all() and (drives.fps == 30).all()
    assert np.allclose(drives.fy, 60.0 / np.tan(np.radians(30.0)))
    assert info.classes == layout.CLASSES
    drives = pd.read_parquet(layout.DRIVES.at(out))
    assert {c for c, _ in layout.DRIVES.columns} <= set(drives.columns)
    assert sorted(drives.split) == ["test", "train", "val"]
    assert (drives.n_frames == 180).all()
    for did in drives.drive_id:
        d = layout.drive_dir(out, did)
        imu = pd.read_parquet(d / "imu.parquet")
        assert {"t", "acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z", "cam_acc_z"} <= set(imu)
        assert imu.acc_z.mean() == pytest.approx(G, abs=0.3)
        truth = pd.read_parquet(d / "truth.parquet")
        assert {"t", "frame", "x", "heave", "pitch", "roll", "speed", "travel_fl"} <= set(truth)
        events = pd.read_parquet(d / "events.parquet")
        assert {"label", "x_start", "x_end", "t_front", "t_rear", "severity", "tracks"} <= set(events)
        assert set(events.label) <= set(layout.EVENT_LABELS)
        meta = pq.read_schema(d / "imu.parquet").metadata
        assert meta[b"roadvib_schema"] == layout.IMU.schema.encode()
        cap = cv2.VideoCapture(str(d / info.video))
        assert cap.get(cv2.CAP_PROP_FPS) == 30
        n = 0
        while cap.read()[0]:
            n += 1
        assert n == 180
    # Every output is plain Parquet: DuckDB reads the whole dataset with one glob.
    rows = duckdb.sql(f"select count(*) from '{out}/drives/*/imu.parquet'").fetchall()[0][0]
    assert rows == 3 * 6 * 200


def test_rerun_with_same_arguments_skips_complete_drives(dataset, capsys):
    out, cfg = dataset
    video = layout.drive_dir(out, "drive_00000") / "video.mp4"
    before = video.stat().st_mtime_ns
    assert main(["generate", "--out", str(out), "--drives", "3", "--seed", "7", "--config", str(cfg)]) == 0
    assert video.stat().st_mtime_ns == before


def test_killed_run_is_finished_by_a_rerun(tmp_path, dataset, dead_pid):
    out, cfg = dataset
    copy = tmp_path / "copy"
    os.system(f"cp -r {out} {copy}")
    # What a kill leaves: a half-written temp folder, a drive folder without its
    # drive.json (impossible through the atomic rename, but a disk can lose it), and no
    # manifest. None of it may be taken for a complete drive.
    dead = copy / "drives" / temp_name("drive_00001", dead_pid)
    dead.mkdir()
    (dead / "imu.parquet").write_bytes(b"partial")
    live = copy / "drives" / temp_name("drive_00001", os.getpid())  # another run, still going
    live.mkdir()
    layout.DRIVE_META.at(copy, drive_id="drive_00002").unlink()
    (layout.INFO.at(copy)).unlink()
    (layout.DRIVES.at(copy)).unlink()
    keep = (layout.drive_dir(copy, "drive_00000") / "video.mp4").stat().st_mtime_ns
    assert main(["generate", "--out", str(copy), "--drives", "3", "--seed", "7", "--config", str(cfg)]) == 0
    assert (layout.drive_dir(copy, "drive_00000") / "video.mp4").stat().st_mtime_ns == keep
    assert not dead.exists() and live.exists(), "a killed run's temp goes, a live one's stays"
    assert layout.DRIVE_META.at(copy, drive_id="drive_00002").is_file()
    stale = [p.name for p in (copy / "drives").iterdir() if p.name.startswith(".stale-drive_00002")]
    assert len(stale) == 1, "the damaged folder is kept aside, not deleted"
    a = pd.read_parquet(layout.drive_dir(out, "drive_00002") / "imu.parquet")
    b = pd.read_parquet(layout.drive_dir(copy, "drive_00002") / "imu.parquet")
    pd.testing.assert_frame_equal(a, b)
    assert len(pd.read_parquet(layout.DRIVES.at(copy))) == 3


def test_other_settings_on_the_same_folder_are_refused(dataset, capsys):
    out, cfg = dataset
    assert main(["generate", "--out", str(out), "--drives", "3", "--seed", "8", "--config", str(cfg)]) == 2
    assert "other settings" in capsys.readouterr().err
    assert json.loads((layout.INFO.at(out)).read_text())["seed"] == 7


def test_inspect_writes_a_png(dataset, tmp_path):
    out, _ = dataset
    png = tmp_path / "look.png"
    assert main(["inspect", str(layout.drive_dir(out, "drive_00000")), "--out", str(png)]) == 0
    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] > 500


def test_inspect_of_a_missing_drive_is_a_clear_error(tmp_path, capsys):
    assert main(["inspect", str(tmp_path / "nope")]) == 2
    assert "not a complete drive folder" in capsys.readouterr().err


def test_split_pattern_covers_every_split_early_and_matches_fractions():
    p = split_pattern(0.15, 0.15)
    assert p[:3] == ["train", "val", "test"]
    assert p.count("val") == 3 and p.count("test") == 3 and p.count("train") == 14
    assert "test" not in split_pattern(0.2, 0.0)


def test_validate_passes_a_whole_dataset_and_names_each_problem(dataset, tmp_path, capsys, dead_pid):
    out, _ = dataset
    assert main(["validate", str(out)]) == 0
    assert "valid, 3 drives" in capsys.readouterr().out
    copy = tmp_path / "broken"
    os.system(f"cp -r {out} {copy}")
    imu = layout.drive_dir(copy, "drive_00000") / "imu.parquet"
    imu.write_bytes(imu.read_bytes()[:100])  # truncated
    (layout.drive_dir(copy, "drive_00001") / "video.mp4").unlink()
    (copy / "drives" / "drive_00099").mkdir()
    (copy / "drives" / temp_name("drive_00002", dead_pid)).mkdir()
    assert main(["validate", str(copy)]) == 1
    report = capsys.readouterr().out
    assert f"{imu}: not a readable Parquet file" in report
    assert "drive_00001/video.mp4: missing" in report
    assert "drive_00099: a drive folder the manifest does not list" in report
    assert f"{temp_name('drive_00002', dead_pid)}: left half-written by an interrupted run" in report
    assert "4 problem(s)" in report


def test_sigkill_mid_run_then_rerun_gives_the_same_dataset(dataset, tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out, cfg = dataset
    target = tmp_path / "killed"
    cmd = [sys.executable, "-m", "pipeline", "generate", "--out", str(target), "--drives", "3", "--seed", "7",
           "--config", str(cfg)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and not layout.drive_dir(target, "drive_00000").exists():
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)  # mid-run: the first drive is done, the second is being written
    proc.wait()
    assert not (layout.INFO.at(target)).exists(), "the manifest is written last"
    assert subprocess.run(cmd, capture_output=True).returncode == 0
    assert main(["validate", str(target)]) == 0
    for did in ("drive_00000", "drive_00001", "drive_00002"):
        for table in (layout.IMU, layout.TRUTH, layout.EVENTS):
            pd.testing.assert_frame_equal(pd.read_parquet(table.at(out, drive_id=did)),
                                          pd.read_parquet(table.at(target, drive_id=did)))
    assert sorted(p.name for p in (target / "drives").iterdir() if not p.name.startswith(".stale")) == \
        ["drive_00000", "drive_00001", "drive_00002"]
