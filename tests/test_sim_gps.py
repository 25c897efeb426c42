"""The simulated GNSS receiver: the map path's geometry and the fixes' error statistics."""

import dataclasses

import numpy as np
import pandas as pd
import pytest

from sim.gps import TRACK_COLUMNS, GpsConfig, GpsDraw, draw_gps, map_path, receiver_track


def plan(heading_deg: float = 0.0, pieces=(), curvature=(), **kw) -> GpsDraw:
    return GpsDraw(rate_hz=kw.pop("rate_hz", 10.0), noise_m=kw.pop("noise_m", 3.0), lat0_deg=0.0, lon0_deg=0.0,
                   heading_deg=heading_deg, piece_m=tuple(pieces), curvature=tuple(curvature), **kw)


def truth(duration_s: float, speed: float = 10.0, x0: float = 5.0, dt: float = 0.1):
    t = np.arange(0.0, duration_s + dt / 2, dt)
    return t, x0 + speed * t, np.full_like(t, speed)


@pytest.mark.parametrize(("heading", "direction"), [(0.0, (0.0, 1.0)), (90.0, (1.0, 0.0)),
                                                    (225.0, (-2**-0.5, -2**-0.5))])
def test_a_straight_plan_is_a_line_of_the_heading_clockwise_from_north(heading, direction):
    s = np.linspace(-50.0, 3000.0, 301)
    for draw in (plan(heading), plan(heading, pieces=(400.0, 250.0), curvature=(0.0, 0.0))):
        e, n = map_path(s, draw)
        np.testing.assert_allclose(e, s * direction[0], atol=1e-9)
        np.testing.assert_allclose(n, s * direction[1], atol=1e-9)


@pytest.mark.parametrize("radius", [300.0, -800.0])
def test_constant_curvature_lies_on_a_circle_of_its_radius(radius):
    draw = plan(30.0, pieces=(3000.0,), curvature=(1 / radius,))
    s = np.linspace(0.0, 3000.0, 2001)
    e, n = map_path(s, draw)
    h = np.radians(30.0)
    # The centre sits a radius to the right of the start heading (left for a negative radius).
    ce, cn = radius * np.cos(h), -radius * np.sin(h)
    np.testing.assert_allclose(np.hypot(e - ce, n - cn), abs(radius), atol=0.01)
    # A right turn (positive curvature) turns clockwise: the heading after a quarter circle is +90 deg.
    q = np.pi * abs(radius) / 2
    de, dn = np.subtract(map_path([q + 1.0], draw), map_path([q], draw))
    assert np.degrees(np.arctan2(de, dn))[0] == pytest.approx(30.0 + np.sign(radius) * 90.0, abs=0.1)


def test_arc_length_is_preserved_over_a_drawn_plan():
    draw = draw_gps(GpsConfig(min_radius_m=100.0), np.random.default_rng(4), length_m=6000.0)
    assert sum(draw.piece_m) >= 6000.0 and any(k == 0 for k in draw.curvature) and any(draw.curvature)
    assert max(abs(k) for k in draw.curvature) <= 1 / 100.0
    s = np.linspace(0.0, 8000.0, 16001)  # beyond the plan too
    e, n = map_path(s, draw)
    length = np.hypot(np.diff(e), np.diff(n)).sum()
    assert length == pytest.approx(s[-1], rel=1e-3)
    # The path is continuous at the pieces' joins (no step at the boundaries).
    joins = np.cumsum(draw.piece_m)
    a, b = map_path(joins - 1e-6, draw), map_path(joins + 1e-6, draw)
    assert np.max(np.hypot(a[0] - b[0], a[1] - b[1])) < 1e-5


def test_draws_stay_in_the_configured_ranges():
    cfg = GpsConfig(rates_hz=(1.0, 5.0), noise_m=(2.0, 3.0), lat_range=(40.0, 50.0), lon_range=(5.0, 6.0))
    draws = [draw_gps(cfg, np.random.default_rng(i)) for i in range(40)]
    assert {d.rate_hz for d in draws} == {1.0, 5.0}
    assert all(2.0 <= d.noise_m <= 3.0 and 40 <= d.lat0_deg <= 50 and 5 <= d.lon0_deg <= 6 for d in draws)
    assert all(0 <= d.heading_deg < 360 and 1451606400 <= d.start_utc <= 1767225600 for d in draws)
    # The plan's length changes only the plan, not the other values of a seed.
    a, b = draw_gps(cfg, np.random.default_rng(3), 1000.0), draw_gps(cfg, np.random.default_rng(3), 9000.0)
    assert dataclasses.replace(a, piece_m=(), curvature=()) == dataclasses.replace(b, piece_m=(), curvature=())
    assert b.piece_m[:len(a.piece_m)] == a.piece_m
    assert draw_gps(cfg, np.random.default_rng(3)).to_record()["start_utc"].endswith("+00:00")


def test_fixes_are_at_the_drawn_rate_from_zero_and_the_truth_follows_the_car():
    t, x, v = truth(12.34)
    for rate in (1.0, 2.0, 5.0, 10.0):
        track = receiver_track(t, x, v, plan(45.0, rate_hz=rate), np.random.default_rng(0))
        assert tuple(track.columns) == TRACK_COLUMNS
        assert track.t.iloc[0] == 0.0 and track.t.iloc[-1] <= t[-1] < track.t.iloc[-1] + 1 / rate
        np.testing.assert_allclose(np.diff(track.t), 1 / rate, rtol=1e-9)
        # Heading 45 deg: the car at x is x/sqrt(2) east and north of the origin.
        np.testing.assert_allclose(track.true_east, (5.0 + 10.0 * track.t) / 2**0.5, atol=1e-9)
        np.testing.assert_allclose(track.true_north, track.true_east, atol=1e-9)


def test_the_error_has_the_drawn_sigma_and_wanders_slowly():
    t, x, v = truth(40000.0, dt=1.0)
    track = receiver_track(t, x, v, plan(rate_hz=1.0, noise_m=3.0), np.random.default_rng(1))
    err = np.concatenate([track.east - track.true_east, track.north - track.true_north])
    assert np.std(err) == pytest.approx(3.0, rel=0.15)
    assert abs(np.mean(err)) < 0.5
    assert np.std(track.speed - 10.0) == pytest.approx(0.1, rel=0.15)

    t, x, v = truth(600.0)
    track = receiver_track(t, x, v, plan(rate_hz=10.0, noise_m=2.0), np.random.default_rng(2))
    e = (track.east - track.true_east).to_numpy()
    assert np.corrcoef(e[:-1], e[1:])[0, 1] > 0.9


def test_same_seed_same_track_and_bad_truth_is_refused():
    t, x, v = truth(30.0)
    draw = draw_gps(GpsConfig(), np.random.default_rng(5))
    a = receiver_track(t, x, v, draw, np.random.default_rng(9))
    pd.testing.assert_frame_equal(a, receiver_track(t, x, v, draw, np.random.default_rng(9)))
    assert not a.equals(receiver_track(t, x, v, draw, np.random.default_rng(10)))
    with pytest.raises(ValueError, match="increase"):
        receiver_track(t[::-1], x, v, draw, np.random.default_rng(0))


# --- end to end: `pipeline generate` writes gps.parquet and track.gpx ---

GPS_ON = """
[gps]
rates_hz = [5.0, 10.0]
error_tau_s = 1.0   # many correlation times in a 6 s drive: the median error is the stationary one
"""


@pytest.fixture(scope="module")
def gps_drives(tmp_path_factory):
    """One tiny drive made twice, with [gps] on and off: (on, off) dataset folders."""
    from conftest import TINY

    from pipeline.cli import main

    root = tmp_path_factory.mktemp("gps")
    out = {}
    for name, extra in (("on", GPS_ON), ("off", "\n[gps]\nenabled = false\n")):
        cfg = root / f"{name}.toml"
        cfg.write_text(TINY + extra)
        out[name] = root / name
        assert main(["-q", "generate", "--out", str(out[name]), "--drives", "1", "--seed", "3",
                     "--config", str(cfg)]) == 0
    return out["on"], out["off"]


def test_generate_writes_a_gps_track_of_the_drawn_receiver(gps_drives):
    import gpxpy

    from pipeline import layout
    from pipeline.dataset import read_drive_meta
    from pipeline.geodesy import path_length_m, to_local

    root, did = gps_drives[0], "drive_00000"
    gps = layout.GPS.read(root, drive_id=did)  # the schema and the columns' kinds checked
    meta = read_drive_meta(root, did)["gps"]
    rate, noise = meta["rate_hz"], meta["noise_m"]
    assert rate in (5.0, 10.0) and 2.0 <= noise <= 5.0 and meta["start_utc"].endswith("+00:00")
    assert gps.t.iloc[0] == 0.0
    np.testing.assert_allclose(np.diff(gps.t), 1 / rate, rtol=1e-9)
    truth = layout.TRUTH.read(root, drive_id=did)
    assert gps.t.iloc[-1] <= truth.t.iloc[-1] < gps.t.iloc[-1] + 1 / rate

    lat0, lon0 = meta["origin_lat"], meta["origin_lon"]
    e, n = to_local(gps.lat, gps.lon, lat0, lon0)
    te, tn = to_local(gps.true_lat, gps.true_lon, lat0, lon0)
    assert 0.3 * noise <= np.median(np.hypot(e - te, n - tn)) <= 2.5 * noise
    travelled = np.ptp(np.interp(gps.t, truth.t, truth.x))
    assert path_length_m(gps.true_lat.to_numpy(), gps.true_lon.to_numpy())[-1] == pytest.approx(travelled, rel=0.01)

    with open(layout.TRACK_GPX.at(root, drive_id=did), encoding="utf-8") as f:
        points = [p for trk in gpxpy.parse(f).tracks for seg in trk.segments for p in seg.points]
    assert len(points) == len(gps)
    assert points[0].latitude == pytest.approx(gps.lat.iloc[0], abs=1e-6)


def test_gps_leaves_every_other_draw_alone_and_off_writes_nothing(gps_drives):
    from pipeline import layout
    from pipeline.dataset import read_drive_meta

    on, off = gps_drives
    did = "drive_00000"
    a, b = read_drive_meta(on, did), read_drive_meta(off, did)
    assert "gps" not in b and not layout.GPS.at(off, drive_id=did).exists()
    assert not layout.TRACK_GPX.at(off, drive_id=did).exists()
    assert a["video_sha256"] == b["video_sha256"]
    for table in layout.DRIVE_TABLES:
        pd.testing.assert_frame_equal(table.read(on, drive_id=did), table.read(off, drive_id=did))
    # The manifest stays flat: the draw lives in drive.json only.
    assert "gps" not in pd.read_parquet(layout.DRIVES.at(on)).columns


def test_a_drive_missing_its_gps_files_is_not_complete(gps_drives, tmp_path):
    import shutil

    from pipeline import layout
    from pipeline.config import from_dict
    from pipeline.dataset import InfoJson
    from pipeline.generate import GenerateConfig, dataset_identity, drive_is_complete, plan_drives

    root = tmp_path / "copy"
    shutil.copytree(gps_drives[0], root)
    info = InfoJson.load(root)
    cfg = from_dict(GenerateConfig, info.config)
    plan, identity = plan_drives(cfg, 1, info.seed)[0], dataset_identity(cfg, info.seed)
    assert drive_is_complete(root, plan, identity)
    for art in (layout.TRACK_GPX, layout.GPS):
        path = art.at(root, drive_id=plan.drive_id)
        data = path.read_bytes()
        path.unlink()
        assert not drive_is_complete(root, plan, identity), art.name
        path.write_bytes(data)


def test_the_fixes_run_on_the_dashcam_clock_of_the_burned_in_timestamp(tmp_path):
    from datetime import UTC, datetime

    from pipeline import layout
    from pipeline.generate import DrivePlan, write_gps
    from pipeline.gps import read_track
    from sim.imaging import ImagingDraw

    t, x, v = truth(8.0, dt=1 / 30)
    frame = pd.DataFrame({"t": t, "x": x, "speed": v})
    plan = DrivePlan(index=0, drive_id="drive_00000", seed=11, vehicle="sedan", speed_mps=10.0, duration_s=8.0,
                     split="train", imaging=ImagingDraw(stamp=True, stamp_start_s=1.6e9))
    record = write_gps(tmp_path, plan, GpsConfig(rates_hz=(2.0,)), frame)
    assert record["start_utc"] == datetime.fromtimestamp(1.6e9, UTC).isoformat()
    track = read_track(tmp_path / "track.gpx")
    gps = layout.GPS.read_from(tmp_path / "gps.parquet")
    assert track.start_utc == datetime.fromtimestamp(1.6e9, UTC)
    np.testing.assert_allclose(track.t_s, gps.t, atol=1e-3)
    np.testing.assert_allclose(track.lat, gps.lat, atol=1e-7)
    # The same plan gives the same file: the draw comes from the drive seed alone.
    (tmp_path / "again").mkdir()
    write_gps(tmp_path / "again", plan, GpsConfig(rates_hz=(2.0,)), frame)
    pd.testing.assert_frame_equal(gps, layout.GPS.read_from(tmp_path / "again" / "gps.parquet"))


def test_validate_reports_a_damaged_track(gps_drives, tmp_path, capsys):
    import shutil

    from pipeline import layout
    from pipeline.cli import main

    root = tmp_path / "copy"
    shutil.copytree(gps_drives[0], root)
    assert main(["-q", "validate", str(root)]) == 0
    gpx = layout.TRACK_GPX.at(root, drive_id="drive_00000")
    gpx.write_text(gpx.read_text()[:200])  # cut mid-file
    capsys.readouterr()
    assert main(["-q", "validate", str(root)]) == 1
    out = capsys.readouterr().out
    assert str(gpx) in out and "1 problem(s)" in out
