"""Scoring with a camera description and a GPS track: calibration.json, events with
positions, GeoJSON, the map; the height from GPS speed; many videos in one call."""

import json
import math
import shutil

import numpy as np
import pandas as pd
import pytest

from features.motion import Intrinsics, Mount, RoadPlane, grid, scale_translation
from features.video import VideoInfo
from pipeline import layout
from pipeline.camera_setup import CameraOptions, choose_camera, height_factor
from pipeline.cli import main
from pipeline.geodesy import to_latlon, to_local
from pipeline.mapping import CODEC_LIMITED, event_positions, track_pieces

CARD_K = Intrinsics.from_fov(320, 240, 60.0)
CARD_MOUNT = Mount(height_m=1.5, tilt_deg=8.0, lever_m=2.4)


def _info(w=640, h=360):
    return VideoInfo(path=None, fps=25.0, width=w, height=h, n_frames=500)


def test_road_plane_flow_depends_on_translation_over_height_only():
    """Why the camera height can be found from GPS speed: the flow of translation t seen
    from height h is that of k t from k h, so every fitted translation scales with h."""
    k = Intrinsics.from_fov(320, 240, 60.0)
    pts = grid(320, 240, 16, 150, 240)
    p = np.array([0.004, 0.002, -0.001, 0.01, 0.8, 0.05])
    low, high = RoadPlane(pts, k, Mount(1.2, 8.0)), RoadPlane(pts, k, Mount(1.8, 8.0))
    scaled = p.copy()
    scaled[3:] *= 1.8 / 1.2
    np.testing.assert_allclose(high.flow(scaled), low.flow(p), atol=1e-9)
    assert np.abs(high.flow(p) - low.flow(p)).max() > 0.5  # the height matters otherwise
    motion = pd.DataFrame({c: [1.0] for c in ("heave", "forward", "lateral", "heave_fit", "heave_sd", "pitch")})
    out = scale_translation(motion, 1.5)
    assert out.forward[0] == 1.5 and out.heave_sd[0] == 1.5 and out.pitch[0] == 1.0


def test_camera_choice_records_what_was_given_and_what_was_assumed():
    c = choose_camera(CameraOptions(fov_deg=100.0, height_m=1.2), _info(), CARD_K, CARD_MOUNT, gps=False)
    rec = c.record()
    assert rec["fov_h_deg"] == {"value": 100.0, "source": "given"}
    assert rec["camera_height_m"] == {"value": 1.2, "source": "given"}
    assert rec["tilt_deg"]["source"] == "model card" and rec["tilt_deg"]["value"] == 8.0
    assert rec["warnings"] == ["camera not fully described: assumed no lens distortion; give --k1/--lens"]
    assert rec["tilt_deg"]["source"] == "model card"  # until score estimates it from the video (with_tilt)
    assert math.isclose(c.intrinsics.fx, 320 / math.tan(math.radians(50)), rel_tol=1e-9)
    # Nothing given, another frame shape: a default pinhole, warned about, the height left to GPS.
    c = choose_camera(CameraOptions(), _info(), CARD_K, CARD_MOUNT, gps=True)
    assert c.sources["fov_h_deg"] == "default" and c.intrinsics.k1 == 0
    assert len(c.warnings) == 1 and "field of view (default)" in c.warnings[0] and "high" not in c.warnings[0]
    # A distortion alone describes the lens, not the field of view.
    c = choose_camera(CameraOptions(k1=-0.2), _info(), CARD_K, CARD_MOUNT, gps=True)
    assert (c.sources["lens"], c.sources["fov_h_deg"], c.intrinsics.k1) == ("given", "default", -0.2)
    assert "field of view" in c.warnings[0]
    # The card's own frame shape: its intrinsics, rescaled.
    c = choose_camera(CameraOptions(), _info(640, 480), CARD_K, CARD_MOUNT, gps=False)
    assert c.sources["fov_h_deg"] == "model card" and math.isclose(c.intrinsics.fy, 2 * CARD_K.fy)
    wide = choose_camera(CameraOptions(lens="wide-dashcam"), _info(), CARD_K, CARD_MOUNT, gps=False)
    assert wide.intrinsics.k1 < -0.05 and wide.sources["lens"] == wide.sources["fov_h_deg"] == "given"


def test_height_factor_is_gps_over_camera_speed_where_both_move():
    rng = np.random.default_rng(0)
    cam = np.full(400, 10.0) + rng.normal(0, 0.3, 400)
    gps = 1.25 * cam + rng.normal(0, 0.2, 400)
    usable = np.ones(400, bool)
    factor, _ = height_factor(cam, gps, usable, 0.05)
    assert factor == pytest.approx(1.25, rel=0.02)
    slow = np.full(400, 1.0)
    assert height_factor(slow, slow, usable, 0.05)[0] is None  # parked: nothing to compare
    assert height_factor(cam[:40], gps[:40], usable[:40], 0.05)[0] is None  # 2 s: too short
    lost = cam * rng.uniform(0.3, 1.0, 400)  # a flow that keeps losing the road reads speeds all over
    factor, why = height_factor(lost, gps, usable, 0.05)
    assert factor is None and "does not follow" in why


def _straight_track(n, speed=10.0, hz=20.0, lat0=52.0, lon0=5.0):
    t = (np.arange(n) + 0.5) / hz
    return t, *to_latlon(np.zeros(n), speed * t, lat0, lon0)


def test_track_pieces_follow_the_condition_and_the_100_m_rule():
    n = 600  # 30 s at 20 Hz, 10 m/s north: 300 m
    t, lat, lon = _straight_track(n)
    label = np.full(n, "smooth", dtype=object)
    label[(t >= 10) & (t < 15)] = "rough"
    label[(t >= 20) & (t < 21)] = layout.UNKNOWN
    # The codec hid the motion over 24-28 s, and over 13-14 s inside the rough stretch.
    coarse = ((t >= 24) & (t < 28)) | ((t >= 13) & (t < 14))
    steps = pd.DataFrame({"t": t, "label": label, "iri_m_km": np.where(label == "rough", 6.0, 1.0),
                          "codec_limited": coarse})
    events = pd.DataFrame({"t_s": [5.0, 12.0, np.nan], "start_s": [4.9, 11.9, 10.0], "end_s": [5.1, 12.1, 15.0],
                           "label": ["bump", "pothole", "rough"]})
    pieces = track_pieces(steps, events, lat, lon)
    assert pieces.length_m.max() <= 100.0 + 0.6  # one step is 0.5 m
    rough = pieces[pieces.condition == "rough"]
    assert len(rough) == 1 and rough.length_m.iloc[0] == pytest.approx(50, abs=1) and rough.iri_m_km.iloc[0] == 6
    assert rough.potholes.iloc[0] == 1 and pieces.bumps.sum() == 1 and pieces.potholes.sum() == 1
    assert (pieces.condition == layout.UNKNOWN).sum() == 1
    # Read smooth there is not measured; read rough there stands (the codec adds no motion).
    hidden = pieces[pieces.condition == CODEC_LIMITED]
    assert len(hidden) == 1 and hidden.length_m.iloc[0] == pytest.approx(40, abs=1)
    assert hidden.start_s.iloc[0] == pytest.approx(24, abs=0.06)
    assert pieces.length_m.sum() == pytest.approx(300 - 0.5, abs=1)
    placed = event_positions(events, lat, lon, t)
    east, north = to_local(placed.lat.to_numpy(), placed.lon.to_numpy(), 52.0, 5.0)
    np.testing.assert_allclose(north, [50.0, 120.0, 100.0], atol=0.01)  # a rough stretch sits at its start
    np.testing.assert_allclose(east, 0.0, atol=0.01)


@pytest.fixture(scope="module")
def drive_with_track(featured_tiny):
    """A tiny generated drive's video, its GPS track and its truth."""
    did = "drive_00002"
    folder = layout.drive_dir(featured_tiny, did)
    row = pd.read_parquet(layout.DRIVES.at(featured_tiny)).set_index("drive_id").loc[did]
    return folder / "video.mp4", folder / "track.gpx", row, folder


def test_score_with_gps_places_events_on_the_track_and_writes_the_map(drive_with_track, tmp_path):
    video, track, row, folder = drive_with_track
    out = tmp_path / "scored"
    hfov = math.degrees(2 * math.atan(row.width / 2 / row.fx))
    assert main(["-q", "score", str(video), "--out", str(out), "--gps", str(track), "--fov", f"{hfov:.4f}",
                 "--tilt", str(row.cam_tilt_deg), "--threshold", "0.05"]) == 0
    names = {p.name for p in out.iterdir() if not p.name.startswith(".")}
    assert {"events.geojson", "track.geojson", "map.png", "calibration.json"} <= names
    cal = json.loads((out / "calibration.json").read_text())
    assert cal["gps"]["alignment"] == "first_fix" and cal["gps"]["coverage"] > 0.9
    assert cal["gps"]["rules_speed_share"] > 0.9  # the simulated receiver reports its speed
    height = cal["camera"]["camera_height_m"]
    assert height["source"] == "estimated"
    assert height["value"] == pytest.approx(row.cam_height_m, rel=0.15)  # the camera's speed is biased a few %
    events = pd.read_csv(out / "events.csv")
    gps = pd.read_parquet(folder / "gps.parquet")
    track_json = json.loads((out / "track.geojson").read_text())
    assert track_json["type"] == "FeatureCollection" and len(track_json["features"]) >= 1
    lon, lat = np.array(track_json["features"][0]["geometry"]["coordinates"]).T
    e, n = to_local(lat, lon, gps.true_lat.iloc[0], gps.true_lon.iloc[0])
    e_true, n_true = to_local(gps.true_lat.to_numpy(), gps.true_lon.to_numpy(), gps.true_lat.iloc[0],
                              gps.true_lon.iloc[0])
    # The scored line runs along the true track, within the receiver's noise.
    d = np.hypot(e[:, None] - e_true[None], n[:, None] - n_true[None]).min(axis=1)
    assert np.median(d) < 4 * max(float(json.loads((folder / "drive.json").read_text())["gps"]["noise_m"]), 1.0)
    placed = json.loads((out / "events.geojson").read_text())["features"]
    assert len(placed) == int(np.isfinite(events.lat).sum())
    for f in placed:
        assert f["properties"]["label"] in layout.EVENT_LABELS and len(f["geometry"]["coordinates"]) == 2


def test_a_track_that_misses_the_video_is_one_error_line_before_any_work(drive_with_track, tmp_path, capsys):
    video, _, _, _ = drive_with_track
    csv = tmp_path / "late.csv"
    t = np.arange(1000.0, 1010.0)
    pd.DataFrame({"t": t, "lat": 52.0 + t * 1e-6, "lon": 5.0}).to_csv(csv, index=False)
    out = tmp_path / "scored"
    assert main(["-q", "score", str(video), "--out", str(out), "--gps", str(csv)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "does not overlap" in err[0]
    assert not out.exists() or not any(p.suffix == ".parquet" for p in out.iterdir())


@pytest.mark.parametrize("argv, what", [(["--lens", "fisheye"], "--lens"), (["--fov", "400"], "--fov"),
                                        (["--camera-height", "-1"], "--camera-height")])
def test_bad_camera_options_are_one_error_line(drive_with_track, tmp_path, capsys, argv, what):
    video, _, _, _ = drive_with_track
    assert main(["-q", "score", str(video), "--out", str(tmp_path / "o"), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and what in err[0]


def test_a_folder_of_videos_scores_each_records_failures_and_resumes(drive_with_track, tmp_path, capsys):
    video, track, _, _ = drive_with_track
    src = tmp_path / "dashcam"
    (src / "100").mkdir(parents=True)
    (src / "101").mkdir()
    shutil.copy(video, src / "100" / "CLIP.mp4")
    shutil.copy(track, src / "100" / "CLIP.gpx")
    shutil.copy(video, src / "101" / "CLIP.mp4")  # same stem, no track
    (src / "101" / "BROKEN.mp4").write_bytes(b"not a video at all")
    out = tmp_path / "batch"
    assert main(["-q", "score", str(src), "--out", str(out)]) == 1  # one of three failed
    summary = pd.read_csv(out / "summary.csv")
    assert tuple(summary.columns) == tuple(c for c, _ in layout.BATCH_SUMMARY.columns)
    status = dict(zip(summary.video.map(lambda p: p.split("dashcam/")[1]), summary.status, strict=True))
    assert status == {"100/CLIP.mp4": "scored", "101/BROKEN.mp4": "failed", "101/CLIP.mp4": "scored"}
    assert summary.set_index("status").loc["failed", "error"].startswith(str(src / "101" / "BROKEN.mp4"))
    assert (out / "100_CLIP" / "events.geojson").is_file() and not (out / "101_CLIP" / "events.geojson").exists()
    merged = json.loads((out / "events.geojson").read_text())
    own = json.loads((out / "100_CLIP" / "events.geojson").read_text())
    assert len(merged["features"]) == len(own["features"])
    assert all(f["properties"]["video"] == str(src / "100" / "CLIP.mp4") and f["properties"]["out"] == "100_CLIP"
               for f in merged["features"])
    err = capsys.readouterr().err
    assert "camera not fully described" in err  # each video's warnings reach the user...
    assert summary.warnings.fillna("").str.contains("camera not fully described").sum() == 2  # ...and the summary
    assert main(["-q", "score", str(src), "--out", str(out)]) == 1  # the broken one still fails...
    again = pd.read_csv(out / "summary.csv")
    assert sorted(again.status) == ["already scored", "already scored", "failed"]  # ...the others are kept
    kept = again[again.status == "already scored"].set_index("out")
    first = summary[summary.status == "scored"].set_index("out")
    assert (kept.bumps == first.bumps).all() and (kept.duration_s.sub(first.duration_s).abs() < 0.06).all()


def test_one_video_with_a_gps_folder_or_an_offset_without_a_track_is_refused(drive_with_track, tmp_path, capsys):
    video, _, _, _ = drive_with_track
    for argv, needle in ((["--gps", str(tmp_path)], "is a folder"), (["--gps-offset", "2"], "no GPS track")):
        assert main(["-q", "score", str(video), "--out", str(tmp_path / "o"), *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and needle in err[0], err


def test_a_forced_rescore_without_gps_leaves_no_stale_map(drive_with_track, tmp_path):
    video, track, _, _ = drive_with_track
    out = tmp_path / "scored"
    assert main(["-q", "score", str(video), "--out", str(out), "--gps", str(track)]) == 0
    assert (out / "map.png").is_file()
    assert main(["-q", "score", str(video), "--out", str(out), "--force"]) == 0
    left = {p.name for p in out.iterdir() if not p.name.startswith(".")}
    assert not left & {"map.png", "events.geojson", "track.geojson"}, left
    assert pd.read_csv(out / "events.csv").lat.isna().all()


def test_the_tilt_is_estimated_from_the_video_when_not_given(drive_with_track, tmp_path):
    video, _, row, _ = drive_with_track
    out = tmp_path / "scored"
    hfov = math.degrees(2 * math.atan(row.width / 2 / row.fx))
    assert main(["-q", "score", str(video), "--out", str(out), "--fov", f"{hfov:.4f}", "--k1", "0"]) == 0
    tilt = json.loads((out / "calibration.json").read_text())["camera"]["tilt_deg"]
    assert tilt["source"] == "estimated" and tilt["value"] == pytest.approx(row.cam_tilt_deg, abs=1.0)


def test_a_phones_35mm_focal_length_tag_gives_the_field_of_view(tmp_path):
    import av

    from features.video import focal_length_35mm

    path = tmp_path / "phone.mp4"
    with av.open(str(path), "w", options={"movflags": "use_metadata_tags"}) as c:
        c.metadata["com.apple.quicktime.camera.focal_length.35mm_equivalent"] = "26"
        s = c.add_stream("libx264", rate=30)
        s.width, s.height, s.pix_fmt = 320, 180, "yuv420p"
        for _ in range(3):
            frame = av.VideoFrame.from_ndarray(np.zeros((180, 320, 3), np.uint8), format="rgb24")
            for pkt in s.encode(frame):
                c.mux(pkt)
        for pkt in s.encode():
            c.mux(pkt)
    assert focal_length_35mm(path) == 26.0
    c = choose_camera(CameraOptions(), _info(1920, 1080), CARD_K, CARD_MOUNT, gps=False, focal_35mm=26.0)
    # 26 mm on the 43.27 mm film diagonal: a diagonal view of 79.5 deg, 71.9 deg across 16:9.
    assert c.record()["fov_h_deg"] == {"value": pytest.approx(71.9, abs=0.1), "source": "container metadata"}
    assert not any("field of view" in w for w in c.warnings)
    assert focal_length_35mm(tmp_path / "missing.mp4") is None


def test_an_impossible_tilt_estimate_keeps_the_cards_tilt():
    from features.horizon import TiltEstimate
    from pipeline.camera_setup import with_tilt

    base = choose_camera(CameraOptions(), _info(), CARD_K, CARD_MOUNT, gps=False)
    good = with_tilt(base, TiltEstimate(tilt_deg=5.5, horizon_row_px=150.0, spread_deg=0.5, n_pairs=100,
                                        reliable=True))
    assert (good.mount.tilt_deg, good.sources["tilt_deg"]) == (5.5, "estimated")
    # A scene that is no road (a texture sliding up the frame) puts the focus of expansion at infinity.
    odd = with_tilt(base, TiltEstimate(tilt_deg=-84.0, horizon_row_px=2000.0, spread_deg=0.5, n_pairs=100,
                                       reliable=True))
    assert odd.mount.tilt_deg == CARD_MOUNT.tilt_deg and odd.sources["tilt_deg"] == "model card"
    assert "no road camera's tilt" in odd.warnings[0]


def test_a_same_stem_file_that_is_no_track_is_passed_over(drive_with_track, tmp_path, capsys):
    video, _, _, _ = drive_with_track
    clip = tmp_path / "clip.mp4"
    shutil.copy(video, clip)
    (tmp_path / "clip.csv").write_text("time,ax,ay,az\n0,0.1,0.2,9.8\n1,0.1,0.2,9.8\n")  # a phone's sensor export
    out = tmp_path / "scored"
    assert main(["-q", "score", str(clip), "--out", str(out), "--tilt", "5"]) == 0
    assert "no GPS track" in capsys.readouterr().err
    assert not (out / "map.png").exists() and pd.read_csv(out / "events.csv").lat.isna().all()


def test_a_gps_speed_stands_in_for_a_collapsed_camera_speed_in_the_event_rules():
    """On dusk and low-bitrate video the camera reads a standstill while driving. Given a GPS
    receiver's speed per step (20 m/s here), the rules cut a rough stretch every 100 m of road
    (5 s) with its length; the camera's 0.05 m/s alone is unknown to the rules, so the same
    stretch is cut every 10 s with no length, and so it is where the receiver has no speed.
    The network and the steps' speed are the camera's either way."""
    from types import SimpleNamespace

    from models.events import EventRules
    from models.prediction import StepPrediction
    from pipeline.scoring import detect

    fps, duration = 20.0, 20.0
    t = (np.arange(int(duration * fps) - 1) + 0.5) / fps
    acc = pd.DataFrame({"t": t, "a_z": 0.0, "pitch_rate": 0.0, "roll_rate": 0.0, "speed": 0.05, "usable": True})
    seen = []

    def predict(steps):
        seen.append(steps.speed.to_numpy())
        probs = np.tile([0.05, 0.9, 0.03, 0.02], (len(steps), 1))
        return StepPrediction(probs, np.zeros(len(steps)), np.full(len(steps), 6.0))

    model = SimpleNamespace(card=SimpleNamespace(classes=layout.CLASSES, defects=layout.DEFECTS, rules=EventRules()),
                            predict=predict)
    motion = pd.DataFrame(index=range(len(t)))
    steps, events = detect(model, acc, motion, fps, duration, "drive", rule_speed=np.full(400, 20.0))
    rough = events[events.label == "rough"]
    assert len(rough) == 4 and rough.length_m.to_numpy() == pytest.approx(100.0, abs=1.0)
    speed = steps.speed.to_numpy()
    assert np.isfinite(speed).mean() > 0.99 and np.allclose(speed[np.isfinite(speed)], 0.05)
    _, alone = detect(model, acc, motion, fps, duration, "drive")
    rough = alone[alone.label == "rough"]
    assert len(rough) == 2 and rough.length_m.isna().all()
    # No receiver speed over the second half: the camera's, unknown to the rules, there.
    half = np.where(np.arange(400) < 200, 20.0, np.nan)
    _, mixed = detect(model, acc, motion, fps, duration, "drive", rule_speed=half)
    rough = mixed[mixed.label == "rough"]
    assert rough.length_m.notna().sum() >= 1 and rough.length_m.isna().sum() >= 1
    assert (rough[rough.length_m.isna()].start_s >= 9.5).all()
    with pytest.raises(ValueError, match="rule_speed has 3 steps"):
        detect(model, acc, motion, fps, duration, "drive", rule_speed=np.full(3, 20.0))
    # The network read the camera's speed both times (NaN only past the last frame pair).
    assert all(np.isfinite(s).mean() > 0.99 and np.allclose(s[np.isfinite(s)], 0.05) for s in seen)
