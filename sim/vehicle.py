"""Vehicle parameter sets and the MJCF fragment of a four-corner car.

Frame: x forward, y left, z up (m). Positions are relative to the vehicle origin, as in
the paper's Table I. The sprung body is rigid with a free joint; each corner has a
wheel on a vertical slide joint (spring + damper, travel limited by bump stops) and a
spin hinge. Tyre forces are applied by the drive runner (see ``sim.tyre``).

Springs and dampers are derived from target ride frequencies: the ride rate per corner
is k_r = m_corner (2 pi f)^2, the spring is k_s = k_r k_t / (k_t - k_r) in series with the
tyre k_t, and the damper gives the stated body damping ratio. Sampled cars (``sim.variety``)
are built by ``derive_vehicle``, which tunes each axle's quarter car instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from sim.mjcf import el

if TYPE_CHECKING:
    from sim.variety import CameraDraw, VehicleDraw

G = 9.81  # m/s^2

CORNERS = ("fl", "fr", "rl", "rr")


@dataclass(frozen=True)
class VehicleParams:
    """A car. Masses in kg, lengths in m, stiffness N/m, damping N s/m, frequency Hz."""

    name: str
    mass_kg: float
    com: tuple[float, float]  # (x, z) of the centre of mass of the whole car
    inertia_kgm2: tuple[float, float, float]  # sprung body Ixx, Iyy, Izz about its CoM
    front_axle_x: float
    rear_axle_x: float
    track_m: float
    wheel_radius_m: float
    unsprung_kg: float  # per corner
    tyre_stiffness: float  # N/m, radial, per tyre
    tyre_damping: float  # N s/m
    ride_hz: tuple[float, float]  # target body ride frequency, front and rear corners
    damping_ratio: float
    origin_height_m: float  # height of the vehicle origin above the road at rest
    camera_pos: tuple[float, float, float]
    camera_pitch_deg: float  # downward tilt of the camera's optical axis
    camera_roll_deg: float = 0.0  # about the optical axis, right-handed about forward: right side down
    camera_yaw_deg: float = 0.0  # about the body's vertical axis: > 0 looks left
    imu_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    travel_m: float = 0.075
    body_size: tuple[float, float, float] = (4.9, 1.86, 1.0)  # visual box (m)
    color: tuple[float, float, float] = (0.55, 0.05, 0.05)

    @property
    def wheelbase(self) -> float:
        return self.front_axle_x - self.rear_axle_x

    @property
    def sprung_kg(self) -> float:
        return self.mass_kg - 4 * self.unsprung_kg

    def corner_x(self, corner: str) -> float:
        return self.front_axle_x if corner[0] == "f" else self.rear_axle_x

    def corner_y(self, corner: str) -> float:
        return self.track_m / 2 if corner[1] == "l" else -self.track_m / 2

    def sprung_com(self) -> tuple[float, float]:
        """(x, z) of the sprung body's CoM (m) such that, with the four wheels at their
        static positions, the whole car's CoM is ``com``."""
        mu, ms = 4 * self.unsprung_kg, self.sprung_kg
        wx = (self.front_axle_x + self.rear_axle_x) / 2
        # Static wheel-centre height, before deflections: close enough for the CoM.
        wz = self.wheel_radius_m - self.origin_height_m
        return ((self.mass_kg * self.com[0] - mu * wx) / ms, (self.mass_kg * self.com[1] - mu * wz) / ms)

    def static_corner_load(self, corner: str) -> float:
        """Sprung mass (kg) carried by one corner at rest, from the sprung CoM position."""
        front_share = (self.sprung_com()[0] - self.rear_axle_x) / self.wheelbase
        share = front_share if corner[0] == "f" else 1 - front_share
        return self.sprung_kg * share / 2

    def ride_rate(self, corner: str) -> float:
        """Wheel-centre-to-ground ride rate (N/m) giving the target ride frequency."""
        f = self.ride_hz[0] if corner[0] == "f" else self.ride_hz[1]
        return self.static_corner_load(corner) * (2 * math.pi * f) ** 2

    def spring_rate(self, corner: str) -> float:
        kr = self.ride_rate(corner)
        return kr * self.tyre_stiffness / (self.tyre_stiffness - kr)

    def damper_rate(self, corner: str) -> float:
        return 2 * self.damping_ratio * math.sqrt(self.ride_rate(corner) * self.static_corner_load(corner))

    def wheel_hop_hz(self, corner: str) -> float:
        """Uncoupled wheel-hop estimate (Hz): unsprung mass between spring and tyre."""
        k = self.spring_rate(corner) + self.tyre_stiffness
        return math.sqrt(k / self.unsprung_kg) / (2 * math.pi)

    def static_tyre_deflection(self, corner: str) -> float:
        load = (self.static_corner_load(corner) + self.unsprung_kg) * G
        return load / self.tyre_stiffness

    def wheel_centre_z(self, corner: str) -> float:
        """Wheel centre z (m) relative to the vehicle origin at rest on a flat road."""
        return self.wheel_radius_m - self.static_tyre_deflection(corner) - self.origin_height_m

    def spring_ref(self, corner: str) -> float:
        """Slide-joint spring reference (m) so that the static load sits at zero travel."""
        return -self.static_corner_load(corner) * G / self.spring_rate(corner)


VEHICLES: dict[str, VehicleParams] = {
    # Lincoln MKZ, the paper's Table I: 1920 kg, CoM x=0.1 z=-0.2, camera (2.5, 0, 1.0),
    # IMU at the origin, travel +-7.5 cm. Wheelbase and track from the MKZ's spec sheet.
    "sedan": VehicleParams(
        name="sedan", mass_kg=1920, com=(0.1, -0.2), inertia_kgm2=(650, 3200, 3500),
        front_axle_x=1.5, rear_axle_x=-1.35, track_m=1.58, wheel_radius_m=0.34,
        unsprung_kg=45, tyre_stiffness=250e3, tyre_damping=150, ride_hz=(1.2, 1.3),
        damping_ratio=0.3, origin_height_m=0.6, camera_pos=(2.5, 0.0, 1.0),
        camera_pitch_deg=8.0,
    ),
    "suv": VehicleParams(
        name="suv", mass_kg=2300, com=(0.05, -0.1), inertia_kgm2=(900, 4200, 4500),
        front_axle_x=1.45, rear_axle_x=-1.45, track_m=1.68, wheel_radius_m=0.37,
        unsprung_kg=55, tyre_stiffness=280e3, tyre_damping=180, ride_hz=(1.1, 1.25),
        damping_ratio=0.28, origin_height_m=0.75, camera_pos=(2.3, 0.0, 1.15),
        camera_pitch_deg=9.0, body_size=(4.8, 1.95, 1.3), color=(0.1, 0.2, 0.4),
    ),
    "compact": VehicleParams(
        name="compact", mass_kg=1250, com=(0.15, -0.15), inertia_kgm2=(400, 1600, 1800),
        front_axle_x=1.35, rear_axle_x=-1.25, track_m=1.5, wheel_radius_m=0.31,
        unsprung_kg=35, tyre_stiffness=200e3, tyre_damping=120, ride_hz=(1.35, 1.5),
        damping_ratio=0.3, origin_height_m=0.55, camera_pos=(2.1, 0.0, 0.85),
        camera_pitch_deg=8.0, body_size=(4.0, 1.75, 0.9), color=(0.8, 0.8, 0.75),
    ),
}


def get_vehicle(name: str) -> VehicleParams:
    if name not in VEHICLES:
        raise ValueError(f"unknown vehicle {name!r}; allowed: {', '.join(sorted(VEHICLES))}")
    return VEHICLES[name]


TYRE_DAMPING_S = 6e-4  # tyre damping (N s/m) per unit tyre stiffness (N/m), as in the presets


def quarter_car_body(ms: float, mu: float, ks: np.ndarray | float, cs: np.ndarray | float,
                     kt: float, ct: float) -> tuple[np.ndarray, np.ndarray]:
    """Body mode of a quarter car (sprung ms and unsprung mu kg, suspension ks N/m and cs N s/m,
    tyre kt N/m, ct N s/m): undamped natural frequency (Hz) and damping ratio, element-wise
    over ks and cs."""
    ks, cs = np.broadcast_arrays(np.atleast_1d(np.asarray(ks, float)), np.atleast_1d(np.asarray(cs, float)))
    a = np.zeros((ks.size, 4, 4))
    a[:, 0, 2] = a[:, 1, 3] = 1.0
    a[:, 2] = np.stack([-ks / ms, ks / ms, -cs / ms, cs / ms], axis=1)
    a[:, 3] = np.stack([ks / mu, -(ks + kt) / mu, cs / mu, -(cs + ct) / mu], axis=1)
    lam = np.linalg.eigvals(a)
    pair = np.take_along_axis(lam, np.argsort(np.abs(lam), axis=1)[:, :2], axis=1)  # the slower pair
    wn = np.sqrt(np.abs(np.prod(pair, axis=1).real))
    return wn / (2 * np.pi), -pair.sum(axis=1).real / (2 * wn)


def series_spring(ms: float, kt: float, hz: float) -> float:
    """The presets' rule: the spring (N/m) whose series rate with the tyre gives ``hz``."""
    kr = ms * (2 * math.pi * hz) ** 2
    return kr * kt / (kt - kr)


def max_body_damping(ms: float, mu: float, ks: float, kt: float, ct: float) -> float:
    """The largest body damping ratio any damper gives the quarter car."""
    c = 2 * math.sqrt(ks * ms) * np.geomspace(0.02, 20.0, 64)
    return float(quarter_car_body(ms, mu, ks, c, kt, ct)[1].max())


def _damper_for(ms: float, mu: float, ks: float, kt: float, ct: float, zeta: float) -> float:
    """Damper (N s/m) giving the quarter car's body the damping ratio ``zeta``; NaN if none
    does (past a peak a stiffer damper locks the body onto the tyre and damps less)."""
    c = 2 * math.sqrt(ks * ms) * np.geomspace(0.02, 20.0, 64)
    for _ in range(2):  # a coarse grid, then a fine one around the answer
        z = quarter_car_body(ms, mu, ks, c, kt, ct)[1]
        top = int(np.argmax(z))
        if z[top] < zeta:
            return math.nan
        rising = np.maximum.accumulate(z[: top + 1])
        best = float(np.exp(np.interp(zeta, rising, np.log(c[: top + 1]))))
        c = best * np.geomspace(0.97, 1.03, 16)
    return best


def tune_corner(ms: float, mu: float, kt: float, ct: float, hz: float, zeta: float) -> tuple[float, float]:
    """Spring and damper (N/m, N s/m) giving the quarter car's body an undamped frequency of
    ``hz`` and a damping ratio of ``zeta``; NaNs if no damper reaches ``zeta``. The presets'
    rule (ride rate in series with the tyre, damper on the ride rate) ignores that the damper
    sees only the suspension's share of the body motion and that it stiffens the mode."""
    ks = series_spring(ms, kt, hz)
    for _ in range(6):
        cs = _damper_for(ms, mu, ks, kt, ct, zeta)
        if not math.isfinite(cs):
            return math.nan, math.nan
        f = float(quarter_car_body(ms, mu, ks, cs, kt, ct)[0][0])
        if abs(f / hz - 1) < 1e-4:
            break
        ks *= (hz / f) ** 2
    return ks, cs


def derive_vehicle(draw: VehicleDraw, camera: CameraDraw | None = None, name: str = "sampled") -> VehicleParams:
    """The car of a ``sim.variety`` draw with its camera mounted (none: a level camera at the
    origin).

    The origin (IMU) is above the car's centre of mass, ``clearance_m`` above the wheel
    centres; the camera sits ``camera.height_m`` above the road at rest and ``camera.lever_m``
    ahead of the sprung CoM. Spring and damper of each axle are tuned (``tune_corner``) so that
    its quarter car's body has the drawn ride frequency and damping ratio; the returned params'
    ride_hz and damping_ratio are the presets'-rule inputs that give those springs and dampers.
    Raises ValueError if no damper reaches the damping ratio."""
    origin_h = draw.wheel_radius_m + draw.clearance_m
    wb, front = draw.wheelbase_m, draw.front_weight
    mount = {} if camera is None else dict(
        camera_pitch_deg=camera.tilt_deg, camera_roll_deg=camera.roll_deg, camera_yaw_deg=camera.yaw_deg)
    v = VehicleParams(
        name=name, mass_kg=draw.mass_kg, com=(0.0, draw.cg_height_m - origin_h), inertia_kgm2=draw.inertia_kgm2,
        front_axle_x=(1 - front) * wb, rear_axle_x=-front * wb, track_m=draw.track_m,
        wheel_radius_m=draw.wheel_radius_m, unsprung_kg=draw.unsprung_kg, tyre_stiffness=draw.tyre_stiffness,
        tyre_damping=TYRE_DAMPING_S * draw.tyre_stiffness, ride_hz=draw.ride_hz,
        damping_ratio=draw.damping_ratio, origin_height_m=origin_h, camera_pos=(0.0, 0.0, 0.0),
        camera_pitch_deg=0.0, body_size=draw.body_size, color=draw.color,
    )
    # Tune each axle's quarter car, then express the result in the presets' parameters: the
    # ride frequency whose series rate gives that spring, and one damper ratio (the axles' mean).
    ride, ratio = [], []
    for corner, hz in zip(("fl", "rl"), draw.ride_hz, strict=True):
        load = v.static_corner_load(corner)
        ks, cs = tune_corner(load, v.unsprung_kg, v.tyre_stiffness, v.tyre_damping, hz, draw.damping_ratio)
        if not math.isfinite(ks):
            raise ValueError(f"vehicle: no damper gives body damping {draw.damping_ratio} with this tyre and spring")
        kr = ks * v.tyre_stiffness / (ks + v.tyre_stiffness)
        ride.append(math.sqrt(kr / load) / (2 * math.pi))
        ratio.append(cs / (2 * math.sqrt(kr * load)))
    cam = (0.0, 0.0, 0.0) if camera is None else (
        v.sprung_com()[0] + camera.lever_m, 0.0, camera.height_m - origin_h)
    return replace(v, ride_hz=tuple(ride), damping_ratio=sum(ratio) / 2, camera_pos=cam, **mount)


@dataclass(frozen=True)
class Camera:
    """Pinhole camera: image size (px), frame rate (Hz), vertical field of view (deg)."""

    width: int = field(default=320, metadata={"range": (64, 3840)})  # features needs >= 64x48 px
    height: int = field(default=240, metadata={"range": (48, 2160)})
    fps: int = field(default=30, metadata={"range": (5, 240)})
    fovy_deg: float = field(default=60.0, metadata={"range": (10.0, 150.0)})


def _wheel_inertia(unsprung_kg: float, r: float) -> tuple[float, float, float]:
    """Wheel inertia (kg m^2), spin axis twice the others, such that MuJoCo's A + B >= C
    still holds after the MJCF's 6-digit rounding."""
    i = float(f"{0.3 * unsprung_kg * r**2:.6g}")
    spin = float(f"{2 * i:.6g}")
    if spin > 2 * i:  # rounded up: step down one unit in the sixth digit
        spin -= 10.0 ** (math.floor(math.log10(spin)) - 5)
    return (i, spin, i)


def camera_axes(v: VehicleParams) -> tuple[float, ...]:
    """MuJoCo ``xyaxes`` of the front camera in the body frame: image right, image up.

    The mount is R = Rz(yaw) Ry(pitch) Rx(roll) applied to a level camera looking along +x
    (MuJoCo cameras look along their -z with +y up, so right = -y, up = +z): yaw turns it
    left, pitch > 0 tilts it down, roll then turns it about its own optical axis."""
    p, r, y = (math.radians(a) for a in (v.camera_pitch_deg, v.camera_roll_deg, v.camera_yaw_deg))
    sp, cp, sr, cr, sy, cy = math.sin(p), math.cos(p), math.sin(r), math.cos(r), math.sin(y), math.cos(y)
    right = (sy * cr - cy * sp * sr, -(sy * sp * sr + cy * cr), -cp * sr)
    up = (cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr)
    return tuple(a + 0.0 for a in (*right, *up))  # + 0.0 turns -0.0 into 0.0: identical MJCF text


def vehicle_mjcf(v: VehicleParams, camera: Camera, x0: float = 0.0) -> tuple[str, str, str]:
    """MJCF of the car at x0 (m): its <body>, its <sensor> entries and its <actuator>
    entries, as three XML strings to place in a model."""
    sprung = v.sprung_kg
    com_x, com_z = v.sprung_com()
    bx, by, bz = v.body_size
    r = v.wheel_radius_m
    i_wheel = _wheel_inertia(v.unsprung_kg, r)
    corners = [
        el("body",
           el("joint", name=f"susp_{c}", type="slide", axis=(0, 0, 1), stiffness=v.spring_rate(c),
              springref=v.spring_ref(c), damping=v.damper_rate(c), range=(-v.travel_m, v.travel_m),
              limited=True, solreflimit=(0.01, 1)),
           el("inertial", pos=(0, 0, 0), mass=float(v.unsprung_kg), diaginertia=i_wheel),
           el("site", name=f"hub_{c}", pos=(0, 0, 0)),
           el("body",
              el("joint", name=f"spin_{c}", type="hinge", axis=(0, 1, 0), damping=0.1),
              el("inertial", pos=(0, 0, 0), mass=1.0, diaginertia=(0.05, 0.1, 0.05)),
              el("geom", type="cylinder", size=(r, 0.11), euler=(math.pi / 2, 0, 0), rgba=(0.08, 0.08, 0.08, 1),
                 group=1),
              name=f"rim_{c}"),
           name=f"wheel_{c}", pos=(v.corner_x(c), v.corner_y(c), v.wheel_centre_z(c)))
        for c in CORNERS
    ]
    body = el(
        "body",
        el("freejoint", name="root"),
        el("inertial", pos=(com_x, 0, com_z), mass=float(sprung), diaginertia=v.inertia_kgm2),
        el("geom", type="box", size=(bx / 2, by / 2, bz / 4), pos=(0, 0, -bz / 8), rgba=(*v.color, 1), group=1),
        el("site", name="imu", pos=v.imu_pos),
        el("site", name="cam_mount", pos=v.camera_pos),
        el("camera", name="front", pos=v.camera_pos, xyaxes=camera_axes(v), fovy=camera.fovy_deg),
        *corners,
        name="chassis", pos=(x0, 0, v.origin_height_m),
    )
    sensors = "".join([
        el("accelerometer", name="acc", site="imu"),
        el("gyro", name="gyro", site="imu"),
        el("accelerometer", name="cam_acc", site="cam_mount"),
        *(el("framelinvel", name=f"hubvel_{c}", objtype="site", objname=f"hub_{c}") for c in CORNERS),
    ])
    actuators = "".join(el("velocity", name=f"spin_{c}", joint=f"spin_{c}", kv=20) for c in CORNERS)
    return body, sensors, actuators
