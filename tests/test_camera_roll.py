"""The camera roll in the score's camera choice (--roll, estimated, the card's) and in a
dataset's mounts."""

import pandas as pd
import pytest

from features.horizon import TiltEstimate
from features.motion import Intrinsics, Mount
from features.video import VideoInfo
from pipeline.camera_setup import CameraOptions, choose_camera, known_camera, with_tilt
from pipeline.cli import main
from pipeline.config import ConfigError
from pipeline.dataset import mount_of
from pipeline.io import InputError

CARD_K = Intrinsics.from_fov(320, 240, 60.0)
CARD_MOUNT = Mount(height_m=1.5, tilt_deg=8.0, lever_m=2.4)
INFO = VideoInfo(path=None, fps=25.0, width=640, height=360, n_frames=500)


def _estimate(roll, roll_reliable=True, roll_why=""):
    return TiltEstimate(tilt_deg=5.5, horizon_row_px=150.0, spread_deg=0.5, n_pairs=100, reliable=True,
                        roll_deg=roll, roll_spread_deg=1.0, roll_n_pairs=90, roll_reliable=roll_reliable,
                        roll_why=roll_why, roll_used_deg=roll if roll_reliable else 0.0)


def test_an_estimated_roll_is_used_and_recorded():
    base = choose_camera(CameraOptions(), INFO, CARD_K, CARD_MOUNT, gps=False)
    assert base.sources["roll_deg"] == "model card" and base.given_roll is None
    got = with_tilt(base, _estimate(-6.25))
    assert (got.mount.roll_deg, got.mount.tilt_deg) == (-6.25, 5.5)
    assert got.record()["roll_deg"] == {"value": -6.25, "source": "estimated"}
    assert not any("roll" in w for w in got.warnings)


def test_an_unreliable_or_impossible_roll_keeps_the_cards_with_the_reason():
    base = choose_camera(CameraOptions(), INFO, CARD_K, CARD_MOUNT, gps=False)
    weak = with_tilt(base, _estimate(3.0, False, "per-pair rolls too scattered"))
    assert weak.mount.roll_deg == 0.0 and weak.sources["roll_deg"] == "model card"
    assert weak.mount.tilt_deg == 5.5  # the tilt is still taken
    assert "per-pair rolls too scattered" in weak.warnings[0] and "--roll" in weak.warnings[0]
    odd = with_tilt(base, _estimate(35.0))
    assert odd.mount.roll_deg == 0.0 and "no road camera's roll" in odd.warnings[0]


def test_a_given_roll_is_kept_and_passed_to_the_tilt():
    given = choose_camera(CameraOptions(roll_deg=4.0, tilt_deg=7.0), INFO, CARD_K, CARD_MOUNT, gps=False)
    assert given.given_roll == 4.0 and given.sources["roll_deg"] == "given"
    after = with_tilt(given, _estimate(-2.0))
    assert (after.mount.roll_deg, after.mount.tilt_deg) == (4.0, 7.0)  # neither given value is replaced
    known = known_camera(CARD_K, Mount(1.2, 6.0, 2.0, roll_deg=-3.0))
    assert known.record()["roll_deg"] == {"value": -3.0, "source": "given"}


def test_roll_out_of_range_is_one_line_error(capsys, tmp_path):
    with pytest.raises((InputError, ConfigError), match="--roll"):
        CameraOptions(roll_deg=25.0).check()
    video = tmp_path / "v.mp4"
    video.write_bytes(b"")
    assert main(["score", str(video), "--out", str(tmp_path / "o"), "--roll", "-21"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "--roll" in err[0]


def test_a_manifest_mount_takes_its_roll_and_old_ones_are_level():
    row = pd.Series({"cam_height_m": 1.3, "cam_tilt_deg": 6.0, "cam_lever_m": 2.0, "cam_roll_deg": -4.5})
    assert mount_of(row) == Mount(1.3, 6.0, 2.0, roll_deg=-4.5)
    assert mount_of(row.drop("cam_roll_deg")).roll_deg == 0.0
    assert mount_of(row.replace(-4.5, float("nan"))).roll_deg == 0.0
