"""GPS tracks: geodesy, GPX/NMEA/CSV reading, alignment with a video, interpolation."""

import datetime as dt
from functools import reduce
from pathlib import Path

import numpy as np
import pytest

from pipeline import geodesy
from pipeline.gps import (
    KNOT_MPS,
    Alignment,
    Track,
    align,
    coverage,
    positions_at,
    read_track,
    receiver_speed_at,
    video_start_utc,
    write_gpx,
)
from pipeline.io import InputError

UTC = dt.UTC
T0 = dt.datetime(2024, 5, 6, 7, 8, 9, tzinfo=UTC)


# --- geodesy ---------------------------------------------------------------------------------

def test_round_trip_to_local_and_back():
    rng = np.random.default_rng(0)
    lat = 45.0 + rng.uniform(-0.05, 0.05, 100)
    lon = -73.0 + rng.uniform(-0.05, 0.05, 100)
    e, n = geodesy.to_local(lat, lon, 45.01, -73.02)
    lat2, lon2 = geodesy.to_latlon(e, n, 45.01, -73.02)
    np.testing.assert_allclose(lat2, lat, atol=1e-9, rtol=0)
    np.testing.assert_allclose(lon2, lon, atol=1e-9, rtol=0)


def test_degree_lengths():
    _, north = geodesy.to_local(45.5, 0.0, 45.0, 0.0)
    assert abs(2 * north - 111_130) < 50  # 1 deg of latitude at 45 N: 111.13 km
    east, _ = geodesy.to_local(60.0, 1.0, 60.0, 0.0)
    assert abs(east - 55_800) < 50  # 1 deg of longitude at 60 N
    assert abs(geodesy.path_length_m([44.5, 45.5], [0.0, 0.0])[-1] - 111_130) < 50


def test_path_length_of_a_3_4_5_triangle():
    lat, lon = geodesy.to_latlon(np.array([0.0, 3.0, 0.0]), np.array([0.0, 0.0, 4.0]), 52.0, 13.0)
    d = geodesy.path_length_m(lat, lon)
    assert d[0] == 0.0
    np.testing.assert_allclose(np.diff(d), [3.0, 5.0], atol=1e-4)
    assert geodesy.path_length_m([1.0], [2.0]).tolist() == [0.0]


def test_antimeridian_is_a_short_step():
    e, _ = geodesy.to_local(0.0, -179.9999, 0.0, 179.9999)
    assert 22.0 < e < 22.5  # 0.0002 deg east, not 360 deg west
    assert geodesy.path_length_m([0.0, 0.0], [179.9999, -179.9999])[-1] < 23.0


# --- GPX -------------------------------------------------------------------------------------

def test_write_gpx_reads_back(tmp_path):
    t = np.array([0.0, 0.25, 1.5, 2.001, 3.0])
    lat = np.array([-33.8688, -33.86881234, -33.8689, -33.86895, -33.869])
    lon = np.array([151.2093, 151.20935678, 151.2094, 151.2095, 151.2096])
    path = write_gpx(tmp_path / "out.gpx", t, lat, lon, T0, speed_mps=np.full(5, 7.5), name="drive")
    track = read_track(path)
    assert track.fmt == "gpx" and track.start_utc == T0
    np.testing.assert_allclose(track.t_s, t, atol=1e-3, rtol=0)
    np.testing.assert_allclose(track.lat, lat, atol=1e-7, rtol=0)
    np.testing.assert_allclose(track.lon, lon, atol=1e-7, rtol=0)
    text = path.read_text()
    assert 'version="1.1"' in text and "<name>drive</name>" in text
    assert "<gpxtpx:speed>7.500</gpxtpx:speed>" in text  # speed goes to the Garmin extension ...
    np.testing.assert_allclose(track.speed_mps, 7.5)  # ... which read_track reads back
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporaries left


def test_write_gpx_needs_a_start_and_equal_lengths(tmp_path):
    with pytest.raises(ValueError, match="start_utc"):
        write_gpx(tmp_path / "a.gpx", [0, 1], [1, 2], [1, 2], None)
    with pytest.raises(ValueError, match="one shape"):
        write_gpx(tmp_path / "a.gpx", [0, 1], [1, 2], [1], T0)


GPX10 = """<?xml version="1.0"?>
<gpx version="1.0" xmlns="http://www.topografix.com/GPX/1/0">
<trk><trkseg>
<trkpt lat="10.0" lon="20.0"><time>2024-05-06T09:08:11+02:00</time><speed>4.5</speed></trkpt>
<trkpt lat="10.0001" lon="20.0"><time>2024-05-06T07:08:09</time><speed>4.0</speed></trkpt>
</trkseg></trk>
<trk><trkseg>
<trkpt lat="10.0002" lon="20.0"><time>2024-05-06T07:08:13Z</time></trkpt>
<trkpt lat="10.0003" lon="20.0"></trkpt>
</trkseg></trk>
</gpx>
"""


def test_gpx_plain_speed_all_segments_sorted_and_utc(tmp_path):
    path = tmp_path / "a.gpx"
    path.write_text(GPX10)
    track = read_track(path)
    assert track.start_utc == T0  # the naive time is UTC; +02:00 is converted
    assert track.t_s.tolist() == [0.0, 2.0, 4.0]  # sorted; the fix without a time is dropped
    assert track.lat.tolist() == [10.0001, 10.0, 10.0002]
    np.testing.assert_array_equal(track.speed_mps, [4.0, 4.5, np.nan])


def test_gpx_route_when_no_track(tmp_path):
    path = tmp_path / "r.gpx"
    path.write_text('<?xml version="1.0"?><gpx version="1.1" xmlns="http://www.topografix.com/GPX/1/1"><rte>'
                    '<rtept lat="1" lon="2"><time>2024-01-01T00:00:00Z</time></rtept>'
                    '<rtept lat="1.001" lon="2"><time>2024-01-01T00:00:05Z</time></rtept></rte></gpx>')
    track = read_track(path)
    assert track.t_s.tolist() == [0.0, 5.0] and track.lat.tolist() == [1.0, 1.001]


# --- NMEA ------------------------------------------------------------------------------------

def nmea(body: str) -> str:
    """A sentence with its checksum: XOR of the characters between $ and *."""
    return f"${body}*{reduce(lambda a, c: a ^ ord(c), body, 0):02X}"


def test_nmea_rmc_hemispheres_and_knots(tmp_path):
    lines = [
        nmea("GPGGA,235959.00,3351.000,S,15112.000,E,1,08,0.9,10.0,M,0.0,M,,"),
        nmea("GPRMC,235959.00,A,3351.000,S,15112.000,E,10.0,90.0,311223,,,A"),
        nmea("GPRMC,000000.50,A,3351.010,S,15112.020,E,12.0,90.0,010124,,,A"),
        nmea("GPRMC,000001.50,V,3351.020,S,15112.040,E,12.0,90.0,010124,,,N"),  # status V: no fix
        nmea("GPRMC,000002.50,A,3351.030,S,15112.060,E,99.0,90.0,010124,,,A")[:-2] + "00",  # bad checksum
        "garbage line without a dollar",
        "1714980489.123 " + nmea("GNRMC,000003.50,A,4807.038,N,01131.000,W,2.0,90.0,010124,,,A"),
    ]
    path = tmp_path / "drive.nmea"
    path.write_text("\r\n".join(lines) + "\r\n")
    track = read_track(path)
    assert track.fmt == "nmea"
    assert track.start_utc == dt.datetime(2023, 12, 31, 23, 59, 59, tzinfo=UTC)
    assert track.t_s.tolist() == [0.0, 1.5, 4.5]  # RMC only (GGA ignored), across midnight and new year
    np.testing.assert_allclose(track.lat, [-(33 + 51 / 60), -(33 + 51.01 / 60), 48 + 7.038 / 60])
    np.testing.assert_allclose(track.lon, [151 + 12 / 60, 151 + 12.02 / 60, -(11 + 31 / 60)])
    np.testing.assert_allclose(track.speed_mps, np.array([10.0, 12.0, 2.0]) * 0.514444, rtol=1e-5)
    assert KNOT_MPS == pytest.approx(0.514444, rel=1e-6)


def test_nmea_gga_only_is_relative_and_wraps_midnight(tmp_path):
    lines = [nmea("GPGGA,235958.0,4807.038,N,01131.000,W,1,08,0.9,545.4,M,46.9,M,,"),
             nmea("GPGGA,235959.0,4807.039,N,01131.000,W,0,00,,,M,,M,,"),  # quality 0: no fix
             nmea("GPGGA,000000.5,4807.040,N,01131.000,W,2,08,0.9,545.4,M,46.9,M,,"),
             nmea("GPGGA,000001.5,4807.041,N,01131.000,W,1,08,0.9,545.4,M,46.9,M,,")]
    path = tmp_path / "gga.log"
    path.write_text("\n".join(lines))
    track = read_track(path)
    assert track.start_utc is None and track.speed_mps is None
    np.testing.assert_allclose(track.t_s, [0.0, 2.5, 3.5])
    assert track.lon[0] == pytest.approx(-(11 + 31 / 60))


def test_nmea_content_is_sniffed_for_an_unknown_suffix(tmp_path):
    path = tmp_path / "track.dat"
    path.write_text("\n".join(nmea(f"GPRMC,12000{i}.00,A,0100.000,N,00200.000,E,0.0,0.0,060524,,,A")
                              for i in range(3)))
    assert read_track(path).fmt == "nmea"
    csv = tmp_path / "track.txt"  # .txt is NMEA unless its content is plainly another format
    csv.write_text("t,lat,lon\n0,1,2\n1,1.0001,2\n")
    assert read_track(csv).fmt == "csv"


# --- CSV -------------------------------------------------------------------------------------

def test_csv_relative_seconds_sorted_and_deduplicated(tmp_path):
    path = tmp_path / "a.csv"
    path.write_text("T, Latitude, Lng, speed_mps\n2.0,1.0002,2.0,3.0\n1.0,1.0001,2.0,NaN\n"
                    "1.0,1.0001,2.0,\n0.5,1.0,2.0,2.5\n,1.0,2.0,1.0\n")
    track = read_track(path)
    assert track.fmt == "csv" and track.start_utc is None
    assert track.t_s.tolist() == [0.5, 1.0, 2.0]  # its own zero: the video start
    assert track.lat.tolist() == [1.0, 1.0001, 1.0002]
    np.testing.assert_array_equal(track.speed_mps, [2.5, np.nan, 3.0])


def test_csv_iso_times_are_absolute_and_naive_is_utc(tmp_path):
    path = tmp_path / "b.csv"
    path.write_text("time,lat,lon\n2024-05-06T07:08:09.500,50.0,8.0\n2024-05-06T09:08:09+02:00,50.0001,8.0\n"
                    "2024-05-06T07:08:11Z,50.0002,8.0\n")
    track = read_track(path)
    assert track.start_utc == T0
    assert track.t_s.tolist() == [0.0, 0.5, 2.0]
    assert track.lat.tolist() == [50.0001, 50.0, 50.0002]  # 09:08:09+02:00 is the first fix
    assert track.speed_mps is None


# --- errors ----------------------------------------------------------------------------------

ERRORS = {
    "missing.gpx": (None, "missing"),
    "garbled.gpx": ("<gpx><trk><trkseg><trkpt lat=", "not a readable GPX"),
    "binary.nmea": (bytes(range(256)) * 4, "no usable NMEA fix"),
    "onefix.csv": ("t,lat,lon\n0,1,2\n", "1 fixes with position and time"),
    "notime.gpx": ('<gpx version="1.1" xmlns="http://www.topografix.com/GPX/1/1"><trk><trkseg>'
                   '<trkpt lat="1" lon="2"/><trkpt lat="1" lon="3"/></trkseg></trk></gpx>', "0 fixes"),
    "lat.csv": ("t,lat,lon\n0,91,2\n1,1,2\n", "latitude 91 is out of"),
    "lon.csv": ("t,lat,lon\n0,1,2\n1,1,-181\n", "longitude -181 is out of"),
    "sametime.csv": ("t,lat,lon\n0,1,2\n1,1,2\n1,1.1,2\n", "two different fixes at one time"),
    "dups.csv": ("t,lat,lon\n0,1,2\n0,1,2\n", "1 distinct fix"),
    "columns.csv": ("when,x,y\n0,1,2\n1,1,2\n", "no column for t, lat, lon"),
    "text.csv": ("t,lat,lon\n0,north,2\n1,1,2\n", "non-number"),
    "badtime.csv": ("t,lat,lon\n2024-01-01T00:00:00,1,2\nyesterday,1,2\n", "neither seconds nor"),
    "empty.csv": ("", "not a readable CSV"),
    "what.bin": ("hello world\n", "not a GPX, NMEA or CSV"),
}


@pytest.mark.parametrize("name", sorted(ERRORS))
def test_bad_tracks_give_one_line_input_errors(tmp_path, name):
    content, why = ERRORS[name]
    path = tmp_path / name
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        path.write_text(content)
    with pytest.raises(InputError) as info:
        read_track(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: ") and "\n" not in msg
    assert why in msg


# --- alignment and interpolation -------------------------------------------------------------

def straight_track(speed=None, start=T0, n=11) -> Track:
    """Due east at 10 m/s from (45 N, 7 E), one fix a second."""
    t = np.arange(n, dtype=float)
    lat, lon = geodesy.to_latlon(10.0 * t, np.zeros(n), 45.0, 7.0)
    return Track(t_s=t, lat=lat, lon=lon, speed_mps=speed, start_utc=start, path=Path("x.csv"), fmt="csv")


def test_positions_at_interpolates_in_metres_and_never_extrapolates():
    track = straight_track()
    lat, lon, speed = positions_at(track, Alignment(0.0, "relative", 0.0), [-0.5, 0.0, 3.5, 10.0, 10.5])
    east, north = geodesy.to_local(lat[1:4], lon[1:4], 45.0, 7.0)
    np.testing.assert_allclose(east, [0.0, 35.0, 100.0], atol=0.01)
    np.testing.assert_allclose(north, 0.0, atol=0.01)
    np.testing.assert_allclose(speed[1:4], 10.0, atol=1e-6)  # derived from the fixes
    assert np.isnan([lat[0], lon[0], speed[0], lat[4], lon[4], speed[4]]).all()


def test_positions_at_uses_the_offset_and_the_tracks_own_speed():
    track = straight_track(speed=np.where(np.arange(11) == 4, np.nan, 9.0))
    lat, lon, speed = positions_at(track, Alignment(2.0, "first_fix", 2.0), np.array([1.5, 8.5]))
    east, _ = geodesy.to_local(lat, lon, 45.0, 7.0)
    np.testing.assert_allclose(east, [35.0, np.nan], atol=0.01)  # video 8.5 s is track 10.5 s: outside
    assert speed[0] == pytest.approx(9.0 * 0.5 + 10.0 * 0.5)  # fix 4 has no speed: derived (10) there


def test_receiver_speed_is_the_receivers_own_never_differenced_positions():
    """The event rules' GPS speed: the receiver's reported speed, interpolated over fixes that
    lack it, NaN beyond the fixes that have it; a track of positions only gives none (its
    differenced speed reads a parked car as moving)."""
    speed = np.where(np.arange(11) == 4, np.nan, 9.0 + 0.1 * np.arange(11))
    speed[9:] = np.nan
    track = straight_track(speed=speed)
    v = receiver_speed_at(track, Alignment(2.0, "first_fix", 2.0), np.array([-3.0, 1.5, 2.0, 5.5, 7.0]))
    assert np.isnan(v[0]) and np.isnan(v[4])  # track -1 s and 9 s: beyond the fixes with a speed
    np.testing.assert_allclose(v[1:4], [9.35, 9.4, 9.75])  # fix 4's gap bridged from fixes 3 and 5
    assert np.isnan(receiver_speed_at(straight_track(), Alignment(0.0, "relative", 0.0), [1.0, 5.0])).all()


def test_align_creation_time_first_fix_and_relative():
    track = straight_track()  # fixes from T0 to T0 + 10 s
    a = align(track, T0 + dt.timedelta(seconds=4))
    assert (a.how, a.offset_s, a.given_offset_s) == ("creation_time", 4.0, 0.0)
    a = align(track, (T0 - dt.timedelta(seconds=30)).replace(tzinfo=None), gps_offset_s=1.5)  # naive = UTC
    assert (a.how, a.offset_s, a.given_offset_s) == ("creation_time", -28.5, 1.5)
    for late_or_early in (11.0, -61.0):
        a = align(track, T0 + dt.timedelta(seconds=late_or_early), gps_offset_s=-2.0)
        assert (a.how, a.offset_s) == ("first_fix", -2.0)
    assert align(track, None).how == "first_fix"
    a = align(straight_track(start=None), T0, gps_offset_s=3.0)
    assert (a.how, a.offset_s, a.given_offset_s) == ("relative", 3.0, 3.0)


def test_coverage():
    track = straight_track()  # spans 0..10 s
    assert coverage(track, Alignment(0.0, "relative", 0.0), 0.0, 10.0) == 1.0
    assert coverage(track, Alignment(5.0, "relative", 0.0), 0.0, 10.0) == pytest.approx(0.5)
    assert coverage(track, Alignment(-20.0, "relative", 0.0), 0.0, 10.0) == 0.0
    assert coverage(track, Alignment(0.0, "relative", 0.0), 3.0, 3.0) == 1.0
    with pytest.raises(ValueError):
        coverage(track, Alignment(0.0, "relative", 0.0), 2.0, 1.0)


def write_video(path: Path, creation_time: str | None) -> Path:
    import av

    with av.open(str(path), "w") as c:
        if creation_time:
            c.metadata["creation_time"] = creation_time
        s = c.add_stream("mpeg4", rate=10)
        s.width, s.height, s.pix_fmt = 32, 32, "yuv420p"
        for _ in range(2):
            c.mux(s.encode(av.VideoFrame.from_ndarray(np.zeros((32, 32, 3), np.uint8), format="rgb24")))
        c.mux(s.encode())
    return path


def test_video_start_utc(tmp_path):
    assert video_start_utc(write_video(tmp_path / "a.mp4", "2024-05-06T07:08:09.000000Z")) == T0
    assert video_start_utc(write_video(tmp_path / "b.mp4", None)) is None
    assert video_start_utc(tmp_path / "none.mp4") is None


def test_csv_in_unix_seconds_is_absolute(tmp_path):
    path = tmp_path / "epoch.csv"
    path.write_text("t,lat,lon\n1718000000,52.0,5.0\n1718000001,52.0001,5.0\n")
    track = read_track(path)
    assert track.start_utc == dt.datetime.fromtimestamp(1718000000, tz=dt.UTC)
    np.testing.assert_allclose(track.t_s, [0.0, 1.0])
