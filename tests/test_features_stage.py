"""`pipeline features` end to end on the tiny generated dataset."""

import json
import shutil

import duckdb
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from features.windows import FEATURE_SCHEMA_VERSION
from pipeline import layout
from pipeline.cli import main


@pytest.fixture(scope="module")
def featured(tiny_dataset, tmp_path_factory):
    src, _ = tiny_dataset
    root = tmp_path_factory.mktemp("feat") / "data"
    shutil.copytree(src, root)
    assert main(["features", "--data", str(root), "--method", "dis", "--report"]) == 0
    return root


def test_windows_table_is_readable_everywhere(featured):
    path = featured / "features" / "dis" / "windows.parquet"
    meta = pq.read_schema(path).metadata
    assert meta[b"roadvib_schema"] == layout.WINDOWS.schema.encode() == FEATURE_SCHEMA_VERSION.encode()
    w = pd.read_parquet(path)
    for col in ("drive_id", "split", "t_start", "t_end", "label", "rms", "peak", "crest", "kurtosis",
                "skewness", "dom_freq", "centroid", "band_low", "band_mid", "band_high", "wk_rms",
                "pitch_rate_rms", "trace_00", "imu_rms", "imu_wk_rms", "imu_trace_63"):
        assert col in w, col
    assert set(w.label) <= {"smooth", "rough", "bump", "pothole"}
    assert set(w.split) == {"train", "val", "test"}
    assert np.isfinite(w.select_dtypes("number").to_numpy()).all()
    assert duckdb.sql(f"select count(*) from '{path}'").fetchall()[0][0] == len(w)
    # 6 s drives, 2 s windows every 0.5 s: 9 windows each
    assert len(w) == 3 * 9


def test_fidelity_and_figures_are_written(featured):
    fdir = featured / "features" / "dis"
    fid = json.loads((fdir / "fidelity.json").read_text())
    s = fid["summary"]["camera_mount"]
    assert abs(s["lag_s"]) <= 0.2
    # The summary is recomputed from the files written: the accel trace and the IMU.
    from features.fidelity import fidelity
    from pipeline.features import FIDELITY_BAND, MAX_LAG_S

    acc = layout.ACCEL.read(featured, method="dis", drive_id="drive_00002")
    imu = layout.IMU.read(featured, drive_id="drive_00002")
    again = fidelity(acc.t.to_numpy(), acc.a_z.to_numpy(), 30.0, imu.t.to_numpy(), imu.cam_acc_z.to_numpy(),
                     FIDELITY_BAND, MAX_LAG_S)
    assert again["r"] == pytest.approx(s["r"], abs=1e-12) and again["lag_s"] == pytest.approx(s["lag_s"])
    # ... and it measures something: on the val drive (the test drive's 6 s at 160x120 is
    # read poorly, r ~0.1-0.2), the same trace one second late correlates far worse.
    acc = layout.ACCEL.read(featured, method="dis", drive_id="drive_00001")
    imu = layout.IMU.read(featured, drive_id="drive_00001")
    on_time, late = (fidelity(acc.t.to_numpy() + shift, acc.a_z.to_numpy(), 30.0, imu.t.to_numpy(),
                              imu.cam_acc_z.to_numpy(), FIDELITY_BAND, MAX_LAG_S) for shift in (0.0, 1.0))
    assert on_time["r"] > 0.6
    assert late["r"] < on_time["r"] - 0.3
    assert fid["test_drives"] == ["drive_00002"]
    assert (fdir / "fig3_timeline.png").stat().st_size > 10_000
    assert (fdir / "fig4_spectrum.png").stat().st_size > 10_000
    cal = json.loads((fdir / "calibration.json").read_text())
    assert cal["fitted_on"] == ["drive_00000"]


def test_camera_pitch_rate_tracks_the_gyro_even_on_tiny_drives(featured):
    """At 160x120 and 6 s the calibrated a_z is weak, but the rotation flow is not."""
    from features.signal import bandpass, resample_to

    for did in ("drive_00000", "drive_00001", "drive_00002"):
        acc = pd.read_parquet(featured / "features" / "dis" / "accel" / f"{did}.parquet")
        imu = pd.read_parquet(featured / "drives" / did / "imu.parquet")
        t = acc.t.to_numpy()
        est = bandpass(acc.pitch_rate.to_numpy(), 30, 0.5, 8)
        gyro = resample_to(t, imu.t.to_numpy(), bandpass(imu.gyro_y.to_numpy(), 200, 0.5, 8), 30)
        keep = (t > 1) & (t < t[-1] - 1)
        assert np.corrcoef(est[keep], gyro[keep])[0, 1] > 0.7, did


def test_rerun_reuses_the_motion(featured):
    m = featured / "features" / "dis" / "motion" / "drive_00000.parquet"
    before = m.stat().st_mtime_ns
    assert main(["features", "--data", str(featured), "--method", "dis"]) == 0
    assert m.stat().st_mtime_ns == before


def test_paper_method_runs_in_pixels(featured):
    assert main(["features", "--data", str(featured), "--method", "paper"]) == 0
    fid = json.loads((featured / "features" / "paper" / "fidelity.json").read_text())
    assert fid["units"] == "px/s^2"
    assert fid["summary"]["camera_mount"]["amplitude_err_pct"] is None


def test_missing_dataset_and_unknown_method_are_clear_errors(tmp_path, capsys):
    assert main(["features", "--data", str(tmp_path)]) == 2
    assert "no dataset here" in capsys.readouterr().err
    assert main(["features", "--data", str(tmp_path), "--method", "magic"]) == 2
    assert "unknown method" in capsys.readouterr().err


def test_sigkill_mid_run_then_rerun_gives_the_same_features(featured, tiny_dataset, tmp_path, dead_pid):
    import os
    import signal
    import subprocess
    import sys
    import time

    from conftest import temp_name

    src, _ = tiny_dataset
    target = tmp_path / "killed"
    shutil.copytree(src, target)
    motion = target / "features" / "dis" / "motion"
    cmd = [sys.executable, "-m", "pipeline", "features", "--data", str(target), "--method", "dis"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and not (motion / "drive_00000.parquet").exists():
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the first drive's motion is written, the second is being made
    proc.wait()
    assert sorted(p.name for p in motion.iterdir() if not p.name.startswith(".")) == ["drive_00000.parquet"]
    assert not (target / "features" / "dis" / "windows.parquet").exists(), "windows are written last"
    assert main(["validate", str(target)]) == 1, "an interrupted features run is reported"
    # What a kill inside a Parquet write leaves (the window is too short to hit reliably).
    half = motion / temp_name("drive_00001.parquet", dead_pid)
    half.write_bytes(b"PAR1 half a file")
    assert subprocess.run(cmd, capture_output=True).returncode == 0
    assert not half.exists()
    assert main(["validate", str(target)]) == 0
    for name in ("motion/drive_00000.parquet", "motion/drive_00001.parquet", "motion/drive_00002.parquet",
                 "accel/drive_00002.parquet", "windows.parquet"):
        pd.testing.assert_frame_equal(pd.read_parquet(featured / "features" / "dis" / name),
                                      pd.read_parquet(target / "features" / "dis" / name))


def test_a_setting_added_at_its_old_value_keeps_the_motion_identity(monkeypatch):
    """Cached motion stays valid when MotionConfig gains a setting that is off
    (MOTION_FIELDS_UNHASHED, here min_point_texture as it was under motion model 12); turning
    it on, or changing any other setting, is another identity. Once the model version moves
    (the list is empty), the setting counts at every value."""
    import dataclasses
    import hashlib

    from features.extract import METHODS
    from features.motion import MOTION_FIELDS_ADDED, MOTION_FIELDS_UNHASHED, MOTION_MODEL_VERSION, MotionConfig
    from pipeline import features as features_stage
    from pipeline.features import motion_identity

    method, off = METHODS["dis"], MotionConfig(min_point_texture=MOTION_FIELDS_ADDED["min_point_texture"])
    on = dataclasses.replace(off, min_point_texture=0.1)

    off_fields = ("aperture_weights",)  # added switched off: left out of these configs' identity

    def formula(c, leave_out=off_fields):
        motion = {k: v for k, v in dataclasses.asdict(c).items() if k not in leave_out}
        text = json.dumps({"method": dataclasses.asdict(method), "motion": motion, "model": MOTION_MODEL_VERSION,
                           "schema": layout.MOTION.schema, "video": "abc"}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    # motion model 15 counts every setting but the far field's, the matched-scale statistic's and
    # the held photometric step's as first guess and the aperture refit's, each left out at its old
    # value; the far field's flow method (far_flow, MOTION_FIELDS_NEEDS) also whenever the far
    # field is off, and photo_guides whenever the photometric check is
    assert MOTION_FIELDS_UNHASHED == ("far_field", "far_flow", "matched_corr", "photo_guides", "aperture_weights")
    assert MotionConfig().aperture_weights == MOTION_FIELDS_ADDED["aperture_weights"]  # off: left out by default
    unguided = MotionConfig(photo_guides=MOTION_FIELDS_ADDED["photo_guides"])
    assert motion_identity(method, unguided, "abc") == formula(unguided, ("photo_guides", *off_fields))
    assert motion_identity(method, unguided, "abc") != motion_identity(method, MotionConfig(), "abc")
    unchecked = MotionConfig(photo_check_s=0.0)
    assert motion_identity(method, unchecked, "abc") == formula(unchecked, ("photo_guides", *off_fields))
    weighed = MotionConfig(aperture_weights=True)
    assert motion_identity(method, weighed, "abc") == formula(weighed, ())
    assert motion_identity(method, weighed, "abc") != motion_identity(method, MotionConfig(), "abc")
    far_off = MotionConfig(far_field=MOTION_FIELDS_ADDED["far_field"])
    fields = ("far_field", "far_flow", *off_fields)
    assert motion_identity(method, far_off, "abc") == formula(far_off, fields)
    assert formula(far_off, fields) != formula(far_off, ("far_field", *off_fields))
    assert motion_identity(method, dataclasses.replace(far_off, far_flow="road"), "abc") == formula(far_off, fields)
    dense, lk = MotionConfig(far_flow=MOTION_FIELDS_ADDED["far_flow"]), MotionConfig(far_flow="lk")
    assert motion_identity(method, dense, "abc") == formula(dense, ("far_flow", *off_fields))
    assert motion_identity(method, lk, "abc") == formula(lk) != motion_identity(method, dense, "abc")
    point_for_point = MotionConfig(matched_corr=MOTION_FIELDS_ADDED["matched_corr"])
    assert motion_identity(method, point_for_point, "abc") == formula(point_for_point, ("matched_corr", *off_fields))
    assert motion_identity(method, point_for_point, "abc") != motion_identity(method, MotionConfig(), "abc")
    assert motion_identity(method, off, "abc") == formula(off) != formula(off, ("min_point_texture", *off_fields))
    monkeypatch.setattr(features_stage, "MOTION_FIELDS_UNHASHED", ("min_point_texture",))
    # The identity before the setting existed, for the default and for a prior switched off.
    for c in (off, dataclasses.replace(off, heave_prior_mps=0.0)):
        assert motion_identity(method, c, "abc") == formula(c, ("min_point_texture",))
    assert motion_identity(method, on, "abc") == formula(on, ())
    assert len({motion_identity(method, c, "abc") for c in (off, on, dataclasses.replace(off, grid_step_px=6))}) == 3
    assert motion_identity(method, off, "abd") != motion_identity(method, off, "abc")


