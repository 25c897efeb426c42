"""Simulated GNSS receiver: where the straight sim road lies on a map, and noisy fixes along it.

The sim road runs straight along x. ``map_path`` lays it on a local map (east, north in m
about the drive's origin) as a planar curve of piecewise-constant curvature that starts at
the origin with heading ``heading_deg`` (clockwise from north: 0 = north, 90 = east) and
keeps arc length: along-road distance s (m) is distance along the map curve. A positive
curvature (1/m) turns right (clockwise). Beyond the plan the road runs straight on.

``receiver_track`` samples the car's map position at the receiver's rate, with fixes at
t = 0, 1/rate, ... on the video clock, and adds a per-axis error that wanders slowly (a
first-order Gauss-Markov process, time constant ``error_tau_s``) plus a little white noise;
the two together have stationary 1-sigma ``noise_m`` per axis. The map is local metres only:
``pipeline`` turns east/north into latitude/longitude about the drawn origin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import UTC, datetime

import numpy as np
import pandas as pd

_START_EPOCH = (1451606400.0, 1767225600.0)  # 2016-01-01 .. 2026-01-01 (UTC, s)
TRACK_COLUMNS = ("t", "east", "north", "speed", "true_east", "true_north")


@dataclass(frozen=True)
class GpsConfig:
    """Per-drive ranges. ``rates_hz``: the receiver rates a drive draws from; ``noise_m``: range
    of its horizontal 1-sigma error per axis (m); ``error_tau_s``: the error's correlation
    time (s); ``white_noise_m``: the uncorrelated part of that sigma (m); ``speed_noise_mps``:
    the reported speed's 1-sigma error; ``min_radius_m``: the map road's tightest curve;
    ``lat_range``, ``lon_range``: the origin's box (deg). ``enabled = false``: no GPS files."""

    enabled: bool = True
    rates_hz: tuple[float, ...] = field(default=(1.0, 2.0, 5.0, 10.0), metadata={"range": (0.2, 50.0)})
    noise_m: tuple[float, float] = field(default=(2.0, 5.0), metadata={"range": (0.0, 100.0)})
    error_tau_s: float = field(default=30.0, metadata={"range": (0.1, 3600.0)})
    white_noise_m: float = field(default=0.3, metadata={"range": (0.0, 10.0)})
    speed_noise_mps: float = field(default=0.1, metadata={"range": (0.0, 5.0)})
    min_radius_m: float = field(default=300.0, metadata={"range": (20.0, 1e6)})
    lat_range: tuple[float, float] = field(default=(-60.0, 60.0), metadata={"range": (-85.0, 85.0)})
    lon_range: tuple[float, float] = field(default=(-180.0, 180.0), metadata={"range": (-180.0, 180.0)})


@dataclass(frozen=True)
class GpsDraw:
    """One drive's receiver and map. rate_hz: fix rate; noise_m: 1-sigma error per axis (m),
    of which white_noise_m is white and the rest wanders with time constant error_tau_s (s);
    speed_noise_mps: speed error (m/s); lat0_deg, lon0_deg: the map origin (s = 0);
    heading_deg: the road's heading there (clockwise from north); piece_m, curvature: the
    curvature plan, consecutive pieces (m) of constant curvature (1/m, > 0 turns right);
    start_utc: the Unix time (s, UTC) of t = 0."""

    rate_hz: float
    noise_m: float
    lat0_deg: float
    lon0_deg: float
    heading_deg: float
    piece_m: tuple[float, ...] = ()
    curvature: tuple[float, ...] = ()
    start_utc: float = 0.0
    error_tau_s: float = 30.0
    white_noise_m: float = 0.3
    speed_noise_mps: float = 0.1

    def to_record(self) -> dict:
        """The JSON-able summary a drive's metadata keeps (the plan as its length and piece count)."""
        return {"rate_hz": self.rate_hz, "noise_m": self.noise_m, "origin_lat": self.lat0_deg,
                "origin_lon": self.lon0_deg, "heading_deg": self.heading_deg, "n_pieces": len(self.piece_m),
                "plan_m": float(sum(self.piece_m)), "error_tau_s": self.error_tau_s,
                "start_utc": datetime.fromtimestamp(self.start_utc, UTC).isoformat()}


def draw_gps(cfg: GpsConfig, rng: np.random.Generator, length_m: float = 5000.0) -> GpsDraw:
    """One drive's draw, with a curvature plan covering at least ``length_m`` of road. The
    scalar values are drawn first, in a fixed order, so ``length_m`` changes only the plan.
    Pieces are 100-400 m; a third are straight, the others have a curvature uniform in
    +-1/min_radius_m."""
    rate = float(cfg.rates_hz[int(rng.integers(len(cfg.rates_hz)))])
    noise = float(rng.uniform(*cfg.noise_m))
    # Origin uniform on the sphere's area within the latitude band.
    s0, s1 = (math.sin(math.radians(v)) for v in cfg.lat_range)
    lat0 = math.degrees(math.asin(float(rng.uniform(s0, s1))))
    lon0 = float(rng.uniform(*cfg.lon_range))
    heading = float(rng.uniform(0.0, 360.0))
    start = float(rng.uniform(*_START_EPOCH))
    pieces, kappa, total = [], [], 0.0
    while total < length_m:
        piece = float(rng.uniform(100.0, 400.0))
        straight, k = rng.random() < 1 / 3, float(rng.uniform(-1.0, 1.0)) / cfg.min_radius_m
        pieces.append(piece)
        kappa.append(0.0 if straight else k)
        total += piece
    return GpsDraw(rate_hz=rate, noise_m=noise, lat0_deg=lat0, lon0_deg=lon0, heading_deg=heading,
                   piece_m=tuple(pieces), curvature=tuple(kappa), start_utc=start,
                   error_tau_s=cfg.error_tau_s, white_noise_m=min(cfg.white_noise_m, noise),
                   speed_noise_mps=cfg.speed_noise_mps)


def _piece_starts(draw: GpsDraw) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(s, east, north, heading rad, curvature) at the start of each piece, the straight run
    after the plan included as a last piece of curvature 0."""
    lengths = np.asarray(draw.piece_m, dtype=float)
    kappa = np.append(np.asarray(draw.curvature, dtype=float), 0.0)
    s = np.concatenate([[0.0], np.cumsum(lengths)])
    e, n, h = np.zeros(len(s)), np.zeros(len(s)), np.zeros(len(s))
    h[0] = math.radians(draw.heading_deg)
    for i, length in enumerate(lengths):
        de, dn = _arc(length, h[i], kappa[i])
        e[i + 1], n[i + 1], h[i + 1] = e[i] + de, n[i] + dn, h[i] + kappa[i] * length
    return s, e, n, h, kappa


def _arc(u: np.ndarray | float, h0: np.ndarray | float, k: np.ndarray | float):
    """(east, north) offset after distance u along a circle arc of curvature k from heading h0
    (rad, clockwise from north); exact, and exact for k = 0 (sin(a)/a -> 1)."""
    half = np.asarray(k) * np.asarray(u) / 2
    chord = np.asarray(u) * np.sinc(half / np.pi)
    return chord * np.sin(h0 + half), chord * np.cos(h0 + half)


def map_path(s_m: np.ndarray, draw: GpsDraw) -> tuple[np.ndarray, np.ndarray]:
    """(east, north) in m of along-road distance ``s_m`` (m) on the drive's map; s < 0
    continues the first piece backwards, s beyond the plan runs straight on."""
    s_m = np.asarray(s_m, dtype=float)
    s0, e0, n0, h0, k = _piece_starts(draw)
    i = np.clip(np.searchsorted(s0, s_m, side="right") - 1, 0, len(s0) - 1)
    de, dn = _arc(s_m - s0[i], h0[i], k[i])
    return e0[i] + de, n0[i] + dn


def gauss_markov(n: int, dt: float, sigma: float, tau_s: float, rng: np.random.Generator,
                 dims: int = 2) -> np.ndarray:
    """(n, dims) samples every ``dt`` s of a stationary first-order Gauss-Markov process with
    std ``sigma`` and time constant ``tau_s`` (s), started from its stationary distribution."""
    phi = math.exp(-dt / tau_s)
    w = rng.standard_normal((n, dims)) * sigma
    w[1:] *= math.sqrt(1 - phi * phi)
    out = np.empty_like(w)
    if n:
        out[0] = w[0]
    for j in range(1, n):
        out[j] = phi * out[j - 1] + w[j]
    return out


def fix_times(duration_s: float, rate_hz: float) -> np.ndarray:
    """Fix times (s): 0, 1/rate, ... up to and including ``duration_s``."""
    n = int(math.floor(duration_s * rate_hz + 1e-9)) + 1
    return np.arange(n) / rate_hz


def receiver_track(t: np.ndarray, x: np.ndarray, speed: np.ndarray, draw: GpsDraw,
                   rng: np.random.Generator) -> pd.DataFrame:
    """The receiver's fixes over a drive whose truth trace is ``t`` (s, increasing, from 0),
    ``x`` (along-road position, m) and ``speed`` (m/s): columns t (s), east, north (m, with
    error), speed (m/s, with error, never negative), true_east, true_north (m, exact)."""
    t, x, speed = (np.asarray(a, dtype=float) for a in (t, x, speed))
    if len(t) < 2 or np.any(np.diff(t) <= 0):
        raise ValueError("receiver_track: the truth times must increase (at least 2 samples)")
    tf = fix_times(float(t[-1]), draw.rate_hz)
    true_e, true_n = map_path(np.interp(tf, t, x), draw)
    sigma_gm = math.sqrt(max(draw.noise_m**2 - draw.white_noise_m**2, 0.0))
    err = gauss_markov(len(tf), 1 / draw.rate_hz, sigma_gm, draw.error_tau_s, rng)
    err += rng.standard_normal(err.shape) * draw.white_noise_m
    v = np.interp(tf, t, speed) + rng.standard_normal(len(tf)) * draw.speed_noise_mps
    return pd.DataFrame({"t": tf, "east": true_e + err[:, 0], "north": true_n + err[:, 1],
                         "speed": np.maximum(v, 0.0), "true_east": true_e, "true_north": true_n})
