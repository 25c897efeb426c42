"""GPS tracks: read GPX, NMEA or CSV, align a track with a video, and place video times on it.

A ``Track`` holds fixes sorted by time. ``align`` decides how video time maps to track time;
``positions_at`` interpolates positions (in local metres, so a degree's uneven length does not
matter) at video times and never extrapolates.
"""

from __future__ import annotations

import datetime as dt
import io
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline import geodesy
from pipeline.io import InputError, atomic_write_text

UTC = dt.UTC
KNOT_MPS = 1852.0 / 3600.0
#: Suffix -> format; any other suffix is sniffed from the content. .log and .txt are NMEA unless
#: their content is plainly GPX or CSV.
SUFFIX_FORMATS = {".gpx": "gpx", ".nmea": "nmea", ".nma": "nmea", ".log": "nmea", ".txt": "nmea", ".csv": "csv"}
LOOSE_SUFFIXES = (".log", ".txt")
#: s: a numeric CSV time at least this large is Unix time (1973-03-03), not seconds into a video.
EPOCH_SECONDS_FROM = 1e8
#: How far (s) before the first fix a video may start and still be placed by its creation_time.
CREATION_SLACK_S = 60.0
#: Garmin's TrackPointExtension, where GPX 1.1 writers put speed (GPX 1.1 has no speed field).
GARMIN_TPX = "http://www.garmin.com/xmlschemas/TrackPointExtension/v2"
CSV_COLUMNS = {"t": ("t", "time"), "lat": ("lat", "latitude"), "lon": ("lon", "longitude", "lng"),
               "speed": ("speed", "speed_mps")}


@dataclass(frozen=True)
class Track:
    """GPS fixes sorted by time.

    ``t_s``: increasing seconds since ``start_utc`` (the first fix's UTC time) for a track with
    absolute times; for one with relative times (``start_utc`` None), a CSV's own ``t`` values
    (its t=0 is taken as the video start), or seconds since the first fix for NMEA GGA.
    ``lat``, ``lon`` in deg; ``speed_mps`` the receiver's speed (m/s, NaN where a fix has none)
    or None; ``fmt`` "gpx", "nmea" or "csv".
    """

    t_s: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    speed_mps: np.ndarray | None
    start_utc: dt.datetime | None
    path: Path
    fmt: str


@dataclass(frozen=True)
class Alignment:
    """Video time t (s) is track time ``t + offset_s``; ``how`` says where the offset came from
    ("creation_time", "first_fix" or "relative"); ``given_offset_s`` is the user's part of it."""

    offset_s: float
    how: str
    given_offset_s: float


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _utc(t: dt.datetime) -> dt.datetime:
    """``t`` as an aware UTC datetime; naive times are taken as UTC."""
    return t.replace(tzinfo=UTC) if t.tzinfo is None or t.utcoffset() is None else t.astimezone(UTC)


def _sniff(head: str) -> str | None:
    text = head.lstrip("\ufeff \t\r\n")
    if text.startswith("<?xml") or "<gpx" in text[:2000]:
        return "gpx"
    if re.search(r"^[^\n$]{0,40}\$(GP|GN|GL|GA|GB|BD|GQ)[A-Z]{3},", text, re.MULTILINE):
        return "nmea"
    first = text.split("\n", 1)[0].lower()
    if "," in first and any(name in first for name in ("lat", "lon", "lng")):
        return "csv"
    return None


def read_track(path: Path) -> Track:
    """Read a GPX, NMEA or CSV track (format by suffix, else sniffed). Fixes are sorted by time
    and exact duplicates dropped; raises ``InputError("{path}: <why>")`` on a missing or
    unreadable file, fewer than 2 fixes with position and time, a position out of range, or two
    different fixes at one time."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: missing") from None
    except OSError as exc:
        raise InputError(f"{path}: not a readable file ({_one_line(exc)})") from None
    suffix = path.suffix.lower()
    fmt = SUFFIX_FORMATS.get(suffix)
    if fmt is None or suffix in LOOSE_SUFFIXES:
        fmt = _sniff(data[:8192].decode("utf-8", errors="replace")) or fmt
    if fmt is None:
        raise InputError(f"{path}: not a GPX, NMEA or CSV track (unknown suffix and content)")
    reader = {"gpx": _read_gpx, "nmea": _read_nmea, "csv": _read_csv}[fmt]
    t, start, lat, lon, speed = reader(path, data)
    return _finish(path, fmt, t, start, lat, lon, speed)


def _rel_seconds(times: list[dt.datetime | None]) -> tuple[np.ndarray, dt.datetime | None]:
    """Seconds since the first non-None time (NaN for None), and that time."""
    ref = next((t for t in times if t is not None), None)
    return np.array([np.nan if t is None else (t - ref).total_seconds() for t in times], dtype=float), ref


def _point_speed(point) -> float:
    """A GPX point's speed (m/s): GPX 1.0's <speed>, else a TrackPointExtension's <speed>
    (Garmin's, as write_gpx writes it, and most loggers), else NaN."""
    if getattr(point, "speed", None) is not None:
        return float(point.speed)
    for ext in getattr(point, "extensions", None) or []:
        for el in ext.iter():
            if el.tag.rsplit("}", 1)[-1] == "speed" and el.text:
                try:
                    return float(el.text)
                except ValueError:
                    return np.nan
    return np.nan


def _read_gpx(path: Path, data: bytes):
    import gpxpy

    try:
        gpx = gpxpy.parse(data.decode("utf-8-sig"))
    except Exception as exc:  # gpxpy raises GPXException, ValueError, ... on bad content
        raise InputError(f"{path}: not a readable GPX file ({_one_line(exc)})") from None
    points = [p for trk in gpx.tracks for seg in trk.segments for p in seg.points]
    if not points:
        points = [p for r in gpx.routes for p in r.points] or list(gpx.waypoints)
    t, ref = _rel_seconds([None if p.time is None else _utc(p.time) for p in points])
    speed = np.array([_point_speed(p) for p in points], dtype=float)
    lat = np.array([p.latitude for p in points], dtype=float)
    lon = np.array([p.longitude for p in points], dtype=float)
    return t, ref, lat, lon, speed


def _read_nmea(path: Path, data: bytes):
    """RMC fixes (status A) with their dates; without any, GGA fixes (quality > 0) with times
    relative to the first one, unwrapped across midnight. Bad checksums are skipped."""
    import pynmea2

    rmc, gga, n_bad, n_lines = [], [], 0, 0
    for line in data.decode("ascii", errors="replace").splitlines():
        start = line.find("$")
        if start < 0:
            continue
        n_lines += 1
        try:
            msg = pynmea2.parse(line[start:].strip())
        except pynmea2.ChecksumError:
            n_bad += 1
            continue
        except (pynmea2.ParseError, ValueError, TypeError, AttributeError):
            continue
        try:
            if isinstance(msg, pynmea2.types.RMC) and msg.status == "A" and msg.lat and msg.lon:
                if msg.datestamp is not None and msg.timestamp is not None:
                    when = _utc(dt.datetime.combine(msg.datestamp, msg.timestamp))
                    knots = msg.spd_over_grnd
                    rmc.append((when, msg.latitude, msg.longitude, np.nan if knots is None else knots * KNOT_MPS))
            elif isinstance(msg, pynmea2.types.GGA) and msg.lat and msg.lon and msg.timestamp is not None:
                if int(msg.gps_qual or 0) > 0:
                    ts = msg.timestamp
                    tod = ts.hour * 3600.0 + ts.minute * 60.0 + ts.second + ts.microsecond * 1e-6
                    gga.append((tod, msg.latitude, msg.longitude))
        except (ValueError, TypeError, AttributeError):  # a field that passed the checksum but not the parser
            continue
    if rmc:
        t, ref = _rel_seconds([r[0] for r in rmc])
        lat, lon, speed = (np.array([r[i] for r in rmc], dtype=float) for i in (1, 2, 3))
        return t, ref, lat, lon, speed
    if gga:
        tod = np.array([g[0] for g in gga])
        wraps = np.concatenate([[0], np.cumsum(np.diff(tod) < -43200.0)])  # the clock went past midnight
        t = tod + 86400.0 * wraps
        return t - t.min(), None, np.array([g[1] for g in gga]), np.array([g[2] for g in gga]), None
    raise InputError(f"{path}: no usable NMEA fix (RMC with status A or GGA with a fix) in {n_lines} "
                     f"sentences, {n_bad} with bad checksums")


def _column(df: pd.DataFrame, key: str) -> str | None:
    names = {str(c).strip().lower(): c for c in df.columns}
    return next((names[n] for n in CSV_COLUMNS[key] if n in names), None)


def _numeric(path: Path, df: pd.DataFrame, col: str) -> np.ndarray:
    values = pd.to_numeric(df[col], errors="coerce")
    bad = values.isna() & df[col].notna() & (df[col].astype(str).str.strip() != "")
    if bad.any():
        row = int(np.flatnonzero(bad.to_numpy())[0])
        raise InputError(f"{path}: column {col!r} holds a non-number ({df[col].iloc[row]!r}, data row {row + 1})")
    return values.to_numpy(dtype=float)


def _read_csv(path: Path, data: bytes):
    """Columns t|time, lat|latitude, lon|longitude|lng, optional speed|speed_mps (any case).
    Numeric t is relative seconds, or Unix time (s, UTC) when every t is past
    EPOCH_SECONDS_FROM; t as ISO-8601 datetimes is absolute (naive = UTC)."""
    try:
        df = pd.read_csv(io.BytesIO(data), skipinitialspace=True, dtype=str)  # "", "nan", "NA": missing
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"{path}: not a readable CSV file ({_one_line(exc)})") from None
    cols = {key: _column(df, key) for key in CSV_COLUMNS}
    missing = [key for key in ("t", "lat", "lon") if cols[key] is None]
    if missing:
        raise InputError(f"{path}: no column for {', '.join(missing)} (columns: {', '.join(map(str, df.columns))}); "
                         "expected t|time, lat|latitude, lon|longitude|lng and optional speed|speed_mps")
    df = df.replace(r"^\s*$", np.nan, regex=True)  # blanks too
    lat, lon = _numeric(path, df, cols["lat"]), _numeric(path, df, cols["lon"])
    speed = _numeric(path, df, cols["speed"]) if cols["speed"] else None
    raw = df[cols["t"]]
    t = pd.to_numeric(raw, errors="coerce")
    if t[raw.notna()].notna().all():
        t = t.to_numpy(dtype=float)
        if np.nanmin(t, initial=np.inf) >= EPOCH_SECONDS_FROM:  # Unix time (s), not seconds into the video
            ref = dt.datetime.fromtimestamp(float(np.nanmin(t)), tz=UTC)
            return t - np.nanmin(t), ref, lat, lon, speed
        return t, None, lat, lon, speed
    stamps = pd.to_datetime(raw, errors="coerce", utc=True, format="ISO8601")
    bad = stamps.isna() & raw.notna()
    if bad.any():
        row = int(np.flatnonzero(bad.to_numpy())[0])
        raise InputError(f"{path}: column {cols['t']!r} holds {raw.iloc[row]!r} (data row {row + 1}), "
                         "neither seconds nor an ISO-8601 time")
    ref = stamps.dropna().iloc[0] if stamps.notna().any() else None
    t = np.full(len(df), np.nan) if ref is None else (stamps - ref).dt.total_seconds().to_numpy(dtype=float)
    return t, None if ref is None else ref.to_pydatetime(), lat, lon, speed


def _finish(path, fmt, t, ref, lat, lon, speed) -> Track:
    """Keep fixes with position and time, check ranges, sort, drop exact duplicates."""
    keep = np.isfinite(t) & np.isfinite(lat) & np.isfinite(lon)
    if keep.sum() < 2:
        raise InputError(f"{path}: {int(keep.sum())} fixes with position and time; at least 2 are needed")
    t, lat, lon = t[keep], lat[keep], lon[keep]
    speed = None if speed is None else speed[keep]
    for name, values, limit in (("latitude", lat, 90.0), ("longitude", lon, 180.0)):
        out = np.flatnonzero(np.abs(values) > limit)
        if out.size:
            raise InputError(f"{path}: {name} {values[out[0]]:g} is out of [-{limit:g}, {limit:g}] "
                             f"({out.size} fixes out of range)")
    order = np.argsort(t, kind="stable")
    t, lat, lon = t[order], lat[order], lon[order]
    dup = np.concatenate([[False], (np.diff(t) == 0) & (np.diff(lat) == 0) & (np.diff(lon) == 0)])
    t, lat, lon = t[~dup], lat[~dup], lon[~dup]
    speed = None if speed is None else speed[order][~dup]
    same = np.flatnonzero(np.diff(t) <= 0)
    if same.size:
        raise InputError(f"{path}: two different fixes at one time (t = {t[same[0]]:.3f} s); times must increase")
    if t.size < 2:
        raise InputError(f"{path}: 1 distinct fix; at least 2 are needed")
    start = None
    if ref is not None:
        start = ref + dt.timedelta(seconds=float(t[0]))
        t = t - t[0]
    if speed is not None and not np.isfinite(speed).any():
        speed = None
    return Track(t_s=t, lat=lat, lon=lon, speed_mps=speed, start_utc=start, path=path, fmt=fmt)


def video_start_utc(video: Path) -> dt.datetime | None:
    """The UTC time of a video's start from its container's ``creation_time`` tag (container or
    video stream metadata), or None if the tag is absent, unparsable or the file unreadable."""
    import av

    try:
        with av.open(str(video)) as c:
            tags = [c.metadata.get("creation_time")]
            tags += [s.metadata.get("creation_time") for s in c.streams.video]
    except (av.FFmpegError, OSError, ValueError):
        return None
    for tag in tags:
        if not tag:
            continue
        try:
            return _utc(dt.datetime.fromisoformat(tag.strip()))
        except ValueError:
            continue
    return None


def align(track: Track, video_start: dt.datetime | None, gps_offset_s: float = 0.0) -> Alignment:
    """How video time maps to track time: track t = video t + ``offset_s``.

    - "creation_time": the track has absolute times, ``video_start`` is given (naive = UTC)
      and lies within [first fix - 60 s, last fix]; offset = video_start - start_utc.
    - "first_fix": otherwise, for a track with absolute times, the video starts at the first
      fix; offset = 0.
    - "relative": a track with relative times; its t=0 is the video start; offset = 0.

    ``gps_offset_s`` is then added: a positive value means the track's clock is ahead of the
    video's (a fix stamped t + gps_offset_s was taken at video time t).
    """
    given = float(gps_offset_s)
    if track.start_utc is None:
        return Alignment(offset_s=given, how="relative", given_offset_s=given)
    if video_start is not None:
        off = (_utc(video_start) - track.start_utc).total_seconds()
        if track.t_s[0] - CREATION_SLACK_S <= off <= track.t_s[-1]:
            return Alignment(offset_s=off + given, how="creation_time", given_offset_s=given)
    return Alignment(offset_s=float(track.t_s[0]) + given, how="first_fix", given_offset_s=given)


def _fix_speeds(track: Track, east: np.ndarray, north: np.ndarray) -> np.ndarray:
    """Speed (m/s) at each fix: the receiver's where it has one, else the central difference."""
    derived = np.hypot(np.gradient(east, track.t_s), np.gradient(north, track.t_s))
    if track.speed_mps is None:
        return derived
    return np.where(np.isfinite(track.speed_mps), track.speed_mps, derived)


def positions_at(track: Track, alignment: Alignment, t_video_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lat, lon, speed_mps) at video times ``t_video_s`` (s), linearly interpolated in local
    metres about the first fix; NaN outside the track's span."""
    t = np.asarray(t_video_s, dtype=float) + alignment.offset_s
    lat0, lon0 = float(track.lat[0]), float(track.lon[0])
    east, north = geodesy.to_local(track.lat, track.lon, lat0, lon0)
    inside = (t >= track.t_s[0]) & (t <= track.t_s[-1])

    def interp(values):
        return np.where(inside, np.interp(t, track.t_s, values), np.nan)

    lat, lon = geodesy.to_latlon(interp(east), interp(north), lat0, lon0)
    return lat, lon, interp(_fix_speeds(track, east, north))


def receiver_speed_at(track: Track, alignment: Alignment, t_video_s) -> np.ndarray:
    """The receiver's own speed (m/s) at video times ``t_video_s`` (s), linearly interpolated
    between the fixes that report one; NaN outside their span, and everywhere if the track
    reports none. Speed differenced from positions is left out: from 1-10 Hz fixes with
    metres of error it reads a parked car at a median 0.7-17 m/s."""
    t = np.asarray(t_video_s, dtype=float) + alignment.offset_s
    speed = track.speed_mps
    ok = np.zeros(len(track.t_s), bool) if speed is None else np.isfinite(speed)
    if ok.sum() < 2:
        return np.full(t.shape, np.nan)
    ts, vs = track.t_s[ok], speed[ok]
    return np.where((t >= ts[0]) & (t <= ts[-1]), np.interp(t, ts, vs), np.nan)


def coverage(track: Track, alignment: Alignment, t0: float, t1: float) -> float:
    """Share of the video span [t0, t1] (s) that the track covers, in [0, 1]."""
    if t1 < t0:
        raise ValueError(f"t1 = {t1} s is before t0 = {t0} s")
    a, b = t0 + alignment.offset_s, t1 + alignment.offset_s
    lo, hi = max(a, float(track.t_s[0])), min(b, float(track.t_s[-1]))
    if b == a:
        return 1.0 if lo <= hi else 0.0
    return max(0.0, hi - lo) / (b - a)


def write_gpx(path: Path, t_s, lat, lon, start_utc: dt.datetime, speed_mps=None, name: str = "") -> Path:
    """Write a GPX 1.1 track of one segment atomically: fix i at ``start_utc + t_s[i]`` (naive
    = UTC). Fixes with a NaN position are left out. Speed (m/s) goes into Garmin's
    TrackPointExtension (GPX 1.1 has no speed field), which ``read_track`` reads back."""
    import gpxpy.gpx

    if start_utc is None:
        raise ValueError("write_gpx needs start_utc: GPX times are absolute")
    t_s, lat, lon = (np.asarray(a, dtype=float) for a in (t_s, lat, lon))
    speed = None if speed_mps is None else np.asarray(speed_mps, dtype=float)
    if not (t_s.shape == lat.shape == lon.shape) or (speed is not None and speed.shape != t_s.shape):
        raise ValueError(f"t_s, lat, lon (and speed_mps) must have one shape, got {t_s.shape}, {lat.shape}, "
                         f"{lon.shape}" + ("" if speed is None else f", {speed.shape}"))
    start = _utc(start_utc)
    gpx = gpxpy.gpx.GPX()
    gpx.nsmap["gpxtpx"] = GARMIN_TPX
    track = gpxpy.gpx.GPXTrack(name=name or None)
    segment = gpxpy.gpx.GPXTrackSegment()
    gpx.tracks.append(track)
    track.segments.append(segment)
    for i in np.flatnonzero(np.isfinite(t_s) & np.isfinite(lat) & np.isfinite(lon)):
        point = gpxpy.gpx.GPXTrackPoint(float(lat[i]), float(lon[i]),
                                        time=start + dt.timedelta(seconds=float(t_s[i])))
        if speed is not None and np.isfinite(speed[i]):
            ext = ET.Element(f"{{{GARMIN_TPX}}}TrackPointExtension")
            ET.SubElement(ext, f"{{{GARMIN_TPX}}}speed").text = f"{speed[i]:.3f}"
            point.extensions.append(ext)
        segment.points.append(point)
    atomic_write_text(path, gpx.to_xml(version="1.1"))
    return Path(path)
