"""Vehicle, camera and speed variety: draws, hold-out bands, and the physics of sampled cars."""

import dataclasses
import hashlib
import json
import math

import mujoco
import numpy as np
import pytest

from sim.drive import DriveSpec, SimConfig, _Car, build_model, run_drive
from sim.modes import flat_road, vehicle_modes
from sim.road import RoadConfig
from sim.scene import SceneConfig
from sim.variety import (
    FPS_CHOICES,
    CameraVariety,
    DriveVariety,
    VehicleVariety,
    wide_lens,
)
from sim.vehicle import VEHICLES, Camera, G, camera_axes, derive_vehicle, vehicle_mjcf

# sha256 of each preset's vehicle_mjcf(v, Camera(), x0=5.0) before camera roll and yaw existed.
PRESET_MJCF_SHA256 = {
    "sedan": "0284b1157e0979f030416fd14c22e01bf1fe3bd26fdc043b243a6d5ca7fcb8cb",
    "suv": "e9fed950fddcdd1f0b4246ea27c265fbf670566d4f7de14c0168601ee22479aa",
    "compact": "8209f73356923dfedc89d7463989bb7c8822ee92706a55d6f269d96873917fce",
}


def draws(n, seed=0, variety=None, inside=False):
    rng, variety = np.random.default_rng(seed), variety or DriveVariety()
    return [variety.sample(rng, inside) for _ in range(n)]


@pytest.mark.parametrize("name", sorted(VEHICLES))
def test_presets_write_the_same_mjcf_as_before(name):
    text = "".join(vehicle_mjcf(VEHICLES[name], Camera(), x0=5.0))
    assert hashlib.sha256(text.encode()).hexdigest() == PRESET_MJCF_SHA256[name]
    p = math.radians(VEHICLES[name].camera_pitch_deg)
    assert camera_axes(VEHICLES[name]) == (0.0, -1.0, 0.0, math.sin(p), 0.0, math.cos(p))


def test_same_seed_gives_the_same_draws_and_records():
    a, b, c = draws(5, seed=3), draws(5, seed=3), draws(5, seed=4)
    assert a == b and a != c
    rec = a[0].to_record()
    for col in ("fps", "width", "height", "fovy_deg", "cam_height_m", "cam_tilt_deg", "cam_roll_deg",
                "cam_yaw_deg", "cam_lever_m", "mass_kg", "bounce_hz", "damping_ratio", "wheelbase_m",
                "track_m", "tyre_stiffness", "speed_mps", "lens", "hfov_deg", "k1", "k2", "barrel"):
        assert col in rec
    assert json.loads(json.dumps(rec)) == rec
    assert json.loads(json.dumps(dataclasses.asdict(a[0])))["vehicle"]["mass_kg"] == a[0].vehicle.mass_kg


def test_draws_cover_their_ranges():
    ds = draws(400, seed=1)
    speed = np.array([d.speed_mps for d in ds])
    mass = np.array([d.vehicle.mass_kg for d in ds])
    assert 5.0 <= speed.min() < 6.0 and 29.0 < speed.max() <= 30.0
    assert 1000 <= mass.min() < 1100 and 2700 < mass.max() <= 2800
    assert {d.camera.fps for d in ds} == {10, 15, 24, 25, 30, 60}
    assert {(d.camera.width, d.camera.height) for d in ds} >= {(320, 240), (1280, 720), (424, 240)}
    wide = [d.camera for d in ds if d.camera.wide]
    assert 0.12 < len(wide) / len(ds) < 0.28
    assert all(100 <= c.hfov_deg <= 140 and c.k1 < 0 for c in wide)
    # Size follows mass: heavier cars have longer wheelbases and stiffer tyres.
    assert np.corrcoef(mass, [d.vehicle.wheelbase_m for d in ds])[0, 1] > 0.5
    assert np.corrcoef(mass, [d.vehicle.tyre_stiffness for d in ds])[0, 1] > 0.5
    assert all(600 % int(f) == 0 for f in FPS_CHOICES)


def test_holdout_band_is_never_drawn_and_only_drawn_inside():
    band = (1.2, 1.4)
    variety = DriveVariety(vehicle=VehicleVariety(holdout_bounce_hz=band))
    out = draws(2000, seed=5, variety=variety)
    hz = np.array([d.vehicle.bounce_hz for d in out])
    assert not np.any((hz >= band[0]) & (hz <= band[1]))
    assert hz.min() < 1.0 and hz.max() > 1.6
    inside = draws(200, seed=5, variety=variety, inside=True)
    assert all(band[0] <= d.vehicle.bounce_hz <= band[1] and d.held_out for d in inside)
    # Cameras and speeds come from their own streams: a hold-out band does not move them.
    plain = draws(50, seed=5)
    assert [d.camera for d in plain] == [d.camera for d in out[:50]]
    assert [d.speed_mps for d in plain] == [d.speed_mps for d in out[:50]]
    assert variety.inside_holdout("test") and not variety.inside_holdout("train")
    assert not DriveVariety().inside_holdout("test")


def test_mass_holdout_and_bad_bands_and_weights():
    vv = VehicleVariety(holdout_mass_kg=(1500.0, 1900.0))
    rng = np.random.default_rng(0)
    assert all(not 1500 <= vv.sample(rng).mass_kg <= 1900 for _ in range(300))
    assert all(1500 <= vv.sample(rng, inside_holdout=True).mass_kg <= 1900 for _ in range(50))
    with pytest.raises(ValueError, match="holdout_mass_kg.*covers the whole"):
        VehicleVariety(holdout_mass_kg=(500.0, 3000.0)).sample(rng)
    with pytest.raises(ValueError, match="inside_holdout needs"):
        VehicleVariety().sample(rng, inside_holdout=True)
    with pytest.raises(ValueError, match="variety.camera.fps_weights: weights must be"):
        DriveVariety(camera=CameraVariety(fps_weights={"30": 0.0})).check()
    only = CameraVariety(fps_weights={"25": 1.0}, size_weights={"640x360": 1.0})
    c = only.sample(rng)
    assert (c.fps, c.width, c.height) == (25, 640, 360)


def test_configs_load_through_the_pipeline_validator():
    from pipeline.config import ConfigError, from_dict

    cfg = from_dict(DriveVariety, {"speed_mps": [3.0, 35.0], "holdout_splits": ["val", "test"],
                                   "vehicle": {"holdout_bounce_hz": [1.3, 1.5]},
                                   "camera": {"fps_weights": {"30": 1.0, "60": 1.0}, "wide_share": 0.5}})
    assert cfg.speed_mps == (3.0, 35.0) and cfg.vehicle.holdout_bounce_hz == (1.3, 1.5)
    assert cfg.check().camera.fps_weights == {"30": 1.0, "60": 1.0}
    with pytest.raises(ConfigError, match=r"speed_mps\[1\]: 40 is outside the allowed range \[3, 35\]"):
        from_dict(DriveVariety, {"speed_mps": [5.0, 40.0]})
    with pytest.raises(ConfigError, match="fps_weights.29: unknown key"):
        from_dict(DriveVariety, {"camera": {"fps_weights": {"29": 1.0}}})
    assert from_dict(DriveVariety, {}) == DriveVariety()


def extreme_cars():
    """Sampled cars plus the corners of the range: light and soft, heavy and stiff."""
    cars = [d.vehicle for d in draws(3, seed=8)]
    base = cars[0]
    cars.append(dataclasses.replace(base, mass_kg=1000.0, unsprung_kg=25.0, bounce_hz=0.9, ride_hz=(0.9, 0.96),
                                    damping_ratio=0.15, tyre_stiffness=170e3, wheel_radius_m=0.29))
    cars.append(dataclasses.replace(base, mass_kg=2750.0, unsprung_kg=80.0, bounce_hz=1.7, ride_hz=(1.65, 1.75),
                                    damping_ratio=0.45, tyre_stiffness=340e3, wheel_radius_m=0.4))
    return cars


@pytest.mark.parametrize("car", extreme_cars(), ids=lambda c: f"{c.mass_kg:.0f}kg-{c.bounce_hz:.2f}Hz")
def test_sampled_car_bounces_at_its_drawn_frequency_and_damping(car):
    assert VehicleVariety().feasible(car)
    modes = vehicle_modes(derive_vehicle(car))
    bounce = modes["bounce"]
    # The free decay measures the damped frequency f sqrt(1 - zeta^2).
    damped = car.bounce_hz * math.sqrt(1 - car.damping_ratio**2)
    assert bounce.freq_hz == pytest.approx(damped, rel=0.04)
    assert bounce.freq_hz == pytest.approx(car.bounce_hz, rel=0.15)
    assert bounce.damping_ratio == pytest.approx(car.damping_ratio, abs=0.05)
    if derive_vehicle(car).damping_ratio < 0.4:  # a stiffer damper makes wheel hop too damped to fit
        assert 8.0 <= modes["wheel_hop"].freq_hz <= 16.0


def at_rest(v, seconds=1.0):
    """Model and data of car ``v`` after standing ``seconds`` on a flat road."""
    sim = SimConfig(speed_gain=0.0)
    spec = DriveSpec(vehicle=v, speed_mps=0.0, duration_s=seconds, seed=0)
    model = build_model(spec, flat_road(), Camera(64, 48), SceneConfig(roadside_density=(0, 0)), sim,
                        np.random.default_rng(0))
    data = mujoco.MjData(model)
    car = _Car(model, v, flat_road(), sim)
    car.settle(model, data, 0.0)
    for _ in range(int(seconds * sim.physics_hz)):
        mujoco.mj_step1(model, data)
        car.apply_forces(data, 0.0, model.opt.timestep)
        mujoco.mj_step2(model, data)
    return model, data


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_camera_sits_at_its_drawn_height_and_lever_arm_at_rest(seed):
    d = draws(1, seed=seed)[0]
    v = derive_vehicle(d.vehicle, d.camera)
    model, data = at_rest(v)
    cam = model.camera("front").id
    assert data.cam_xpos[cam, 2] == pytest.approx(d.camera.height_m, abs=0.01)
    assert v.camera_pos[0] - v.sprung_com()[0] == pytest.approx(d.camera.lever_m, abs=1e-9)
    assert v.origin_height_m + v.camera_pos[2] == pytest.approx(d.camera.height_m, abs=1e-9)
    # The whole car stands where its parameters say: origin height and CoM height.
    assert data.qpos[2] == pytest.approx(v.origin_height_m, abs=0.005)
    com = data.subtree_com[model.body("chassis").id, 2]
    assert com == pytest.approx(d.vehicle.cg_height_m, abs=0.01)


def mount_model(roll=0.0, yaw=0.0, pitch=0.0):
    """The sedan with its camera turned, and a red bar across the road 10 m straight ahead
    of the camera, at its height."""
    v = dataclasses.replace(VEHICLES["sedan"], camera_pitch_deg=pitch, camera_roll_deg=roll, camera_yaw_deg=yaw)
    body, sensors, actuators = vehicle_mjcf(v, Camera(64, 48, fovy_deg=40.0))
    x, z = v.camera_pos[0] + 10.0, v.origin_height_m + v.camera_pos[2]
    xml = f"""<mujoco><worldbody><light directional="true" dir="0 0 -1"/>
      <geom type="box" size="0.05 2 0.2" pos="{x} 0 {z}" rgba="1 0 0 1"/>
      {body}</worldbody><actuator>{actuators}</actuator><sensor>{sensors}</sensor></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    data.qpos[2] = v.origin_height_m
    mujoco.mj_forward(model, data)
    return model, data


def red_pixels(model, data):
    renderer = mujoco.Renderer(model, 48, 64)
    opt = mujoco.MjvOption()
    opt.geomgroup[1] = 0  # the car itself
    renderer.update_scene(data, camera="front", scene_option=opt)
    rgb = renderer.render().astype(int)
    renderer.close()
    red = rgb[..., 0]
    rows, cols = np.nonzero((red > 100) & (2 * rgb[..., 1] < red) & (2 * rgb[..., 2] < red))
    return rows, cols


def test_camera_roll_and_yaw_turn_the_image_the_documented_way():
    f = 24 / math.tan(math.radians(20.0))  # px, 48 px tall at 40 deg vertical FOV
    rows, cols = red_pixels(*mount_model())
    assert abs(cols.mean() - 31.5) < 1 and abs(rows.mean() - 23.5) < 1
    # Yaw > 0 looks left: the bar straight ahead moves right by f tan(yaw).
    model, data = mount_model(yaw=8.0)
    xmat = data.cam_xmat[model.camera("front").id].reshape(3, 3)
    assert -xmat[1, 2] > 0  # the optical axis (-z) points left
    rows, cols = red_pixels(model, data)
    assert cols.mean() - 31.5 == pytest.approx(f * math.tan(math.radians(8.0)), abs=1.0)
    # Tilt > 0 looks down: the bar moves up.
    rows, cols = red_pixels(*mount_model(pitch=6.0))
    assert 23.5 - rows.mean() == pytest.approx(f * math.tan(math.radians(6.0)), abs=1.0)
    # Roll > 0 turns the camera right side down, so the picture turns anticlockwise: the
    # bar rises to the right (image rows grow downwards).
    model, data = mount_model(roll=20.0)
    xmat = data.cam_xmat[model.camera("front").id].reshape(3, 3)
    assert xmat[2, 0] < 0  # image right points down
    rows, cols = red_pixels(model, data)
    assert np.polyfit(cols, rows, 1)[0] == pytest.approx(-math.tan(math.radians(20.0)), abs=0.08)
    rows, cols = red_pixels(*mount_model(roll=-20.0))
    assert np.polyfit(cols, rows, 1)[0] == pytest.approx(math.tan(math.radians(20.0)), abs=0.08)


def test_wide_lens_sees_its_horizontal_fov_and_pulls_the_corner_in_by_its_barrel():
    rng = np.random.default_rng(2)
    for c in [CameraVariety(wide_share=1.0).sample(rng) for _ in range(50)]:
        def radial(r, c=c):
            return r * (1 + c.k1 * r**2 + c.k2 * r**4)  # OpenCV, in centre focal lengths
        # The middle of the left and right edges sees hfov_deg.
        assert c.focal_px * radial(math.tan(math.radians(c.hfov_deg) / 2)) == pytest.approx(c.width / 2, rel=1e-9)
        # The corner ray lands 1 - barrel of the way out, and the lens is one-to-one and
        # barrel (magnification falls outward) over the whole image.
        corner = math.hypot(c.width, c.height) / 2 / c.focal_px
        ru = corner / (1 - c.barrel)
        assert radial(ru) == pytest.approx(corner, rel=1e-9)
        r = np.linspace(0, ru, 200)[1:]
        assert np.all(np.diff(radial(r)) > 0) and np.all(np.diff(radial(r) / r) < 0)
        assert 0.15 <= c.barrel <= 0.3 and c.k1 < 0
    # Wider lenses at the same barrel have smaller coefficients: the image spans more focal lengths.
    narrow, wide = wide_lens(640, 480, 100.0, 0.2, 0.2), wide_lens(640, 480, 140.0, 0.2, 0.2)
    assert wide[0] > narrow[0] and narrow[1] < wide[1] < 0
    pin = CameraVariety(wide_share=0.0).sample(rng)
    assert (pin.k1, pin.k2, pin.barrel, pin.lens) == (0.0, 0.0, 0.0, "pinhole")
    t = math.tan(math.radians(pin.hfov_deg) / 2) / math.tan(math.radians(pin.fovy_deg) / 2)
    assert t == pytest.approx(pin.width / pin.height, rel=1e-4)
    assert pin.camera() == Camera(pin.width, pin.height, pin.fps, pin.fovy_deg)


@pytest.mark.parametrize("speed", [3.0, 35.0])
def test_sampled_car_drives_at_the_ends_of_the_speed_range(speed):
    d = draws(1, seed=9)[0]
    spec = DriveSpec(vehicle=derive_vehicle(d.vehicle, d.camera), speed_mps=speed, duration_s=4.0, seed=1)
    r = run_drive(spec, d.camera.camera(), SimConfig(), RoadConfig(rough_fraction=0.0), SceneConfig())
    assert r.truth.speed.iloc[-1] == pytest.approx(speed, rel=0.02)
    assert abs(r.imu.acc_z.mean() - G) < 0.1
    assert abs(r.truth.y).max() < 0.05 and abs(r.truth.heave).max() < 0.2


def test_sampled_inertia_is_physical():
    """A + B >= C for every sampled body (MuJoCo refuses others): 3000 draws."""
    from sim.variety import DriveVariety, physical_inertia

    v = DriveVariety()
    for i in range(3000):
        a = v.sample(np.random.default_rng(i)).vehicle.inertia_kgm2
        assert all(a[k] <= sum(a) - a[k] for k in range(3)), (i, a)
    assert physical_inertia((100.0, 100.0, 500.0)) == (100.0, 100.0, 196.0)
