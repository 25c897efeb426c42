"""`pipeline generate` with its default variety: drives differ in every sampled factor, and
each video is what its manifest row says."""

import json

import cv2
import numpy as np
import pandas as pd
import pytest

from features.video import container_info
from pipeline import layout
from pipeline.cli import main
from pipeline.config import GenerateConfig
from pipeline.generate import plan_drives

SHORT = "[drive]\nduration_s = 6.0\n"


@pytest.fixture(scope="module")
def varied(tmp_path_factory):
    root = tmp_path_factory.mktemp("varied")
    (root / "short.toml").write_text(SHORT)
    out = root / "data"
    assert main(["-q", "generate", "--out", str(out), "--drives", "6", "--seed", "11", "--config",
                 str(root / "short.toml"), "--workers", "2"]) == 0
    return out


def test_six_default_drives_differ_in_every_factor(varied):
    d = pd.read_parquet(layout.DRIVES.at(varied))
    assert len(d) == 6
    size = d.width.astype(str) + "x" + d.height.astype(str)
    for name, values in {"fps": d.fps, "size": size, "fovy_deg": d.fovy_deg, "cam_height_m": d.cam_height_m,
                         "cam_tilt_deg": d.cam_tilt_deg, "mass_kg": d.mass_kg, "bounce_hz": d.bounce_hz,
                         "surface": d.surface, "codec+crf": d.codec + d.crf.astype(str)}.items():
        assert values.nunique() >= 2, (name, list(values))
    assert d.vehicle.eq("sampled").all() and d.speed_mps.between(5, 30).all()


def test_each_video_matches_its_recorded_camera(varied):
    d = pd.read_parquet(layout.DRIVES.at(varied))
    for r in d.itertuples():
        path = layout.drive_dir(varied, r.drive_id) / r.video
        c = container_info(path)
        assert (c.width, c.height, c.n_frames) == (r.width, r.height, r.n_frames), r.drive_id
        assert c.fps == pytest.approx(r.fps), r.drive_id
        assert r.n_frames == round(6.0 * r.fps)
        cap = cv2.VideoCapture(str(path))
        ok, frame = cap.read()
        cap.release()
        assert ok and frame.shape[:2] == (r.height, r.width)
        # The centre focal length follows the recorded vertical field of view.
        assert r.fy == pytest.approx((r.height / 2) / np.tan(np.radians(r.fovy_deg) / 2))
        meta = json.loads(layout.DRIVE_META.at(varied, drive_id=r.drive_id).read_text())
        assert meta["fps"] == r.fps and meta["surface"] == r.surface and meta["crf"] == r.crf
    assert main(["-q", "validate", str(varied)]) == 0


def test_the_same_seed_plans_the_same_drives_and_more_drives_keep_them():
    cfg = GenerateConfig().check()
    a, b = plan_drives(cfg, 4, 3), plan_drives(cfg, 6, 3)
    assert a == b[:4]
    assert len({p.draw.camera for p in b}) == 6  # every drive its own camera


def test_presets_stay_available(tiny_dataset):
    """The conftest dataset turns variety off: three preset cars, one camera."""
    out, _ = tiny_dataset
    d = pd.read_parquet(layout.DRIVES.at(out))
    assert set(d.vehicle) <= {"sedan", "suv", "compact"}
    assert (d.width == 160).all() and (d.fps == 30).all() and (d.codec == "h264").all() and (d.k1 == 0).all()


def test_ranges_no_car_can_meet_are_one_line_before_anything_is_written(tmp_path, capsys):
    (tmp_path / "c.toml").write_text("[variety.vehicle]\nbounce_hz = [2.6, 3.0]\ntyre_stiffness = [80000.0, 90000.0]\n"
                                     "min_tyre_ratio = 10.0\n")
    out = tmp_path / "data"
    assert main(["generate", "--out", str(out), "--drives", "2", "--config", str(tmp_path / "c.toml")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: variety: ") and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()
