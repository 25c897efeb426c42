"""Continuous variety for generated drives: the vehicle, the camera and its mount, the speed.

Ranges live in frozen config dataclasses (``metadata={"range": ...}`` / ``{"keys": ...}``, the
convention ``pipeline.config.from_dict`` validates); one draw is a frozen dataclass of plain
fields. All randomness comes from the injected ``numpy.random.Generator``. Rejection (hold-out
bands, infeasible vehicles) redraws from the same generator, so the same seed gives the same
draw. ``sim.vehicle.derive_vehicle`` turns a draw into ``VehicleParams``.

Vehicle: size follows mass loosely (``size_spread``). The tyre is kept at least
``min_tyre_ratio`` times stiffer than the ride rate (a real car's is 5-10 times); draws
that break this are redrawn, so heavy cars cannot have the stiffest ride.

Lens (the contract of ``sim.imaging``): OpenCV's radial model r_d = r_u (1 + k1 r_u^2 + k2 r_u^4)
in coordinates normalised by the centre focal length, which ``fovy_deg`` gives. A wide lens
is drawn as its horizontal FOV, the share ``barrel`` by which it pulls the image corner in and
the share ``k2_share`` of that the r^4 term gives back (``sim.imaging.lens_coefficients``'s
parameters); ``wide_lens`` derives fovy_deg, k1 and k2 so that the middles of the image's left
and right edges see hfov_deg.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim.imaging import lens_coefficients
from sim.vehicle import TYRE_DAMPING_S, Camera, max_body_damping, series_spring

MAX_TRIES = 10_000
FPS_CHOICES = ("10", "12", "15", "20", "24", "25", "30", "50", "60")  # each divides 600 Hz physics
SIZE_CHOICES = ("320x240", "424x240", "640x360", "640x480", "960x540", "1280x720")
SPLITS = ("train", "val", "test")


def _u(rng: np.random.Generator, span: tuple[float, float], nd: int) -> float:
    return round(float(rng.uniform(*span)), nd)


def _coupled(rng: np.random.Generator, span: tuple[float, float], u: float, spread: float, nd: int) -> float:
    """A value in ``span`` whose position in it is drawn within +-spread of ``u`` (0..1)."""
    lo, hi = max(0.0, u - spread), min(1.0, u + spread)
    return round(span[0] + (span[1] - span[0]) * float(rng.uniform(lo, hi)), nd)


def _active(band: tuple[float, float]) -> bool:
    return band[1] > band[0]


def _inside(x: float, band: tuple[float, float]) -> bool:
    return _active(band) and band[0] <= x <= band[1]


def physical_inertia(inertia: tuple[float, float, float], margin: float = 0.98) -> tuple[float, float, float]:
    """Principal moments (kg m^2) with each at most ``margin`` times the sum of the other two:
    any rigid body's satisfy A + B >= C, and MuJoCo refuses a body that does not; a scattered
    box inertia can break it (a long, flat body's yaw moment). Rounded to 0.1 kg m^2."""
    a = list(inertia)
    for i in range(3):
        a[i] = min(a[i], margin * (sum(a) - a[i]))
    return tuple(round(v, 1) for v in a)


def _choose(rng: np.random.Generator, weights: dict[str, float]) -> str:
    keys = sorted(weights)  # sorted: the draw does not depend on the TOML's key order
    p = np.array([weights[k] for k in keys], float)
    return keys[int(rng.choice(len(keys), p=p / p.sum()))]


def _check_weights(name: str, weights: dict[str, float], allowed: tuple[str, ...]) -> None:
    bad = [k for k in weights if k not in allowed]
    if bad:
        raise ValueError(f"{name}.{bad[0]}: unknown key; allowed: {', '.join(allowed)}")
    if any(w < 0 for w in weights.values()) or sum(weights.values()) <= 0:
        raise ValueError(f"{name}: weights must be >= 0 and not all zero")


# --- vehicle ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class VehicleDraw:
    """One sampled car. Masses kg, lengths m, stiffness N/m, frequency Hz. bounce_hz and
    damping_ratio are the body's undamped bounce frequency and damping ratio (what a free-decay
    test measures, up to sqrt(1 - zeta^2) on the frequency)."""

    mass_kg: float
    bounce_hz: float
    ride_hz: tuple[float, float]  # front, rear corner ride frequency
    damping_ratio: float
    wheelbase_m: float
    track_m: float
    tyre_stiffness: float
    wheel_radius_m: float
    unsprung_kg: float  # per corner
    front_weight: float  # share of the car's weight on the front axle
    cg_height_m: float  # centre of mass above the road at rest
    clearance_m: float  # vehicle origin (the IMU) above the wheel centres
    inertia_kgm2: tuple[float, float, float]  # sprung body Ixx, Iyy, Izz
    body_size: tuple[float, float, float]  # visual box length, width, height
    color: tuple[float, float, float]


@dataclass(frozen=True)
class VehicleVariety:
    """Ranges a car is drawn from (uniform unless noted). A hold-out band (lo, hi) is never
    drawn unless sampling inside it; (0, 0) means none. With both bands set, a car is held
    out if it falls in either."""

    mass_kg: tuple[float, float] = field(default=(1000.0, 2800.0), metadata={"range": (600.0, 4000.0)})
    bounce_hz: tuple[float, float] = field(default=(0.9, 1.8), metadata={"range": (0.5, 3.0)})
    # Rear minus front ride frequency as a share of bounce_hz: ride_hz = bounce * (1 -+ split / 2).
    ride_split: tuple[float, float] = field(default=(0.0, 0.15), metadata={"range": (-0.3, 0.3)})
    damping_ratio: tuple[float, float] = field(default=(0.15, 0.45), metadata={"range": (0.05, 0.7)})
    wheelbase_m: tuple[float, float] = field(default=(2.3, 3.2), metadata={"range": (1.8, 4.0)})
    track_m: tuple[float, float] = field(default=(1.4, 1.75), metadata={"range": (1.2, 2.0)})
    tyre_stiffness: tuple[float, float] = field(default=(170e3, 340e3), metadata={"range": (80e3, 800e3)})
    wheel_radius_m: tuple[float, float] = field(default=(0.29, 0.40), metadata={"range": (0.2, 0.6)})
    unsprung_share: tuple[float, float] = field(default=(0.08, 0.12), metadata={"range": (0.03, 0.25)})
    front_weight: tuple[float, float] = field(default=(0.48, 0.60), metadata={"range": (0.3, 0.7)})
    cg_height_m: tuple[float, float] = field(default=(0.45, 0.75), metadata={"range": (0.3, 1.2)})
    clearance_m: tuple[float, float] = field(default=(0.2, 0.4), metadata={"range": (0.05, 0.8)})
    overhang_m: tuple[float, float] = field(default=(1.3, 2.1), metadata={"range": (0.5, 3.0)})
    body_height_m: tuple[float, float] = field(default=(0.9, 1.5), metadata={"range": (0.5, 3.0)})
    # How loosely wheelbase, track, wheel radius and tyre stiffness follow the mass, as a
    # share of each range (1 = independent of mass).
    size_spread: float = field(default=0.35, metadata={"range": (0.0, 1.0)})
    inertia_scatter: float = field(default=0.1, metadata={"range": (0.0, 0.5)})
    min_tyre_ratio: float = field(default=4.0, metadata={"range": (1.5, 20.0)})
    holdout_bounce_hz: tuple[float, float] = field(default=(0.0, 0.0), metadata={"range": (0.0, 3.0)})
    holdout_mass_kg: tuple[float, float] = field(default=(0.0, 0.0), metadata={"range": (0.0, 4000.0)})

    @property
    def has_holdout(self) -> bool:
        return _active(self.holdout_bounce_hz) or _active(self.holdout_mass_kg)

    def held_out(self, d: VehicleDraw) -> bool:
        """True if the car lies in a hold-out band."""
        return _inside(d.bounce_hz, self.holdout_bounce_hz) or _inside(d.mass_kg, self.holdout_mass_kg)

    def check(self, where: str = "vehicle") -> VehicleVariety:
        """Cross-field rules; a ValueError names the field."""
        for name, span in (("holdout_bounce_hz", self.bounce_hz), ("holdout_mass_kg", self.mass_kg)):
            band = getattr(self, name)
            if not _active(band):
                continue
            if band[1] < span[0] or band[0] > span[1]:
                raise ValueError(f"{where}.{name}: {list(band)} lies outside the sampled range {list(span)}")
            if band[0] <= span[0] and band[1] >= span[1]:
                raise ValueError(f"{where}.{name}: {list(band)} covers the whole sampled range {list(span)}")
        return self

    def feasible(self, d: VehicleDraw) -> bool:
        """The tyre is at least min_tyre_ratio times stiffer than each corner's ride rate, and
        some damper gives the body the drawn damping ratio."""
        sprung = d.mass_kg - 4 * d.unsprung_kg
        front = (d.mass_kg * d.front_weight - 2 * d.unsprung_kg) / sprung
        loads = (sprung * front / 2, sprung * (1 - front) / 2)
        if min(loads) <= 0 or any(d.tyre_stiffness < self.min_tyre_ratio * m * (2 * math.pi * f) ** 2
                                  for m, f in zip(loads, d.ride_hz, strict=True)):
            return False
        # Some damper must reach the drawn damping ratio. Tuning then softens the spring,
        # which only raises the reachable damping.
        ct = TYRE_DAMPING_S * d.tyre_stiffness
        return all(max_body_damping(m, d.unsprung_kg, series_spring(m, d.tyre_stiffness, f), d.tyre_stiffness, ct)
                   >= d.damping_ratio for m, f in zip(loads, d.ride_hz, strict=True))

    def draw(self, rng: np.random.Generator) -> VehicleDraw:
        """One unconstrained car (no hold-out or feasibility check)."""
        mass = _u(rng, self.mass_kg, 1)
        size = (mass - self.mass_kg[0]) / max(self.mass_kg[1] - self.mass_kg[0], 1e-9)
        s = self.size_spread
        bounce = _u(rng, self.bounce_hz, 4)
        split = float(rng.uniform(*self.ride_split))
        ride = (round(bounce * (1 - split / 2), 4), round(bounce * (1 + split / 2), 4))
        zeta = _u(rng, self.damping_ratio, 4)
        wheelbase = _coupled(rng, self.wheelbase_m, size, s, 4)
        track = _coupled(rng, self.track_m, size, s, 4)
        radius = _coupled(rng, self.wheel_radius_m, size, s, 4)
        kt = _coupled(rng, self.tyre_stiffness, size, s, 0)
        unsprung = round(mass * float(rng.uniform(*self.unsprung_share)) / 4, 2)
        front = _u(rng, self.front_weight, 4)
        cg = _u(rng, self.cg_height_m, 4)
        clearance = _u(rng, self.clearance_m, 4)
        body = (round(wheelbase + float(rng.uniform(*self.overhang_m)), 3),
                round(track + float(rng.uniform(0.2, 0.32)), 3), _u(rng, self.body_height_m, 3))
        # Box inertia of the sprung body; pitch and yaw scaled to the presets' values.
        ms, (bl, bw, bh) = mass - 4 * unsprung, body
        scatter = rng.uniform(1 - self.inertia_scatter, 1 + self.inertia_scatter, 3)
        box = (ms * (bw**2 + bh**2) / 12, 0.88 * ms * (bl**2 + bh**2) / 12, 0.88 * ms * (bl**2 + bw**2) / 12)
        inertia = physical_inertia(tuple(float(i * k) for i, k in zip(box, scatter, strict=True)))
        color = tuple(round(float(c), 3) for c in rng.uniform(0.05, 0.9, 3))
        return VehicleDraw(mass_kg=mass, bounce_hz=bounce, ride_hz=ride, damping_ratio=zeta,
                           wheelbase_m=wheelbase, track_m=track, tyre_stiffness=kt, wheel_radius_m=radius,
                           unsprung_kg=unsprung, front_weight=front, cg_height_m=cg, clearance_m=clearance,
                           inertia_kgm2=inertia, body_size=body, color=color)

    def sample(self, rng: np.random.Generator, inside_holdout: bool = False) -> VehicleDraw:
        """A feasible car outside the hold-out bands, or (``inside_holdout``) only inside them."""
        self.check()
        if inside_holdout and not self.has_holdout:
            raise ValueError("vehicle: inside_holdout needs holdout_bounce_hz or holdout_mass_kg")
        for _ in range(MAX_TRIES):
            d = self.draw(rng)
            if self.feasible(d) and self.held_out(d) == inside_holdout:
                return d
        raise ValueError(f"vehicle: no feasible car in {MAX_TRIES} draws; widen the ranges or lower min_tyre_ratio")


# --- camera ----------------------------------------------------------------------------------

def wide_lens(width: int, height: int, hfov_deg: float, barrel: float, k2_share: float
              ) -> tuple[float, float, float]:
    """(fovy_deg, k1, k2) of a lens whose image sees ``hfov_deg`` between the middles of its
    left and right edges and whose corner is pulled in by ``barrel`` of its radius, the r^4
    term giving back ``k2_share`` of the r^2 term there. fovy_deg is that of the centre focal
    length."""
    a = -barrel / (1 - k2_share)
    half_diag = math.hypot(width, height) / 2
    # With t = r_u / (corner's r_u), the lens maps t to t (1 + a t^2 - k2_share a t^4), which is
    # 1 - barrel at the corner; the edge (width / 2 of half_diag) solves for t by bisection.
    target, lo, hi = (1 - barrel) * (width / 2) / half_diag, 0.0, 1.0
    for _ in range(60):
        t = (lo + hi) / 2
        lo, hi = (t, hi) if t * (1 + a * t * t - k2_share * a * t**4) < target else (lo, t)
    t = (lo + hi) / 2
    ru_corner = math.tan(math.radians(hfov_deg) / 2) / t  # corner's undistorted radius (focal units)
    focal = half_diag / ((1 - barrel) * ru_corner)
    fovy = math.degrees(2 * math.atan((height / 2) / focal))
    return (fovy, *lens_coefficients(barrel, k2_share, width, height, fovy))  # the coefficients imaging applies


@dataclass(frozen=True)
class CameraDraw:
    """One sampled camera. Image px, fps Hz, angles deg, lengths m.

    fovy_deg is the vertical FOV of the centre focal length (``Intrinsics.from_fov``'s argument;
    for a pinhole, the render's); hfov_deg is the horizontal FOV between the middles of the
    image's side edges; k1, k2 are OpenCV radial coefficients at that focal length, and barrel,
    k2_share their sim.imaging parameters (all 0 for a pinhole). height_m is above the road at
    rest, lever_m ahead of the sprung body's centre of mass. Tilt > 0 looks down, yaw > 0 looks
    left, roll > 0 turns the camera right side down about its optical axis (the picture turns
    anticlockwise)."""

    width: int
    height: int
    fps: int
    wide: bool  # a wide (distorting) lens; else a pinhole
    fovy_deg: float
    hfov_deg: float
    k1: float
    k2: float
    barrel: float
    k2_share: float
    height_m: float
    tilt_deg: float
    roll_deg: float
    yaw_deg: float
    lever_m: float

    @property
    def lens(self) -> str:
        return "wide" if self.wide else "pinhole"

    @property
    def focal_px(self) -> float:
        """Focal length (px) at the image centre (square pixels)."""
        return (self.height / 2) / math.tan(math.radians(self.fovy_deg) / 2)

    def camera(self) -> Camera:
        """The camera of the delivered image. A wide lens renders wider than this: use the
        render size and FOV ``sim.imaging.FrameEffects`` asks for."""
        return Camera(width=self.width, height=self.height, fps=self.fps, fovy_deg=self.fovy_deg)


@dataclass(frozen=True)
class CameraVariety:
    """Ranges a camera and its mount are drawn from. Frame rate and size are drawn by weight
    (keys: FPS_CHOICES, SIZE_CHOICES); ``wide_share`` of cameras get a wide lens."""

    height_m: tuple[float, float] = field(default=(0.9, 2.2), metadata={"range": (0.3, 4.0)})
    tilt_deg: tuple[float, float] = field(default=(-2.0, 15.0), metadata={"range": (-30.0, 45.0)})
    roll_deg: tuple[float, float] = field(default=(-2.0, 2.0), metadata={"range": (-20.0, 20.0)})
    yaw_deg: tuple[float, float] = field(default=(-3.0, 3.0), metadata={"range": (-20.0, 20.0)})
    lever_m: tuple[float, float] = field(default=(1.0, 3.5), metadata={"range": (-2.0, 6.0)})
    fps_weights: dict[str, float] = field(
        default_factory=lambda: {"10": 1.0, "15": 1.0, "24": 1.0, "25": 1.0, "30": 2.0, "60": 1.0},
        metadata={"keys": FPS_CHOICES})
    size_weights: dict[str, float] = field(
        default_factory=lambda: {"320x240": 2.0, "424x240": 1.0, "640x360": 1.0, "640x480": 1.0,
                                 "960x540": 1.0, "1280x720": 1.0},
        metadata={"keys": SIZE_CHOICES})
    fovy_deg: tuple[float, float] = field(default=(35.0, 75.0), metadata={"range": (10.0, 150.0)})
    wide_share: float = field(default=0.2, metadata={"range": (0.0, 1.0)})
    wide_hfov_deg: tuple[float, float] = field(default=(100.0, 140.0), metadata={"range": (60.0, 160.0)})
    # The corner is pulled in by this share of its radius (sim.imaging's model is one-to-one
    # up to 0.3), and the r^4 term gives back this share of the r^2 term there.
    wide_barrel: tuple[float, float] = field(default=(0.15, 0.3), metadata={"range": (0.0, 0.3)})
    wide_k2_share: tuple[float, float] = field(default=(0.0, 0.4), metadata={"range": (0.0, 0.6)})

    def check(self, where: str = "camera") -> CameraVariety:
        _check_weights(f"{where}.fps_weights", self.fps_weights, FPS_CHOICES)
        _check_weights(f"{where}.size_weights", self.size_weights, SIZE_CHOICES)
        return self

    def sample(self, rng: np.random.Generator) -> CameraDraw:
        self.check()
        fps = int(_choose(rng, self.fps_weights))
        width, height = (int(n) for n in _choose(rng, self.size_weights).split("x"))
        mount = dict(height_m=_u(rng, self.height_m, 4), tilt_deg=_u(rng, self.tilt_deg, 3),
                     roll_deg=_u(rng, self.roll_deg, 3), yaw_deg=_u(rng, self.yaw_deg, 3),
                     lever_m=_u(rng, self.lever_m, 4))
        aspect = height / width
        if rng.random() >= self.wide_share:
            fovy = _u(rng, self.fovy_deg, 3)
            hfov = round(math.degrees(2 * math.atan(math.tan(math.radians(fovy) / 2) / aspect)), 3)
            return CameraDraw(width, height, fps, False, fovy, hfov, 0.0, 0.0, 0.0, 0.0, **mount)
        hfov, barrel = _u(rng, self.wide_hfov_deg, 3), _u(rng, self.wide_barrel, 4)
        share = _u(rng, self.wide_k2_share, 4)
        fovy, k1, k2 = wide_lens(width, height, hfov, barrel, share)
        return CameraDraw(width, height, fps, True, fovy, hfov, k1, k2, barrel, share, **mount)


# --- drive -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class DriveDraw:
    vehicle: VehicleDraw
    camera: CameraDraw
    speed_mps: float
    held_out: bool  # the car was drawn inside the hold-out bands

    def to_record(self) -> dict:
        """Flat columns for drives.parquet / drive.json."""
        v, c = self.vehicle, self.camera
        return {
            "fps": c.fps, "width": c.width, "height": c.height, "fovy_deg": c.fovy_deg,
            "focal_px": round(c.focal_px, 3), "lens": c.lens, "hfov_deg": c.hfov_deg, "k1": c.k1, "k2": c.k2,
            "barrel": c.barrel, "k2_share": c.k2_share,
            "cam_height_m": c.height_m, "cam_tilt_deg": c.tilt_deg, "cam_roll_deg": c.roll_deg,
            "cam_yaw_deg": c.yaw_deg, "cam_lever_m": c.lever_m,
            "mass_kg": v.mass_kg, "bounce_hz": v.bounce_hz, "ride_hz_front": v.ride_hz[0],
            "ride_hz_rear": v.ride_hz[1], "damping_ratio": v.damping_ratio, "wheelbase_m": v.wheelbase_m,
            "track_m": v.track_m, "tyre_stiffness": v.tyre_stiffness, "wheel_radius_m": v.wheel_radius_m,
            "unsprung_kg": v.unsprung_kg, "front_weight": v.front_weight, "cg_height_m": v.cg_height_m,
            "speed_mps": self.speed_mps, "held_out": self.held_out,
        }


@dataclass(frozen=True)
class DriveVariety:
    """Per-drive variety: a car, a camera and a speed (m/s). ``enabled = False`` keeps the
    presets. Drives of ``holdout_splits`` draw their car inside the hold-out bands, if any."""

    enabled: bool = True
    speed_mps: tuple[float, float] = field(default=(5.0, 30.0), metadata={"range": (3.0, 35.0)})
    holdout_splits: tuple[str, ...] = field(default=("test",), metadata={"choices": SPLITS})
    vehicle: VehicleVariety = field(default_factory=VehicleVariety)
    camera: CameraVariety = field(default_factory=CameraVariety)

    def check(self, where: str = "variety") -> DriveVariety:
        self.vehicle.check(f"{where}.vehicle")
        self.camera.check(f"{where}.camera")
        return self

    def inside_holdout(self, split: str) -> bool:
        """Whether a drive of ``split`` draws its car inside the hold-out bands."""
        return self.vehicle.has_holdout and split in self.holdout_splits

    def sample(self, rng: np.random.Generator, inside_holdout: bool = False) -> DriveDraw:
        """One drive's draw. Car, camera and speed use independent child generators, so a
        hold-out band (which redraws cars) does not change the cameras or speeds."""
        vrng, crng, srng = rng.spawn(3)
        car = self.vehicle.sample(vrng, inside_holdout)
        return DriveDraw(vehicle=car, camera=self.camera.sample(crng),
                         speed_mps=_u(srng, self.speed_mps, 3), held_out=inside_holdout)
