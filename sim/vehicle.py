"""Vehicle parameter sets and the MJCF fragment of a four-corner car.

Frame: x forward, y left, z up (m). Positions are relative to the vehicle origin, as in
the paper's Table I. The sprung body is rigid with a free joint; each corner has a
wheel on a vertical slide joint (spring + damper, travel limited by bump stops) and a
spin hinge. Tyre forces are applied by the drive runner (see ``sim.tyre``).

Springs and dampers are derived from target ride frequencies: the ride rate per corner
is k_r = m_corner (2 pi f)^2, the spring is k_s = k_r k_t / (k_t - k_r) in series with the
tyre k_t, and the damper gives the stated body damping ratio.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from sim.mjcf import el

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


@dataclass(frozen=True)
class Camera:
    """Pinhole camera: image size (px), frame rate (Hz), vertical field of view (deg)."""

    width: int = field(default=320, metadata={"range": (64, 3840)})  # features needs >= 64x48 px
    height: int = field(default=240, metadata={"range": (48, 2160)})
    fps: int = field(default=30, metadata={"range": (5, 240)})
    fovy_deg: float = field(default=60.0, metadata={"range": (10.0, 150.0)})


def vehicle_mjcf(v: VehicleParams, camera: Camera, x0: float = 0.0) -> tuple[str, str, str]:
    """MJCF of the car at x0 (m): its <body>, its <sensor> entries and its <actuator>
    entries, as three XML strings to place in a model."""
    sprung = v.sprung_kg
    com_x, com_z = v.sprung_com()
    pitch = math.radians(v.camera_pitch_deg)
    # MuJoCo cameras look along their -z with +y up: x_cam = right (-y), y_cam tilted up.
    cam_axes = (0, -1, 0, math.sin(pitch), 0, math.cos(pitch))
    bx, by, bz = v.body_size
    r = v.wheel_radius_m
    i_wheel = 0.3 * v.unsprung_kg * r**2
    corners = [
        el("body",
           el("joint", name=f"susp_{c}", type="slide", axis=(0, 0, 1), stiffness=v.spring_rate(c),
              springref=v.spring_ref(c), damping=v.damper_rate(c), range=(-v.travel_m, v.travel_m),
              limited=True, solreflimit=(0.01, 1)),
           el("inertial", pos=(0, 0, 0), mass=float(v.unsprung_kg), diaginertia=(i_wheel, 2 * i_wheel, i_wheel)),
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
        el("camera", name="front", pos=v.camera_pos, xyaxes=cam_axes, fovy=camera.fovy_deg),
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
