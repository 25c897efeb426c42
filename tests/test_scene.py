"""Scene variety: road surfaces, baked shadows, traffic, dusk; determinism and the plain look."""

import dataclasses
import hashlib
import json
import re

import cv2
import mujoco
import numpy as np
import pytest

from sim.drive import DriveSpec, SimConfig, build_model, run_drive
from sim.modes import flat_road
from sim.render import HIDDEN_GROUP, CulledView, make_renderer
from sim.road import RoadConfig, events_frame
from sim.scene import (
    LANE_Y_M,
    ROAD_TEXTURE_M,
    SURFACES,
    SceneConfig,
    Traffic,
    draw_style,
    plain,
    scene_mjcf,
    shadow_mask,
    surface_texture,
    surface_tile_m,
)
from sim.vehicle import Camera, get_vehicle

DENSE = {"traffic_ahead_per_km": (40.0, 40.0), "traffic_oncoming_per_km": (40.0, 40.0), "parked_per_km": (40.0, 40.0)}


def parts_for(cfg, seed, length=200.0):
    rng = np.random.default_rng(seed)
    return scene_mjcf(length, events_frame([]), 1.6, draw_style(cfg, rng), cfg, rng, offscreen=(160, 120))


def test_slab_texture_has_the_sampled_slab_length_as_its_dominant_period():
    cfg = dataclasses.replace(plain(), surfaces=("concrete_slabs",), texture_px=256)
    for seed in range(3):
        style = draw_style(cfg, np.random.default_rng(seed))
        assert 4.0 <= style.slab_m <= 6.0 and surface_tile_m(style) == style.slab_m
        tile = surface_texture(style, cfg.texture_px, np.random.default_rng(seed))
        px_per_m = cfg.texture_px / ROAD_TEXTURE_M
        profile = np.tile(tile.mean(axis=(0, 2)), 5)  # 5 slabs along the road
        power = np.abs(np.fft.rfft(profile - profile.mean())) ** 2
        period_m = profile.size / (1 + np.argmax(power[1:])) / px_per_m
        assert period_m == pytest.approx(style.slab_m, abs=1.5 / px_per_m)
        # The material repeats the tile every slab along x (MuJoCo planes: every 2 / texrepeat).
        p = parts_for(cfg, seed)
        rep = re.search(r'<material name="road" texture="road" texrepeat="([\d.e-]+) ([\d.e-]+)"', p.asset)
        assert 2 / float(rep.group(1)) == pytest.approx(style.slab_m, rel=1e-5)
        assert 2 / float(rep.group(2)) == pytest.approx(ROAD_TEXTURE_M, rel=1e-6)


def _top_view(parts, x, y, hide_shadows):
    xml = f"""<mujoco><statistic extent="100" center="0 0 0"/><visual>{parts.visual}</visual>
      <asset>{parts.asset}</asset><worldbody>{parts.world}
      <camera name="top" pos="{x} {y} 6" xyaxes="0 -1 0 1 0 0" fovy="40"/></worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml, assets=parts.assets)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    shadow = np.array([model.material(m).name.startswith("shadow") if m >= 0 else False for m in model.geom_matid])
    option = mujoco.MjvOption()
    if hide_shadows:
        model.geom_group[shadow] = HIDDEN_GROUP
        option.geomgroup[HIDDEN_GROUP] = 0
    with make_renderer(model, 120, 160, fog=False) as r:
        r.update_scene(data, camera="top", scene_option=option)
        return r.render().astype(float).mean(axis=2)


def test_shadows_darken_the_road_under_them():
    cfg = dataclasses.replace(plain(), shadow_share=1.0, texture_px=128)
    p = parts_for(cfg, 1)
    assert p.style.shadows and p.style.n_shadows > 0 and p.style.shadow_darkness >= 0.45
    boxes = [(m.group(4), *map(float, (*m.group(1).split(), *m.group(2).split(), m.group(3).split()[2])))
             for m in re.finditer(r'size="([^"]+)" pos="([^"]+)" euler="([^"]+)" material="(shadow_\w+)"', p.world)]

    def covers(box, x, y):
        _, a, b, _, bx, by, _, deg = box
        c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
        return abs((x - bx) * c + (y - by) * s) < a and abs(-(x - bx) * s + (y - by) * c) < b

    # A crown shadow centred on the road, clear of the edges, that no other shadow overlaps.
    crown = next(bx for bx in boxes if bx[0].startswith("shadow_crown") and abs(bx[5]) < 3.0
                 and sum(covers(o, bx[4], bx[5]) for o in boxes) == 1)
    lit, shaded = _top_view(p, crown[4], crown[5], True), _top_view(p, crown[4], crown[5], False)
    core = (slice(55, 65), slice(75, 85))  # the centre of the view: the middle of the crown's shadow
    ratio = shaded[core].mean() / lit[core].mean()
    assert 1 - p.style.shadow_darkness - 0.05 < ratio < 1 - 0.5 * p.style.shadow_darkness
    # Soft edges: the alpha falls from the full shadow to nothing over a band, not a step.
    for crown in (True, False):
        alpha = shadow_mask(64, np.random.default_rng(0), 0.6, crown)[..., 3].astype(float)
        assert max(alpha[0].max(), alpha[:, 0].max()) <= 0.02 * alpha.max()
        ramp = alpha[32, :32] / alpha[32, :32].max()
        assert np.count_nonzero((ramp > 0.1) & (ramp < 0.9)) >= 4
    assert parts_for(plain(), 1).style.n_shadows == 0


def test_traffic_moves_by_speed_times_dt_and_is_culled_far_away():
    cfg = dataclasses.replace(plain(), **DENSE)
    spec = DriveSpec(vehicle=get_vehicle("sedan"), speed_mps=12.0, duration_s=2.0, seed=5)
    model = build_model(spec, flat_road(300.0), Camera(width=64, height=48), cfg, SimConfig(),
                        np.random.default_rng(5))
    data = mujoco.MjData(model)
    traffic = Traffic.from_model(model)
    assert traffic is not None and traffic.speed.size > 10
    bodies = [model.body(f"traffic{i}").id for i in range(traffic.speed.size)]
    dt, x_ego = 1 / 30, 40.0
    before = []
    for t in (1.0, 1.0 + dt):
        traffic.place(model, data, t, x_ego, HIDDEN_GROUP)
        mujoco.mj_kinematics(model, data)
        before.append(data.xpos[bodies].copy())
    moved = before[1][:, 0] - before[0][:, 0]
    steady = np.abs(moved) < 10  # not wrapped around the ring between the two frames
    assert steady.sum() >= traffic.speed.size - 2
    np.testing.assert_allclose(moved[steady], traffic.speed[steady] * dt, atol=1e-9)
    assert (traffic.speed > 0).any() and (traffic.speed < 0).any(), "traffic ahead and oncoming"
    # Geoms of vehicles outside the draw window are hidden, the others drawn.
    x = before[1][:, 0]
    far = (x - traffic.half > x_ego + cfg.draw_distance_m) | (x + traffic.half < x_ego - 10)
    groups = model.geom_group[traffic.geom_ids]
    np.testing.assert_array_equal(groups == HIDDEN_GROUP, far[traffic.geom_owner])
    assert far.any() and (~far).any()


def test_traffic_keeps_clear_of_the_ego_car_and_crosses_the_road_band():
    cfg = dataclasses.replace(plain(), **DENSE)
    spec = DriveSpec(vehicle=get_vehicle("sedan"), speed_mps=10.0, duration_s=2.0, seed=2)
    model = build_model(spec, flat_road(300.0), Camera(width=64, height=48), cfg, SimConfig(),
                        np.random.default_rng(2))
    traffic = Traffic.from_model(model)
    in_band = 0
    for t in np.arange(0, 30, 0.1):
        x_ego = 5 + 10.0 * t
        xy = traffic.positions(t, x_ego)
        gap = xy[:, 0] - x_ego
        beside = np.abs(gap) < traffic.half + 4.0  # anywhere along the ego car
        assert np.all(np.abs(xy[beside, 1]) > 1.8), "a vehicle drove into the ego car"
        lanes = np.abs(np.abs(xy[:, 1]) - LANE_Y_M) < 0.25
        assert np.all(lanes | (np.abs(xy[:, 1]) < LANE_Y_M + 0.25))
        # The estimator's road band is the road 3-17 m ahead of the camera (2.5 m ahead of x).
        in_band += int(np.any((gap - traffic.half < 19.5) & (gap + traffic.half > 5.5)))
    assert in_band > 30, "vehicles occlude the road band now and then"


def test_same_seed_gives_the_same_scene_and_the_style_is_json():
    cfg = dataclasses.replace(SceneConfig(), texture_px=128, **DENSE, shadow_share=1.0)
    a, b, c = parts_for(cfg, 3), parts_for(cfg, 3), parts_for(cfg, 4)
    assert a == b
    assert a.world != c.world
    record = json.loads(json.dumps(dataclasses.asdict(a.style)))
    flat = a.style.record()
    assert all(isinstance(v, (bool, int, float, str)) for v in flat.values())
    assert flat["surface"] == record["surface"] and flat["light_dir_2"] == record["light_dir"][2] < 0
    assert record["surface"] in SURFACES
    assert record["n_moving"] == record["n_ahead"] + record["n_oncoming"] > 0
    assert record["n_parked"] > 0 and record["n_shadows"] > 0
    assert a.world.count('material="vehicle') == 2 * record["n_parked"]
    assert a.bodies.count("<body") == record["n_moving"]


def test_switching_one_kind_of_variety_leaves_the_rest_of_the_scene_alone():
    def roadside(**change):
        cfg = dataclasses.replace(plain(), texture_px=64, **change)
        p = parts_for(cfg, 6)
        return [g for g in p.world.split("\n") if 'material="vehicle' not in g and "shadow" not in g][3:]

    base = roadside()
    assert len(base) > 50
    for change in ({"surfaces": ("gravel",)}, {"parked_per_km": (40.0, 40.0)}, {"shadow_share": 1.0},
                   {"traffic_ahead_per_km": (40.0, 40.0)}):
        assert roadside(**change) == base, change


def test_variety_draws_every_surface_dusk_and_shadows():
    styles = [draw_style(SceneConfig(), np.random.default_rng(s)) for s in range(80)]
    assert {s.surface for s in styles} == set(SURFACES)
    dusk = np.array([s.dusk for s in styles])
    assert 0.05 < dusk.mean() < 0.4
    assert all(2 <= s.light_elevation_deg <= 10 for s in styles if s.dusk)
    sunny = np.array([s.shadows for s in styles])
    assert 0.3 < sunny.mean() < 0.7
    lit = [s for s in styles if not s.dusk]
    dim = [s for s in styles if s.dusk]
    assert np.mean([s.diffuse for s in dim]) < 0.75 * np.mean([s.diffuse for s in lit])
    assert all(s.light_rgb[2] < 0.8 * s.light_rgb[0] for s in dim), "dusk light is warm"
    slabs = [s for s in styles if s.surface == "concrete_slabs"]
    assert slabs and all(4.0 <= s.slab_m <= 6.0 for s in slabs)
    assert all(s.slab_m == 0.0 for s in styles if s.surface != "concrete_slabs")


def _frame(cfg, seed=3):
    frames = []
    spec = DriveSpec(vehicle=get_vehicle("sedan"), speed_mps=12.0, duration_s=0.1, seed=seed)
    run_drive(spec, Camera(), SimConfig(), RoadConfig(), cfg, frame_sink=frames.append)
    return frames[0]


@pytest.mark.parametrize("surface", SURFACES)
def test_each_surface_renders_a_textured_road(surface):
    grey = _frame(dataclasses.replace(plain(), surfaces=(surface,), texture_px=256)).astype(float).mean(axis=2)
    road = grey[170:, 60:260]  # the road a few metres ahead of the car
    assert road.std() > 3.0
    # Fine texture: a flat-shaded road gives a pixel-to-pixel gradient of 0 here; the
    # smoothest surfaces (wet asphalt, concrete) give 1.2-3 over seeds, the others more.
    assert np.std(np.diff(road, axis=1)) > 1.0, "fine texture on the road"


def test_plain_config_renders_the_scene_of_before():
    """XML digests of the scene before variety was added (sim/scene.py at 5c458bd),
    and the mean pixel value of each texture of seed 0."""
    digests = {0: "9b0c1b0b1e6edc4b5c865b07d865cac92bea14f18568f5cab94454928e1e809c",
               1: "e3f24284d26f48d91e0a42fbe5fd39cb54e91a1bd5991048b66c99a79a133e7c"}
    means = {"bark.png": 63.3595, "bump.png": 78.1865, "concrete.png": 150.6888, "facade0.png": 161.1424,
             "facade1.png": 120.4866, "facade2.png": 139.6538, "grass.png": 71.8142, "hump.png": 126.8917,
             "leaves0.png": 56.6542, "leaves1.png": 71.8477, "pothole.png": 27.8249, "road.png": 108.0125,
             "sign.png": 96.7414}
    for seed, digest in digests.items():
        p = parts_for(plain(), seed, length=300.0)
        assert p.bodies == p.custom == ""
        assert hashlib.sha256((p.visual + p.asset + p.world).encode()).hexdigest() == digest
        if seed == 0:
            got = {k: float(cv2.imdecode(np.frombuffer(v, np.uint8), cv2.IMREAD_UNCHANGED).mean())
                   for k, v in sorted(p.assets.items())}
            assert got == pytest.approx(means, abs=1e-3)


def test_variety_never_touches_the_physics_and_renders_the_same_twice():
    spec = DriveSpec(vehicle=get_vehicle("sedan"), speed_mps=12.0, duration_s=1.5, seed=8)
    busy = dataclasses.replace(SceneConfig(), texture_px=128, shadow_share=1.0, dusk_share=1.0, **DENSE)
    frames, again = [], []
    a = run_drive(spec, Camera(width=160, height=120), SimConfig(), RoadConfig(), busy, frame_sink=frames.append)
    b = run_drive(spec, Camera(width=160, height=120), SimConfig(), RoadConfig(), plain())
    np.testing.assert_array_equal(a.imu.to_numpy(), b.imu.to_numpy())
    np.testing.assert_array_equal(a.truth.to_numpy(), b.truth.to_numpy())
    assert not np.array_equal(frames[0], frames[-1])
    # Same seed, same frames, moving traffic included.
    run_drive(spec, Camera(width=160, height=120), SimConfig(), RoadConfig(), busy, frame_sink=again.append)
    assert len(again) == len(frames) and all(np.array_equal(f, g) for f, g in zip(frames, again, strict=True))


def test_culled_view_culls_parked_cars_and_shadows():
    cfg = dataclasses.replace(plain(), texture_px=64, shadow_share=1.0, parked_per_km=(40.0, 40.0))
    spec = DriveSpec(vehicle=get_vehicle("sedan"), speed_mps=12.0, duration_s=2.0, seed=1)
    model = build_model(spec, flat_road(600.0), Camera(width=64, height=48), cfg, SimConfig(),
                        np.random.default_rng(1))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    names = np.array([model.material(m).name if m >= 0 else "" for m in model.geom_matid])
    static = model.geom_bodyid == 0
    extra = static & (np.char.startswith(names, "vehicle") | np.char.startswith(names, "shadow"))
    assert extra.sum() > 20
    with make_renderer(model, 48, 64) as r:
        CulledView(model, r, "front", ahead_m=cfg.draw_distance_m).render(data, 100.0)
    x = model.geom_pos[extra, 0]
    hidden = model.geom_group[extra] == HIDDEN_GROUP
    assert hidden[x > 100 + cfg.draw_distance_m + 20].all() and not hidden[np.abs(x - 150) < 30].any()


def test_pavers_repeat_every_block_length_along_the_road_and_their_joints_are_darker():
    from sim.scene import PAVER_M

    length, width = PAVER_M
    for seed, size in ((0, 512), (1, 256)):
        cfg = dataclasses.replace(plain(), surfaces=("pavers",), texture_px=size)
        style = draw_style(cfg, np.random.default_rng(seed))
        assert style.surface == "pavers" and style.slab_m == 0.0
        px = size / ROAD_TEXTURE_M
        tile_m = surface_tile_m(style)
        assert (tile_m / length) == pytest.approx(round(tile_m / length))  # a whole number of blocks
        tile = surface_texture(style, size, np.random.default_rng(seed))
        assert tile.shape == (size, round(tile_m * px), 3)
        lum = tile.astype(float).mean(axis=2)
        # Row-wise circular autocorrelation along the road (the tile repeats seamlessly),
        # summed over rows and interpolated to 1/8 px: its strongest peak past zero lag is
        # the block length.
        x = lum - lum.mean(axis=1, keepdims=True)
        power = (np.abs(np.fft.rfft(x, axis=1)) ** 2).sum(axis=0)
        fine = 8
        acf = np.fft.irfft(power, n=fine * lum.shape[1])
        lo, hi = int(0.5 * length * px * fine), int(2.5 * length * px * fine)
        peak = lo + int(np.argmax(acf[lo:hi]))
        assert peak / fine == pytest.approx(length * px, rel=0.05)
        assert acf[round(length * px / 2 * fine)] < 0.9 * acf[peak], "half a block along, joints meet block middles"
        # Running bond: the next row across matches this one shifted by half a block, not unshifted.
        w, half = round(width * px), round(length * px / 2)
        assert (x[:-w] * np.roll(x, -half, axis=1)[w:]).sum() > 1.3 * (x[:-w] * x[w:]).sum()
        # Joints (from the layout: block ends and row edges) are darker than block centres.
        across = (np.arange(size) + 0.5)[:, None] / px
        along = (np.arange(tile.shape[1]) + 0.5)[None, :] / px + (np.floor(across / width) % 2) * length / 2
        d_across = np.broadcast_to(np.abs(across - width * np.round(across / width)), lum.shape)
        d_along = np.abs(along - length * np.round(along / length))
        joint = (d_across < 0.5 / px) | (d_along < 0.5 / px)
        centre = (d_across > 0.3 * width) & (d_along > 0.3 * length)
        assert lum[joint].mean() < 0.8 * lum[centre].mean()
        # Each block's own brightness: block-centre means differ from block to block.
        block = np.floor(along / length) * 1000 + np.floor(across / width)
        _, which = np.unique(block[centre], return_inverse=True)
        means = np.bincount(which, lum[centre]) / np.bincount(which)
        assert means.std() / means.mean() > 0.03
        # The material maps one tile per tile_m along the road and ROAD_TEXTURE_M across.
        p = parts_for(cfg, seed)
        rep = re.search(r'<material name="road" texture="road" texrepeat="([\d.e-]+) ([\d.e-]+)"', p.asset)
        assert 2 / float(rep.group(1)) == pytest.approx(tile_m, rel=1e-5)
        assert 2 / float(rep.group(2)) == pytest.approx(ROAD_TEXTURE_M, rel=1e-6)
