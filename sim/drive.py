"""One simulated drive: MuJoCo physics, tyre forces, IMU, camera frames, ground truth.

The car starts at rest-equilibrium at the configured speed and a PI controller holds
that speed. Physics runs at ``physics_hz``; IMU samples and camera frames are taken on
exact multiples of the physics step, so their time stamps are exact: IMU sample i is at
i / imu_hz s and frame k at k / fps s. The accelerometers report proper acceleration in
the body frame (a car at rest reads +9.81 m/s^2 on z).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from sim.road import Road, RoadConfig, generate_road
from sim.scene import SceneConfig, SceneStyle, Traffic, draw_style, scene_mjcf
from sim.tyre import ring_envelope, tyre_force
from sim.vehicle import CORNERS, Camera, G, VehicleParams, vehicle_mjcf

if TYPE_CHECKING:
    import mujoco
# mujoco itself is imported where a drive runs, so that reading a config (SimConfig) does
# not load it: `pipeline score` and friends never need the simulator.

IMU_COLUMNS = ["t", "acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z", "cam_acc_z"]
TRUTH_COLUMNS = ["t", "frame", "x", "y", "heave", "roll", "pitch", "yaw", "speed",
                 *(f"travel_{c}" for c in CORNERS)]
START_X_M = 5.0  # vehicle origin at t = 0; the road starts at x = 0


@dataclass(frozen=True)
class SimConfig:
    """Physics and sensor rates (Hz), and how the road is laid out in time (s)."""

    physics_hz: int = field(default=600, metadata={"range": (200, 20000)})
    imu_hz: int = field(default=200, metadata={"range": (50, 2000)})
    lead_in_s: float = field(default=2.5, metadata={"range": (0.5, 60.0)})
    segment_s: tuple[float, float] = field(default=(5.0, 12.0), metadata={"range": (1.0, 600.0)})
    defect_gap_s: tuple[float, float] = field(default=(3.5, 7.0), metadata={"range": (2.5, 600.0)})
    speed_gain: float = field(default=1.5, metadata={"range": (0.0, 20.0)})  # 1/s
    lateral_stiffness: float = field(default=60e3, metadata={"range": (0.0, 1e6)})  # N/rad


@dataclass(frozen=True)
class DriveSpec:
    """What one drive is: vehicle, target speed (m/s), duration (s) and its seed."""

    vehicle: VehicleParams
    speed_mps: float
    duration_s: float
    seed: int


@dataclass
class DriveResult:
    imu: pd.DataFrame
    truth: pd.DataFrame
    events: pd.DataFrame
    segments: pd.DataFrame
    road: Road
    timings: dict[str, float]
    n_frames: int
    scene: dict = field(default_factory=dict)  # the scene's sampled values (``scene_record``)


def scene_record(style: SceneStyle) -> dict:
    """The flat, JSON-able record of a drive's scene: surface (slab length m), light, shadows,
    traffic and parked cars (densities per km, counts), and a traffic class for slicing."""
    n = style.n_moving
    return {"surface": style.surface, "slab_m": style.slab_m, "dusk": style.dusk, "shadows": style.shadows,
            "n_shadows": style.n_shadows, "light_elevation_deg": style.light_elevation_deg,
            "traffic_ahead_per_km": style.traffic_ahead_per_km,
            "traffic_oncoming_per_km": style.traffic_oncoming_per_km, "n_moving": n, "n_parked": style.n_parked,
            "traffic": "none" if n == 0 else ("light" if n < 6 else "dense"), "roadside_density": style.density}


def road_for(spec: DriveSpec, sim: SimConfig, road_cfg: RoadConfig, rng: np.random.Generator) -> Road:
    """The road of a drive: long enough for the whole drive plus the car's overhang."""
    v = spec.speed_mps
    length = START_X_M + v * spec.duration_s + spec.vehicle.front_axle_x + 15.0
    return generate_road(
        road_cfg, length, rng,
        lead_in_m=START_X_M + spec.vehicle.front_axle_x + v * sim.lead_in_s,
        segment_len_m=(v * sim.segment_s[0], v * sim.segment_s[1]),
        defect_gap_m=(v * sim.defect_gap_s[0], v * sim.defect_gap_s[1]),
    )


def build_model(spec: DriveSpec, road: Road, camera: Camera, scene: SceneConfig,
                sim: SimConfig, rng: np.random.Generator) -> mujoco.MjModel:
    return build_scene_model(spec, road, camera, scene, sim, rng)[0]


def build_scene_model(spec: DriveSpec, road: Road, camera: Camera, scene: SceneConfig,
                      sim: SimConfig, rng: np.random.Generator) -> tuple[mujoco.MjModel, SceneStyle]:
    """The drive's MuJoCo model and the scene style drawn for it (counts filled in)."""
    import mujoco

    style = draw_style(scene, rng)
    parts = scene_mjcf(
        float(road.x[-1]), road.events, spec.vehicle.track_m, style, scene, rng,
        offscreen=(camera.width, camera.height))
    body, sensors, actuators = vehicle_mjcf(spec.vehicle, camera, x0=START_X_M)
    xml = f"""<mujoco model="roadvib_drive">
  <option timestep="{1 / sim.physics_hz}" integrator="implicitfast" gravity="0 0 {-G}"/>
  <statistic extent="100" center="0 0 0"/>
  <visual>{parts.visual}
  </visual>
  <default><geom contype="0" conaffinity="0"/></default>
  <asset>{parts.asset}</asset>
  <worldbody>
    {parts.world}
    {body}
    {parts.bodies}
  </worldbody>
  {parts.custom}
  <actuator>{actuators}
  </actuator>
  <sensor>{sensors}
  </sensor>
</mujoco>"""
    return mujoco.MjModel.from_xml_string(xml, assets=parts.assets), parts.style


def _euler(quat: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw (rad) of a unit quaternion (w, x, y, z), ZYX convention.
    Right-handed about x forward, y left, z up: pitch > 0 is nose down."""
    w, x, y, z = quat
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


class _Car:
    """Index bookkeeping and per-step forces for the car inside a model."""

    def __init__(self, model: mujoco.MjModel, v: VehicleParams, road: Road, sim: SimConfig):
        self.v, self.sim = v, sim
        self.chassis = model.body("chassis").id
        self.wheels = np.array([model.body(f"wheel_{c}").id for c in CORNERS])
        self.susp_q = np.array([model.joint(f"susp_{c}").qposadr[0] for c in CORNERS])
        self.spin_v = np.array([model.joint(f"spin_{c}").dofadr[0] for c in CORNERS])
        self.track = np.array([0 if c[1] == "l" else 1 for c in CORNERS])
        self.sens = {n: slice(model.sensor(n).adr[0], model.sensor(n).adr[0] + 3)
                     for n in ("acc", "gyro", "cam_acc")}
        hubvel = np.array([model.sensor(f"hubvel_{c}").adr[0] for c in CORNERS])
        self.hubvel = hubvel[:, None] + np.arange(3)  # (4, 3) sensordata indices
        self.road_x = road.x
        self.dx = road.dx
        self.env = np.stack([ring_envelope(road.z[t], road.dx, v.wheel_radius_m) for t in (0, 1)])
        self.slope = np.gradient(self.env, road.dx, axis=1)
        self.integral = 0.0

    def surface(self, xw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        i = np.clip((xw - self.road_x[0]) / self.dx, 0, self.road_x.size - 1.001)
        i0 = i.astype(int)
        f = i - i0
        z = self.env[self.track, i0] * (1 - f) + self.env[self.track, i0 + 1] * f
        s = self.slope[self.track, i0] * (1 - f) + self.slope[self.track, i0 + 1] * f
        return z, s

    def apply_forces(self, data: mujoco.MjData, target_speed: float, dt: float) -> None:
        v = self.v
        pos = data.xpos[self.wheels]
        vel = data.sensordata[self.hubvel]
        z_road, slope = self.surface(pos[:, 0])
        deflection = z_road + v.wheel_radius_m - pos[:, 2]
        rate = slope * vel[:, 0] - vel[:, 2]
        fz = tyre_force(deflection, rate, v.tyre_stiffness, v.tyre_damping)
        speed = max(vel[:, 0].mean(), 1.0)
        lateral = -self.sim.lateral_stiffness * vel[:, 1] / speed
        frc = data.xfrc_applied
        frc[self.wheels, 0] = -fz * slope
        frc[self.wheels, 1] = lateral
        frc[self.wheels, 2] = fz
        err = target_speed - data.qvel[0]
        self.integral += err * dt
        gain = self.sim.speed_gain
        frc[self.chassis, 0] = v.mass_kg * gain * (err + 0.25 * gain * self.integral)
        data.ctrl[:] = data.qvel[0] / v.wheel_radius_m

    def settle(self, model: mujoco.MjModel, data: mujoco.MjData, speed: float) -> None:
        """Start at rest equilibrium over the local road height, moving at ``speed``."""
        import mujoco

        mujoco.mj_forward(model, data)
        z_road, _ = self.surface(data.xpos[self.wheels][:, 0])
        data.qpos[2] += z_road.mean()
        data.qvel[0] = speed
        data.qvel[self.spin_v] = speed / self.v.wheel_radius_m


def run_drive(
    spec: DriveSpec,
    camera: Camera,
    sim: SimConfig,
    road_cfg: RoadConfig,
    scene: SceneConfig,
    frame_sink: Callable[[np.ndarray], None] | None = None,
    road: Road | None = None,
) -> DriveResult:
    """Simulate one drive. Frames go to ``frame_sink`` (RGB uint8); with no sink nothing
    is rendered and the physics is identical. All randomness comes from ``spec.seed``."""
    import mujoco

    if sim.physics_hz % sim.imu_hz or sim.physics_hz % camera.fps:
        raise ValueError(
            f"physics_hz ({sim.physics_hz}) must be a multiple of imu_hz ({sim.imu_hz}) "
            f"and of the camera fps ({camera.fps})"
        )
    road_rng, scene_rng = (np.random.default_rng(s)
                           for s in np.random.SeedSequence(spec.seed).spawn(2))
    if road is None:
        road = road_for(spec, sim, road_cfg, road_rng)
    model, style = build_scene_model(spec, road, camera, scene, sim, scene_rng)
    data = mujoco.MjData(model)
    car = _Car(model, spec.vehicle, road, sim)
    car.settle(model, data, spec.speed_mps)
    rec = _Recording.allocate(spec, sim, camera.fps, z_static=data.qpos[2])
    view = _FrameSource(model, camera, scene, frame_sink) if frame_sink is not None else None
    try:
        _simulate(model, data, car, spec.speed_mps, rec, view)
    finally:
        if view is not None:
            view.close()
    result = _package(spec, road, rec.imu, rec.truth, rec.x_trace, rec.timings, len(rec.truth))
    result.scene = scene_record(style)
    return result


@dataclass
class _Recording:
    """What a drive records, sampled on exact multiples of the physics step: IMU rows and
    the vehicle's x (m) every ``per_imu`` steps, ground-truth rows every ``per_frame``."""

    n_steps: int
    per_imu: int
    per_frame: int
    z_static: float  # chassis height (m) at rest equilibrium: heave is measured from it
    imu: np.ndarray
    truth: np.ndarray
    x_trace: np.ndarray
    timings: dict[str, float]

    @classmethod
    def allocate(cls, spec: DriveSpec, sim: SimConfig, fps: int, z_static: float) -> _Recording:
        n_steps = int(round(spec.duration_s * sim.physics_hz))
        per_imu, per_frame = sim.physics_hz // sim.imu_hz, sim.physics_hz // fps
        n_imu, n_frames = n_steps // per_imu, n_steps // per_frame
        return cls(n_steps, per_imu, per_frame, z_static,
                   imu=np.zeros((n_imu, len(IMU_COLUMNS))), truth=np.zeros((n_frames, len(TRUTH_COLUMNS))),
                   x_trace=np.zeros(n_imu), timings={"physics": 0.0, "render": 0.0, "encode": 0.0})


class _FrameSource:
    """Renders the front camera and hands each frame to the sink, timing both."""

    def __init__(self, model: mujoco.MjModel, camera: Camera, scene: SceneConfig,
                 sink: Callable[[np.ndarray], None]):
        from sim.render import HIDDEN_GROUP, CulledView, make_renderer

        self.renderer = make_renderer(model, camera.height, camera.width, fog=scene.fog)
        self.view = CulledView(model, self.renderer, "front", ahead_m=scene.draw_distance_m)
        self.sink = sink
        self.model, self.traffic, self.hidden = model, Traffic.from_model(model), HIDDEN_GROUP

    def move_traffic(self, data: mujoco.MjData) -> None:
        """Put the moving vehicles (mocap bodies; visual only) where they are at this
        step, before its kinematics runs."""
        if self.traffic is not None:
            self.traffic.place(self.model, data, data.time, data.qpos[0], self.hidden)

    def emit(self, data: mujoco.MjData, timings: dict[str, float]) -> None:
        clock = time.perf_counter
        t1 = clock()
        rgb = self.view.render(data, data.qpos[0])
        t2 = clock()
        self.sink(rgb)
        timings["render"] += t2 - t1
        timings["encode"] += clock() - t2

    def close(self) -> None:
        self.renderer.close()


def _simulate(model: mujoco.MjModel, data: mujoco.MjData, car: _Car, target_speed: float,
              rec: _Recording, view: _FrameSource | None) -> None:
    """Step the physics ``rec.n_steps`` times, filling ``rec``. Truth (and the frame) is
    taken between mj_step1 and mj_step2, the IMU after mj_step2, as the sensors need."""
    import mujoco

    dt = model.opt.timestep
    n_imu, n_frames = len(rec.imu), len(rec.truth)
    timings = rec.timings
    clock = time.perf_counter
    k_imu = k_frame = 0
    for step in range(rec.n_steps):
        if view is not None and step % rec.per_frame == 0:
            view.move_traffic(data)
        t0 = clock()
        mujoco.mj_step1(model, data)
        car.apply_forces(data, target_speed, dt)
        timings["physics"] += clock() - t0
        if step % rec.per_frame == 0 and k_frame < n_frames:
            rec.truth[k_frame] = _truth_row(data, car, step * dt, k_frame, rec.z_static)
            if view is not None:
                view.emit(data, timings)
            k_frame += 1
        t0 = clock()
        mujoco.mj_step2(model, data)
        timings["physics"] += clock() - t0
        if step % rec.per_imu == 0 and k_imu < n_imu:
            rec.imu[k_imu] = _imu_row(data, car, step * dt)
            rec.x_trace[k_imu] = data.qpos[0]
            k_imu += 1


def _truth_row(data: mujoco.MjData, car: _Car, t: float, frame: int, z_static: float) -> tuple:
    """One TRUTH_COLUMNS row: pose (m, rad), speed (m/s) and suspension travel (m)."""
    roll, pitch, yaw = _euler(data.qpos[3:7])
    return (t, frame, data.qpos[0], data.qpos[1], data.qpos[2] - z_static, roll, pitch, yaw,
            data.qvel[0], *data.qpos[car.susp_q])


def _imu_row(data: mujoco.MjData, car: _Car, t: float) -> tuple:
    """One IMU_COLUMNS row: body-frame proper acceleration (m/s^2) and rate (rad/s) at the
    CG, and the vertical proper acceleration at the camera mount."""
    s = data.sensordata
    return (t, *s[car.sens["acc"]], *s[car.sens["gyro"]], s[car.sens["cam_acc"]][2])


def crossing_times(x_query: np.ndarray, t: np.ndarray, x_trace: np.ndarray) -> np.ndarray:
    """Time (s) at which a point moving along x_trace(t) (m, increasing) reaches x_query;
    NaN if it never does within the drive."""
    return np.interp(x_query, x_trace, t, left=np.nan, right=np.nan)


def _package(spec: DriveSpec, road: Road, imu: np.ndarray, truth: np.ndarray,
             x_trace: np.ndarray, timings: dict[str, float], n_frames: int) -> DriveResult:
    imu_df = pd.DataFrame(imu, columns=IMU_COLUMNS)
    truth_df = pd.DataFrame(truth, columns=TRUTH_COLUMNS)
    truth_df["frame"] = truth_df["frame"].astype(np.int64)
    v = spec.vehicle
    events = road.events.copy()
    t = imu_df["t"].to_numpy()
    events["t_front"] = crossing_times(events["x_start"].to_numpy() - v.front_axle_x, t, x_trace)
    events["t_rear"] = crossing_times(events["x_start"].to_numpy() - v.rear_axle_x, t, x_trace)
    events["t_front_end"] = crossing_times(events["x_end"].to_numpy() - v.front_axle_x, t, x_trace)
    events["t_rear_end"] = crossing_times(events["x_end"].to_numpy() - v.rear_axle_x, t, x_trace)
    # Keep what the front axle reaches during the drive; a rough segment already under
    # the car at the end still counts.
    events = events[events["t_front"].notna()].reset_index(drop=True)
    return DriveResult(imu=imu_df, truth=truth_df, events=events, segments=road.segments,
                       road=road, timings=timings, n_frames=n_frames)
