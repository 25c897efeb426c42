"""Road synthesis: ISO 8608 random profiles per wheel track, labeled defects, IRI.

A road is a list of labeled segments along x (m) plus two height profiles, one per
wheel track (m). Smooth segments are ISO 8608 class A, rough ones classes B-E. Bumps,
humps and potholes are superposed on the profile and listed as events with exact
extents. Everything is drawn from an injected ``numpy.random.Generator``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

#: ISO 8608 class means of the displacement PSD at n0 = 0.1 cycle/m, in m^3.
ISO8608_GD_N0 = {"A": 16e-6, "B": 64e-6, "C": 256e-6, "D": 1024e-6, "E": 4096e-6}
ISO8608_N0 = 0.1  # cycle/m
ISO8608_N_RANGE = (0.011, 2.83)  # cycle/m
BUMP_SHAPES = ("sinusoidal", "circular", "parabolic")
TRACKS = ("left", "right")

# Golden Car (Sayers 1995), parameters normalised by the sprung mass.
GOLDEN_CAR = {"k1": 653.0, "k2": 63.3, "c": 6.0, "mu": 0.15}
IRI_SPEED_MPS = 80 / 3.6
IRI_BASE_M = 0.25
IRI_LEAD_IN_M = 11.0


@dataclass(frozen=True)
class RoadConfig:
    """How roads are drawn. Lengths in m, heights in m."""

    dx_m: float = field(default=0.02, metadata={"range": (0.005, 0.1)})
    rough_fraction: float = field(default=0.4, metadata={"range": (0.0, 1.0)})
    rough_classes: tuple[str, ...] = field(
        default=("B", "C", "D", "E"), metadata={"choices": ("B", "C", "D", "E")}
    )
    defect_mix: dict[str, float] = field(
        default_factory=lambda: {"bump": 0.35, "hump": 0.15, "pothole": 0.5},
        metadata={"keys": ("bump", "hump", "pothole")},
    )
    bump_height_m: tuple[float, float] = field(default=(0.05, 0.10), metadata={"range": (0.05, 0.10)})
    bump_length_m: tuple[float, float] = field(default=(0.3, 0.9), metadata={"range": (0.3, 0.9)})
    hump_height_m: tuple[float, float] = field(default=(0.075, 0.10), metadata={"range": (0.075, 0.10)})
    hump_length_m: tuple[float, float] = field(default=(3.7, 4.3), metadata={"range": (3.7, 4.3)})
    pothole_depth_m: tuple[float, float] = field(default=(0.03, 0.10), metadata={"range": (0.03, 0.10)})
    pothole_length_m: tuple[float, float] = field(default=(0.3, 1.2), metadata={"range": (0.3, 1.2)})
    pothole_both_tracks: float = field(default=0.25, metadata={"range": (0.0, 1.0)})
    blend_m: float = field(default=2.0, metadata={"range": (0.0, 20.0)})
    # Scale on the heights of smooth road (ISO 8608 class A); 0 draws a flat road, where a
    # still camera's true vertical acceleration is zero. Hashed only when set (see config_hash).
    smooth_scale: float = field(default=1.0, metadata={"range": (0.0, 1.0), "hash_if_set": True})


@dataclass
class Road:
    """A synthesized road.

    x: sample positions (m); z: heights (m) with shape (2, len(x)) for the left and right
    track; segments: one row per labeled segment; events: one row per rough segment,
    bump, hump or pothole (the ``events.parquet`` contract, without axle times).
    """

    x: np.ndarray
    z: np.ndarray
    segments: pd.DataFrame
    events: pd.DataFrame

    @property
    def dx(self) -> float:
        return float(self.x[1] - self.x[0])


def iso8608_profile(n_samples: int, dx: float, gd_n0: float, rng: np.random.Generator) -> np.ndarray:
    """Random profile (m) whose displacement PSD is Gd(n) = gd_n0 * (n/n0)^-2.

    Built as a sum of cosines at the FFT frequencies k/(N dx) in the ISO band, each with
    amplitude sqrt(2 Gd(n) dn) and a uniform random phase, so the variance equals the
    integral of the PSD over the band.
    """
    n = np.fft.rfftfreq(n_samples, dx)
    dn = n[1] - n[0]
    if dn > ISO8608_N_RANGE[0]:
        raise ValueError(
            f"profile of {n_samples * dx:.1f} m is too short to hold the ISO 8608 band; "
            f"need at least {1 / ISO8608_N_RANGE[0]:.0f} m"
        )
    in_band = (n >= ISO8608_N_RANGE[0]) & (n <= ISO8608_N_RANGE[1])
    amp = np.zeros_like(n)
    amp[in_band] = np.sqrt(2 * gd_n0 * (n[in_band] / ISO8608_N0) ** -2 * dn)
    phase = rng.uniform(0, 2 * np.pi, n.size)
    spectrum = amp * np.exp(1j * phase) * n_samples / 2
    return np.fft.irfft(spectrum, n_samples)


def defect_profile(kind: str, x_local: np.ndarray, length: float, height: float) -> np.ndarray:
    """Height change (m) of one defect at x_local (m from its start), zero outside it.

    kind: sinusoidal, circular, parabolic or hump (raised, ``height`` m) or pothole
    (lowered by ``height`` m, flat bottom, edges sloping over min(depth, length/4)).
    """
    inside = (x_local >= 0) & (x_local <= length)
    u = np.clip(x_local / length, 0.0, 1.0)
    if kind in ("sinusoidal", "hump"):
        z = height * 0.5 * (1 - np.cos(2 * np.pi * u))
    elif kind == "parabolic":
        z = 4 * height * u * (1 - u)
    elif kind == "circular":
        radius = (length**2 / 4 + height**2) / (2 * height)
        z = np.sqrt(radius**2 - (length * (u - 0.5)) ** 2) - (radius - height)
    elif kind == "pothole":
        edge = min(height, length / 4)
        z = -height * np.clip(np.minimum(x_local, length - x_local) / edge, 0.0, 1.0)
    else:
        raise ValueError(f"unknown defect kind {kind!r}")
    return np.where(inside, z, 0.0)


def golden_car_response(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Discrete (b, a) filter from profile height (m) to the Golden Car's suspension
    rate zs' - zu' (m/s), zero-order hold at time step dt (s)."""
    k1, k2, c, mu = (GOLDEN_CAR[k] for k in ("k1", "k2", "c", "mu"))
    a = np.array(
        [
            [0, 1, 0, 0],
            [-k2, -c, k2, c],
            [0, 0, 0, 1],
            [k2 / mu, c / mu, -(k1 + k2) / mu, -c / mu],
        ]
    )
    b = np.array([[0], [0], [0], [k1 / mu]])
    cmat = np.array([[0, 1, 0, -1]])
    from scipy import signal  # here, not at the top: reading a RoadConfig must stay light

    ad, bd, cd, dd, _ = signal.cont2discrete((a, b, cmat, np.zeros((1, 1))), dt, method="zoh")
    num, den = signal.ss2tf(ad, bd, cd, dd)
    return num[0], den


def iri(profile: np.ndarray, dx: float, lead_in_m: float = IRI_LEAD_IN_M) -> float:
    """International Roughness Index (m/km) of ``profile`` (m, spacing dx m).

    Golden Car at 80 km/h on the 250 mm moving average of the profile. The first
    ``lead_in_m`` metres only initialise the model (its state starts on the mean slope of
    that stretch, as in Sayers' procedure) and are not accumulated.
    """
    profile = np.asarray(profile, dtype=float)
    lead = int(round(lead_in_m / dx))
    if profile.size < lead + 2:
        raise ValueError(f"profile of {profile.size * dx:.2f} m is shorter than the lead-in")
    base = max(1, int(round(IRI_BASE_M / dx)))
    # Odd reflection continues a slope straight, so the average does not bend the ends.
    pad = (base // 2, base - 1 - base // 2)
    y = np.convolve(np.pad(profile, pad, mode="reflect", reflect_type="odd"),
                    np.ones(base) / base, mode="valid")
    x = np.arange(y.size) * dx
    # A constant slope is an exact steady state of the quarter car (zs = zu = y, no
    # suspension motion), so starting on the lead-in slope equals removing that ramp.
    i_ref = max(lead, 1)
    slope = (y[i_ref] - y[0]) / (i_ref * dx)
    y = y - (y[0] + slope * x)
    num, den = golden_car_response(dx / IRI_SPEED_MPS)
    from scipy import signal

    rate = signal.lfilter(num, den, y)
    return float(np.mean(np.abs(rate[lead:])) / IRI_SPEED_MPS * 1000.0)


def _span(x0: float, x1: float, dx: float, n: int) -> tuple[int, int]:
    return int(round(x0 / dx)), min(n, int(round(x1 / dx)) + 1)


def _segment_iri(z: np.ndarray, dx: float, i0: int, i1: int) -> float:
    lead = int(round(IRI_LEAD_IN_M / dx))
    start = max(0, i0 - lead)
    return iri(z[start:i1], dx, lead_in_m=(i0 - start) * dx if i0 - start >= 2 else 2 * dx)


def _layout_segments(
    length_m: float,
    lead_in_m: float,
    segment_len_m: tuple[float, float],
    cfg: RoadConfig,
    rng: np.random.Generator,
) -> list[tuple[float, float, str, str]]:
    """(x_start, x_end, label, iso_class) covering [0, length_m]; the lead-in is smooth."""
    out = [(0.0, min(lead_in_m, length_m), "smooth", "A")]
    x = out[0][1]
    while x < length_m - 1e-9:
        seg = rng.uniform(*segment_len_m)
        end = min(length_m, x + seg)
        if length_m - end < segment_len_m[0] / 2:
            end = length_m
        if cfg.rough_classes and rng.random() < cfg.rough_fraction:
            out.append((x, end, "rough", str(rng.choice(cfg.rough_classes))))
        else:
            out.append((x, end, "smooth", "A"))
        x = end
    return out


def _draw_defects(
    start_m: float, end_m: float, gap_m: tuple[float, float], cfg: RoadConfig, rng: np.random.Generator
) -> list[dict]:
    kinds = list(cfg.defect_mix)
    weights = np.array([cfg.defect_mix[k] for k in kinds], dtype=float)
    if weights.sum() <= 0:
        return []
    weights = weights / weights.sum()
    out = []
    x = start_m + rng.uniform(*gap_m) / 2
    while True:
        what = str(rng.choice(kinds, p=weights))
        if what == "pothole":
            kind, label = "pothole", "pothole"
            length, amp = rng.uniform(*cfg.pothole_length_m), rng.uniform(*cfg.pothole_depth_m)
            if rng.random() < cfg.pothole_both_tracks:
                tracks = "both"
            else:
                tracks = str(rng.choice(TRACKS))
        elif what == "hump":
            kind, label, tracks = "hump", "bump", "both"
            length, amp = rng.uniform(*cfg.hump_length_m), rng.uniform(*cfg.hump_height_m)
        else:
            kind, label, tracks = str(rng.choice(BUMP_SHAPES)), "bump", "both"
            length, amp = rng.uniform(*cfg.bump_length_m), rng.uniform(*cfg.bump_height_m)
        if x + length > end_m:
            return out
        out.append(
            {"label": label, "kind": kind, "x_start": x, "x_end": x + length,
             "amplitude_m": amp, "tracks": tracks}
        )
        x += length + rng.uniform(*gap_m)


def generate_road(
    cfg: RoadConfig,
    length_m: float,
    rng: np.random.Generator,
    *,
    lead_in_m: float = 30.0,
    segment_len_m: tuple[float, float] = (40.0, 100.0),
    defect_gap_m: tuple[float, float] = (30.0, 60.0),
) -> Road:
    """Draw a labeled road of ``length_m`` metres.

    The first ``lead_in_m`` metres are smooth and defect-free. Segment lengths and the
    spacing between defects (m) are chosen by the caller, usually from the drive speed so
    that events are separated in time.
    """
    dx = cfg.dx_m
    n = int(np.ceil(length_m / dx)) + 1
    x = np.arange(n) * dx
    segs = _layout_segments(length_m, lead_in_m, segment_len_m, cfg, rng)

    # One unit-PSD profile per track, scaled by sqrt(Gd(n0)) of the local class. The scale
    # is blended over blend_m so that class changes do not introduce steps.
    n_gen = max(n, int(np.ceil(2.2 / ISO8608_N_RANGE[0] / dx)))
    unit = np.stack([iso8608_profile(n_gen, dx, 1.0, rng)[:n] for _ in TRACKS])
    # The grid may run a fraction of dx past length_m: it keeps the last segment's class.
    def height_scale(label: str, cls: str) -> float:
        return float(np.sqrt(ISO8608_GD_N0[cls])) * (cfg.smooth_scale if label == "smooth" else 1.0)

    scale = np.full(n, height_scale(*segs[-1][2:]))
    for x0, x1, label, cls in segs:
        scale[(x >= x0) & (x <= x1)] = height_scale(label, cls)
    width = int(round(cfg.blend_m / dx))
    if width > 1:
        scale = np.convolve(np.pad(scale, width // 2, mode="edge"), np.ones(width) / width,
                            mode="same")[width // 2: width // 2 + n]
    z = unit * scale
    base_iri = [[_segment_iri(z[t], dx, *_span(x0, x1, dx, n)) for t in range(len(TRACKS))]
                for x0, x1, _, _ in segs]

    defects = _draw_defects(lead_in_m, length_m, defect_gap_m, cfg, rng)
    for d in defects:
        shape = defect_profile(d["kind"], x - d["x_start"], d["x_end"] - d["x_start"],
                               d["amplitude_m"])
        for t, name in enumerate(TRACKS):
            if d["tracks"] in ("both", name):
                z[t] += shape

    rows = []
    for i, (x0, x1, label, cls) in enumerate(segs):
        iri_lr = [_segment_iri(z[t], dx, *_span(x0, x1, dx, n)) for t in range(len(TRACKS))]
        rows.append({"segment": i, "label": label, "iso_class": cls, "x_start": x0,
                     "x_end": x1, "iri_left": iri_lr[0], "iri_right": iri_lr[1],
                     "iri": float(np.mean(iri_lr)), "iri_profile": float(np.mean(base_iri[i]))})
    segments = pd.DataFrame(rows)
    return Road(x=x, z=z, segments=segments, events=_events_table(segments, defects))


#: Severity is unitless in [0, 1]: defect height or depth over 10 cm; rough: class B..E.
SEVERITY_REF_M = 0.10
ROUGH_SEVERITY = {"B": 0.25, "C": 0.5, "D": 0.75, "E": 1.0}
EVENT_COLUMNS = ["label", "kind", "x_start", "x_end", "severity", "amplitude_m", "tracks",
                 "iso_class", "iri"]


def _events_table(segments: pd.DataFrame, defects: list[dict]) -> pd.DataFrame:
    rows = []
    for s in segments[segments.label == "rough"].itertuples():
        rows.append({"label": "rough", "kind": f"iso8608_{s.iso_class}", "x_start": s.x_start,
                     "x_end": s.x_end, "severity": ROUGH_SEVERITY[s.iso_class],
                     "amplitude_m": np.nan, "tracks": "both", "iso_class": s.iso_class,
                     "iri": s.iri})
    for d in defects:
        rows.append({**d, "severity": min(1.0, d["amplitude_m"] / SEVERITY_REF_M),
                     "iso_class": "", "iri": np.nan})
    return events_frame(rows)


def events_frame(rows: list[dict]) -> pd.DataFrame:
    """The events table (EVENT_COLUMNS, typed), sorted by x_start."""
    events = pd.DataFrame(rows, columns=EVENT_COLUMNS).astype(
        {"x_start": float, "x_end": float, "severity": float, "amplitude_m": float, "iri": float,
         "label": str, "kind": str, "tracks": str, "iso_class": str})
    return events.sort_values("x_start", kind="stable").reset_index(drop=True)
