"""The aperture of each road point (features.road_tracker.point_apertures) and the fit in the
points' own axes (features.motion.Apertures): on an edge the axes lie across and along it and
the flow along it is weighed down; a fit of flow known only across each point's edge recovers
the motion the plain fit misses; held parameters stay where they were put; and a stream whose
flow drifts along its edges keeps its pitch and heave."""

import dataclasses

import cv2
import numpy as np
import pytest
from conftest import posed_road

from features import quality
from features.motion import PARAMS, Apertures, Intrinsics, MotionConfig, Mount, RoadPlane, fit_motion
from features.road_tracker import APERTURE_FREE, APERTURE_MIN_WEIGHT, RoadBand, estimate_motion, point_apertures

K = Intrinsics.from_fov(320, 240, 60)
MOUNT = Mount(height_m=1.4, tilt_deg=6.0, lever_m=2.0)
TRUE = np.array([0.004, -0.002, 0.001, 0.006, 0.5, 0.02])  # PARAMS: rad, rad, rad, m, m, m
POINTS = np.array([[x, y] for x in range(20, 100, 9) for y in range(20, 100, 9)], dtype=float)


def stripes(normal_deg: float) -> np.ndarray:
    """Sinusoidal stripes (period 9 px, 60 grey levels) varying along the direction
    ``normal_deg`` (from x towards y): 0 gives lines along y."""
    y, x = np.mgrid[:120, :120].astype(np.float32)
    a = np.radians(normal_deg)
    return 120 + 60 * np.sin(2 * np.pi * (x * np.cos(a) + y * np.sin(a)) / 9.0)


@pytest.mark.parametrize("normal_deg", [0.0, 90.0, 30.0, 120.0, -45.0, 75.0])
def test_on_stripes_the_first_axis_is_across_them_and_the_flow_along_them_weighs_little(normal_deg):
    ap = point_apertures(stripes(normal_deg), POINTS)
    normal = np.array([np.cos(np.radians(normal_deg)), np.sin(np.radians(normal_deg))])
    assert np.abs(ap.axes[:, 0] @ normal).min() > 0.999  # across the lines (either sign)
    assert np.abs(ap.axes[:, 1] @ normal).max() < 0.05  # the second along them
    assert np.allclose(ap.along, APERTURE_MIN_WEIGHT)  # the flow along a line: the least weight


def test_isotropic_texture_weighs_both_ways_and_flat_road_is_no_edge():
    rng = np.random.default_rng(1)
    noise = cv2.GaussianBlur(rng.uniform(40, 200, (120, 120)).astype(np.float32), (0, 0), 1.5)
    assert np.median(point_apertures(noise, POINTS).along) > 0.3
    flat = point_apertures(np.full((120, 120), 90, np.float32), POINTS)
    assert np.allclose(flat.along, 1.0)  # no gradient: no edge to lie along


def plane_and_flow():
    road = RoadBand.of(K, MOUNT, MotionConfig())
    plane = RoadPlane(road.points, K, MOUNT)
    return plane, np.column_stack(np.split(plane.flow(TRUE), 2))


def random_apertures(n: int, along: float, seed: int = 0) -> Apertures:
    return Apertures.across(np.random.default_rng(seed).uniform(0, np.pi, n), np.full(n, along))


def test_flow_known_only_across_each_edge_gives_the_motion_back():
    plane, flow = plane_and_flow()
    ap = random_apertures(len(flow), APERTURE_MIN_WEIGHT)
    across = np.einsum("ni,ni->n", ap.axes[:, 0], flow)
    edge_flow = across[:, None] * ap.axes[:, 0]  # the flow along each edge read as 0, as DIS does on lines
    cfg = MotionConfig(heave_prior_mps=0.0)
    plane.last_forward = 0.0
    plain = fit_motion(plane, edge_flow, cfg)
    plane.last_forward = 0.0
    aware = fit_motion(plane, edge_flow, cfg, apertures=ap)
    assert np.allclose(aware.p, TRUE, rtol=0.02, atol=2e-5)
    forward = PARAMS.index("forward")
    assert plain.p[forward] < 0.7 * TRUE[forward]  # biased towards a standstill


def test_apertures_of_weight_one_fit_as_the_plain_fit_does():
    plane, flow = plane_and_flow()
    noisy = flow + np.random.default_rng(2).normal(0, 0.2, flow.shape)
    cfg = MotionConfig()
    plane.last_forward = 0.0
    plain = fit_motion(plane, noisy, cfg)
    plane.last_forward = 0.0
    aware = fit_motion(plane, noisy, cfg, apertures=random_apertures(len(flow), 1.0))
    # the robust weights are per axis, so rotated axes weigh the same points a little differently
    assert np.allclose(aware.p, plain.p, rtol=0.05, atol=2e-4)


def test_held_parameters_stay_and_the_free_ones_are_fitted():
    plane, flow = plane_and_flow()
    free = APERTURE_FREE
    start = np.where(free, 0.0, TRUE)  # pitch, roll and heave to fit
    fit = fit_motion(plane, flow, MotionConfig(heave_prior_mps=0.0), start=start, free=free)
    assert np.array_equal(fit.p[~free], TRUE[~free]) and np.all(fit.sd[~free] == 0)
    assert np.allclose(fit.p[free], TRUE[free], rtol=1e-3, atol=1e-6)


def test_a_stream_with_noise_along_its_edges_keeps_its_pitch_and_heave():
    """Half the road band is lines along the image's y axis, half isotropic texture; the road
    pitches and heaves. A flow that reads every point exactly, except for noise (0.5 px) along
    each edge (as DIS drifts there), moves the fitted pitch and heave far less with
    ``aperture_weights`` than without. (The noise is put along the axes point_apertures finds,
    so this checks the refit's wiring; the axes themselves are checked on stripes above.)"""
    fps, n, step = 30.0, 30, 0.5
    rng = np.random.default_rng(11)
    noise = cv2.GaussianBlur(rng.uniform(40, 200, (K.height, K.width)).astype(np.float32), (0, 0), 1.5)
    x = np.mgrid[:K.height, :K.width][1]
    base = np.where(x < K.width // 2, 120 + 60 * np.sin(2 * np.pi * x / 7.0), noise).astype(np.float32)
    road = RoadBand.of(K, MOUNT, MotionConfig())
    plane = RoadPlane(road.points, K, MOUNT)
    t = np.arange(n) / fps
    frames, exact = posed_road(base, plane, [[0.004 * np.sin(4 * np.pi * ti), 0, 0, 0.01 * np.sin(2.6 * np.pi * ti),
                                              i * step, 0] for i, ti in enumerate(t)])

    def flow_of(jitter_px: float):
        def flow(prev, nxt, points, init=None):
            i = next(j for j in range(n - 1) if np.array_equal(prev, frames[j][road.top:road.bottom]))
            ap = point_apertures(quality.smooth(prev), points)
            edge = ap.along < 0.05
            assert 0.3 < edge.mean() < 0.95  # the lines, and the noise stretched along them as the road nears
            along = np.random.default_rng(i).normal(0, jitter_px, len(points))
            return exact[i] + np.where(edge, along, 0.0)[:, None] * ap.axes[:, 1]
        return flow

    cfg = MotionConfig(far_field=False, warp_zoom=0.0, photo_check_s=0.0)
    moved = {}
    for weighed in (False, True):
        c = dataclasses.replace(cfg, aperture_weights=weighed)
        clean = estimate_motion(frames, fps, K, MOUNT, c, flow=flow_of(0.0))
        noisy = estimate_motion(frames, fps, K, MOUNT, c, flow=flow_of(0.5))
        moved[weighed] = [np.abs(noisy[col] - clean[col]).max() for col in ("pitch_fit", "heave_fit")]
        assert np.median(noisy.forward) == pytest.approx(step, rel=0.01)
    assert moved[True][0] < moved[False][0] / 3 and moved[True][1] < moved[False][1] / 3


def test_a_band_the_texture_gate_lets_too_little_through_is_not_refitted():
    """Where too few points pass the texture gate (all are fitted, road_tracker.fit_points), the
    band's structure tensors are its noise's: the refit is skipped, the motion is the plain one."""
    fps, n = 30.0, 12
    faint = (100 + 0.02 * np.mgrid[:K.height, :K.width][1]).astype(np.float32)  # 0.02 grey levels/px
    road = RoadBand.of(K, MOUNT, MotionConfig())
    plane = RoadPlane(road.points, K, MOUNT)
    poses = [[0.002 * np.sin(i), 0, 0, 0, 0.5 * i, 0] for i in range(n)]
    frames, exact = posed_road(faint, plane, poses)

    def flow(prev, nxt, points, init=None):
        i = next(j for j in range(n - 1) if np.array_equal(prev, frames[j][road.top:road.bottom]))
        return exact[i] + np.random.default_rng(i).normal(0, 0.3, exact[i].shape)

    cfg = MotionConfig(far_field=False, photo_check_s=0.0)
    plain = estimate_motion(frames, fps, K, MOUNT, cfg, flow=flow)
    weighed = estimate_motion(frames, fps, K, MOUNT, dataclasses.replace(cfg, aperture_weights=True), flow=flow)
    assert plain.pitch_fit.abs().max() > 1e-4  # the flow's noise moves the fit: a refit would show
    pd_equal = [np.array_equal(plain[c].to_numpy(), weighed[c].to_numpy(), equal_nan=True) for c in plain.columns]
    assert all(pd_equal)
