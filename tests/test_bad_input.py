"""Damaged dataset files: each is a clear one-line error naming its path, or a documented
handling, and no earlier result is overwritten."""

import re
import shutil

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from conftest import remux_index_first

from features.signal import fill_gaps
from pipeline import layout
from pipeline.cli import main


@pytest.fixture(scope="module")
def featured_copy(featured_tiny):
    return featured_tiny


@pytest.fixture
def data(featured_data):
    return featured_data


def outputs(root):
    return {p: p.stat().st_mtime_ns for p in sorted((root / "features" / "dis").rglob("*")) if p.is_file()}


def fails_clearly(capsys, argv, *needles):
    assert main(argv) == 2
    err = capsys.readouterr().err
    errors = re.findall(r"error: [^\r\n]*", err)  # among the progress bar's lines
    assert len(errors) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in err, err


def truncate(path, keep=0.5):
    path.write_bytes(path.read_bytes()[: int(path.stat().st_size * keep)])


@pytest.mark.parametrize("damage, needle", [
    (lambda r: truncate(layout.drive_dir(r, "drive_00001") / "imu.parquet"), "imu.parquet: not a readable Parquet"),
    (lambda r: (layout.drive_dir(r, "drive_00002") / "events.parquet").write_bytes(b"PAR1garbagePAR1"),
     "events.parquet: not a readable Parquet"),
    (lambda r: truncate(layout.DRIVES.at(r)), "drives.parquet: not a readable Parquet"),
    (lambda r: pq.write_table(pa.table({"t": [0.0, 1.0]}), layout.drive_dir(r, "drive_00000") / "imu.parquet"),
     "imu.parquet: schema unknown, expected imu/1"),
    (lambda r: (layout.INFO.at(r)).write_text("{ not json"), "info.json"),
])
def test_a_damaged_dataset_file_stops_features_and_keeps_the_old_outputs(data, capsys, damage, needle):
    before = outputs(data)
    damage(data)
    fails_clearly(capsys, ["features", "--data", str(data)], needle)
    assert outputs(data) == before


@pytest.mark.parametrize("index_first, needle", [
    # Both are caught by the fingerprint check before any flow is computed.
    (False, "drive_00001/video.mp4: not a readable video"),  # the index was cut off
    (True, "frames, the manifest says 180 (cut or replaced?)"),  # how many survive depends on the encoding
])
def test_a_truncated_dataset_video_is_refused_not_half_used(data, tmp_path, capsys, index_first, needle):
    video = layout.drive_dir(data, "drive_00001") / "video.mp4"
    if index_first:
        remux_index_first(video, tmp_path / "v.mp4")
        shutil.move(tmp_path / "v.mp4", video)
    truncate(video, 0.6)
    shutil.rmtree(data / "features")  # the cached motion would otherwise be reused
    fails_clearly(capsys, ["features", "--data", str(data)], needle)


def test_a_corrupt_motion_cache_is_recomputed(data):
    cache = data / "features" / "dis" / "motion" / "drive_00000.parquet"
    good = pd.read_parquet(cache)
    truncate(cache)
    assert main(["features", "--data", str(data)]) == 0
    pd.testing.assert_frame_equal(pd.read_parquet(cache), good)


def test_a_corrupt_windows_table_stops_training(data, tmp_path, capsys):
    truncate(data / "features" / "dis" / "windows.parquet")
    fails_clearly(capsys, ["train", "--data", str(data), "--out", str(tmp_path / "model")],
                  "windows.parquet: missing or unreadable (run `pipeline features")
    assert not (tmp_path / "model").exists()


def set_imu(root, did, edit):
    path = layout.drive_dir(root, did) / "imu.parquet"
    table = pq.read_table(path)
    df = edit(table.to_pandas())
    pq.write_table(pa.Table.from_pandas(df, preserve_index=False).replace_schema_metadata(table.schema.metadata),
                   path)


def test_dropped_imu_samples_are_interpolated(data, featured_copy):
    def drop(df):
        df.loc[[100, 101, 500], "cam_acc_z"] = np.nan
        df.loc[700, "gyro_y"] = np.inf
        return df

    set_imu(data, "drive_00000", drop)
    assert main(["features", "--data", str(data)]) == 0
    w = pd.read_parquet(data / "features" / "dis" / "windows.parquet")
    ref = pd.read_parquet(featured_copy / "features" / "dis" / "windows.parquet")
    assert np.isfinite(w.select_dtypes("number").to_numpy()).all()
    # Three lost samples of 1200 barely move the IMU features of that drive.
    np.testing.assert_allclose(w.imu_rms, ref.imu_rms, rtol=0.02)


def test_a_long_imu_dropout_is_refused_with_its_time(data, capsys):
    before = outputs(data)
    set_imu(data, "drive_00002", lambda df: df.assign(cam_acc_z=df.cam_acc_z.where((df.t < 2) | (df.t > 2.5))))
    fails_clearly(capsys, ["features", "--data", str(data)],
                  "drive_00002/imu.parquet: column cam_acc_z has no finite value for 0.51", "t = 2.00 s")
    assert outputs(data) == before


def test_imu_time_must_increase(data, capsys):
    set_imu(data, "drive_00001", lambda df: df.assign(t=df.t.where(df.index != 50, 0.0)))
    fails_clearly(capsys, ["features", "--data", str(data)], "column t must be finite and strictly increasing")


def test_fill_gaps_measures_each_gap_between_good_samples():
    t = np.arange(400) / 200.0
    x = np.sin(t * 20)
    y = x.copy()
    y[5] = np.nan  # one lost sample: a 0.01 s gap
    y[20:26] = np.nan  # six: 0.035 s
    filled, gap, start = fill_gaps(t, y, 0.02)
    assert abs(filled[5] - (x[4] + x[6]) / 2) < 1e-12
    assert np.isnan(filled[20:26]).all() and np.isfinite(np.delete(filled, range(20, 26))).all()
    assert gap == pytest.approx(0.035) and start == pytest.approx(t[19])
    assert fill_gaps(t, x, 0.02)[1] == 0.0
    # 9 lost samples at 200 Hz are exactly a 0.05 s gap, inside or at either end.
    for lost in (slice(100, 109), slice(0, 9), slice(391, 400)):
        y = x.copy()
        y[lost] = np.nan
        filled, gap, _ = fill_gaps(t, y, 0.05)
        assert gap == pytest.approx(0.05) and np.isfinite(filled).all(), lost
        y[lost.start + 9 if lost.start < 391 else 390] = np.nan  # one more is too many
        assert fill_gaps(t, y, 0.05)[1] == pytest.approx(0.055)


def test_windows_carry_their_calibration_and_train_insists_on_it(data, tmp_path, capsys):
    import json

    path = data / "features" / "dis" / "windows.parquet"
    table = pq.read_table(path)
    meta = dict(table.schema.metadata)
    saved = json.loads(meta[b"calibration"])
    on_disk = json.loads((data / "features" / "dis" / "calibration.json").read_text())
    assert on_disk.pop("schema") == layout.CALIBRATION.schema and saved == on_disk
    del meta[b"calibration"]
    pq.write_table(table.replace_schema_metadata(meta), path)
    fails_clearly(capsys, ["train", "--data", str(data), "--out", str(tmp_path / "model")],
                  "no calibration in its metadata")
