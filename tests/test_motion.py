"""Camera motion from flow: the road-plane model against projective geometry, robustness,
band-limited differentiation, the paper's Algorithm 1 and calibration."""

import math

import cv2
import numpy as np
import pandas as pd
import pytest

from features.motion import (
    Calibration,
    Intrinsics,
    MotionConfig,
    Mount,
    RoadPlane,
    acceleration,
    finite_median,
    fit_calibration,
    fit_motion,
    grid,
    paper_acceleration,
    prior_precision,
    road_rows,
)
from features.road_tracker import estimate_motion
from features.signal import band_derivative

K = Intrinsics.from_fov(320, 240, 60.0)
MOUNT = Mount(height_m=1.5, tilt_deg=8.0, lever_m=2.4)


def camera_rotation(pitch, yaw, roll, tilt):
    """World-to-camera rotation. World: x forward, y left, z up. Camera: x right, y down,
    z along the optical axis, tilted down by ``tilt``; the car pitches (nose down > 0),
    yaws and rolls about its own axes."""
    def rx(a):
        c, s = math.cos(a), math.sin(a)
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])

    def ry(a):
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])

    def rz(a):
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])

    body = rz(yaw) @ ry(pitch) @ rx(roll)  # body-to-world
    base = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]])  # world axes -> camera (level)
    tilt_r = rx(-tilt)  # tilting the optical axis down is a rotation about camera x
    return tilt_r.T @ base @ body.T


def project(points_w, cam_pos, rot):
    pc = (points_w - cam_pos) @ rot.T
    return np.column_stack([K.fx * pc[:, 0] / pc[:, 2] + K.cx, K.fy * pc[:, 1] / pc[:, 2] + K.cy])


def road_points_in_view(h, tilt):
    """World points on the road plane z = 0 seen at the grid pixels of the road band."""
    y0, y1 = road_rows(K, Mount(h, math.degrees(tilt), 2.4), MotionConfig())
    px = grid(K.width, K.height, 8, y0, y1)
    rot = camera_rotation(0, 0, 0, tilt)
    rays = np.column_stack([(px[:, 0] - K.cx) / K.fx, (px[:, 1] - K.cy) / K.fy, np.ones(len(px))]) @ rot
    t = h / -rays[:, 2]
    return np.array([0, 0, h]) + rays * t[:, None], px


@pytest.mark.parametrize("motion", [
    dict(pitch=2e-3), dict(heave=4e-3), dict(forward=0.4), dict(roll=1.5e-3), dict(yaw=1e-3),
    dict(pitch=-1.5e-3, heave=-3e-3, forward=0.3, roll=5e-4, lateral=2e-3),
    dict(pitch=1e-3, heave=3e-3, forward=0.8),  # 24 m/s at 30 fps
])
def test_fit_recovers_a_rigid_motion_from_exact_projection(motion):
    tilt = math.radians(MOUNT.tilt_deg)
    pts_w, px = road_points_in_view(MOUNT.height_m, tilt)
    p = {"pitch": 0.0, "yaw": 0.0, "roll": 0.0, "heave": 0.0, "forward": 0.0, "lateral": 0.0, **motion}
    # The camera moves: forward along x, left along y, up along z, then rotates.
    cam = np.array([p["forward"], p["lateral"], MOUNT.height_m + p["heave"]])
    after = project(pts_w, cam, camera_rotation(p["pitch"], p["yaw"], p["roll"], tilt))
    fit = fit_motion(RoadPlane(px, K, MOUNT), after - px, MotionConfig())
    est, n = fit.p, fit.n_used
    names = ["pitch", "yaw", "roll", "heave", "forward", "lateral"]
    tol = {"pitch": 2e-5, "yaw": 2e-5, "roll": 2e-5, "heave": 1e-4, "forward": 0.005, "lateral": 1e-4}
    for name, value in zip(names, est, strict=True):
        assert value == pytest.approx(p[name], abs=tol[name] + 0.02 * abs(p[name])), name
    assert n == len(px)


def test_fit_ignores_outliers_and_lost_tracks():
    tilt = math.radians(MOUNT.tilt_deg)
    pts_w, px = road_points_in_view(MOUNT.height_m, tilt)
    cam = np.array([0.3, 0, MOUNT.height_m + 0.004])
    flow = project(pts_w, cam, camera_rotation(1e-3, 0, 0, tilt)) - px
    rng = np.random.default_rng(0)
    flow += rng.normal(0, 0.03, flow.shape)
    bad = rng.random(len(flow)) < 0.15  # a roadside object: 15% of points move wildly
    flow[bad] += rng.normal(0, 5, (bad.sum(), 2))
    flow[:5] = np.nan
    fit = fit_motion(RoadPlane(px, K, MOUNT), flow, MotionConfig())
    est, n = fit.p, fit.n_used
    assert est[0] == pytest.approx(1e-3, rel=0.05)
    assert est[3] == pytest.approx(0.004, rel=0.15)
    assert n == len(px) - 5


def _pitch_pair_flow(pitch: float, body_heave: float, forward: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Grid pixels of the road band and their exact flow (px) for one pair: the car pitches by
    ``pitch`` (rad) about a centre MOUNT.lever_m behind the camera, whose own heave is
    ``body_heave`` (m), while driving ``forward`` (m)."""
    tilt = math.radians(MOUNT.tilt_deg)
    pts_w, px = road_points_in_view(MOUNT.height_m, tilt)
    cam = np.array([forward, 0.0, MOUNT.height_m + body_heave - MOUNT.lever_m * math.sin(pitch)])
    return px, project(pts_w, cam, camera_rotation(pitch, 0, 0, tilt)) - px


def test_the_heave_prior_keeps_flow_noise_out_of_the_pitch():
    """Flow noise trades pitch against heave (their flows are nearly collinear over the band).
    The prior on the body's heave at the pitch centre (30 fps: 3.3 mm per pair) takes that
    trade away: over 40 noisy pairs of a car pitching by 1 mrad with no body heave, the pitch
    error is well under the unconstrained fit's, without a bias."""
    fps, pitch = 30.0, 1e-3
    px, flow = _pitch_pair_flow(pitch, 0.0)
    cfg = MotionConfig()
    prior = prior_precision(cfg, fps, MOUNT.lever_m)
    rng = np.random.default_rng(5)
    errs = {False: [], True: []}
    for _ in range(40):
        noisy = flow + rng.normal(0, 0.4, flow.shape)
        for with_prior in (False, True):
            fit = fit_motion(RoadPlane(px, K, MOUNT), noisy, cfg, prior if with_prior else None)
            errs[with_prior].append(fit.p[0] - pitch)
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in errs.items()}
    assert rms[True] < 0.8 * rms[False], rms
    assert abs(np.mean(errs[True])) < 0.2 * pitch, np.mean(errs[True])


def test_the_heave_prior_reads_a_body_heave_low_by_a_fixed_share():
    """The prior's price, measured in exact flow at 30 fps (the fit's 0.3 px residual floor,
    where the prior is weakest; it grows with the residual): a body heave is read at about
    80 % of its size whatever that size (the prior is Gaussian: a share, not an offset), and
    the pitch beside it low in proportion (15 % at 6 mm per pair, 1.8 prior sd). The fit
    without the prior reads both exactly. (A Huber prior, which lets a large heave through, was
    measured and dropped: where the flow is weak it let the fit run off, pitch r 0.05
    instead of 0.87 on the hooded pavers of tests/test_periodic_surface.py.)"""
    fps, pitch = 30.0, 1e-3
    cfg = MotionConfig()
    prior = prior_precision(cfg, fps, MOUNT.lever_m)
    read = {}
    for body in (6e-3, 16e-3):
        px, flow = _pitch_pair_flow(pitch, body)
        fit = fit_motion(RoadPlane(px, K, MOUNT), flow, cfg, prior)
        read[body] = (fit.p[3] + MOUNT.lever_m * fit.p[0]) / body
        free = fit_motion(RoadPlane(px, K, MOUNT), flow, cfg)
        assert free.p[0] == pytest.approx(pitch, rel=0.01)
        assert free.p[3] + MOUNT.lever_m * free.p[0] == pytest.approx(body, rel=0.01)
        if body == 6e-3:
            assert fit.p[0] == pytest.approx(pitch, rel=0.2)
    assert 0.7 < read[6e-3] < 0.9, read
    assert read[16e-3] == pytest.approx(read[6e-3], abs=0.02), read


def test_the_heave_prior_constrains_the_body_not_the_camera():
    """The prior's precision acts on heave + lever x pitch only: a pitch with the camera
    heave the lever implies (no body heave) costs nothing, and no prior is all zeros."""
    cfg = MotionConfig(heave_prior_mps=0.1)
    prec = prior_precision(cfg, 30.0, 2.0)
    step = np.array([1e-3, 0, 0, -2e-3, 0.5, 0])  # pitch 1 mrad, camera down by lever x pitch
    assert step @ prec @ step == pytest.approx(0.0, abs=1e-12)
    body = np.array([0, 0, 0, 0.1 / 30, 0, 0])  # one sd of body heave
    assert body @ prec @ body == pytest.approx(1.0)
    assert not prior_precision(MotionConfig(heave_prior_mps=0.0), 30.0, 2.0).any()


def test_estimate_motion_on_a_translated_texture_reads_pitch():
    """A whole-image vertical shift of s px is a pitch of about -s / fy rad."""
    rng = np.random.default_rng(1)
    base = cv2.GaussianBlur(rng.random((400, 480)).astype(np.float32), (0, 0), 2.0)
    base = ((base - base.min()) / np.ptp(base) * 255).astype(np.uint8)
    shifts = 0.6 * np.sin(np.arange(40) * 0.4)
    offsets = np.concatenate([[0], np.cumsum(shifts)])
    frames = [cv2.warpAffine(base, np.float32([[1, 0, -80], [0, 1, o - 80]]), (320, 240),
                             flags=cv2.INTER_CUBIC) for o in offsets]
    from features.flow import make_flow

    m = estimate_motion(frames, 30.0, K, MOUNT, MotionConfig(), flow=make_flow("dis", preset="medium"))
    assert len(m) == 40
    np.testing.assert_allclose(m.t, (np.arange(40) + 0.5) / 30)
    est = -m.pitch.to_numpy() * K.fy
    assert np.corrcoef(est, shifts)[0, 1] > 0.99
    assert np.median(np.abs(est - shifts)) < 0.05


def test_band_derivative_is_exact_in_band_and_blocks_out_of_band():
    fs, t = 30.0, np.arange(600) / 30.0
    x = np.sin(2 * np.pi * 2.0 * t) + 0.5 * np.sin(2 * np.pi * 0.05 * t)
    d = band_derivative(x, fs, 0.5, 8.0)
    expected = 2 * np.pi * 2.0 * np.cos(2 * np.pi * 2.0 * t)
    mid = slice(60, -60)
    np.testing.assert_allclose(d[mid], expected[mid], atol=0.05 * 2 * np.pi * 2.0)
    second = band_derivative(x, fs, 0.5, 8.0, order=2)
    np.testing.assert_allclose(second[mid], -(2 * np.pi * 2.0) ** 2 * np.sin(2 * np.pi * 2.0 * t)[mid],
                               atol=0.05 * (2 * np.pi * 2.0) ** 2)


def test_paper_acceleration_is_the_second_difference():
    fps = 10.0
    d = 0.5 * 3.0 * (np.arange(20) / fps) ** 2  # D_k = 1.5 t^2 px: its second time derivative is 3
    a = paper_acceleration(d, fps)
    assert a.size == 18  # two finite differences: n - 2 values
    np.testing.assert_allclose(a, 3.0, rtol=1e-9)


def test_calibration_recovers_band_gains():
    rng = np.random.default_rng(2)
    n, fps = 900, 30.0
    motion = pd.DataFrame({"t": (np.arange(n) + 0.5) / fps, "pitch": rng.normal(0, 1e-3, n),
                           "heave": rng.normal(0, 2e-3, n), "d_paper": np.nan, "roll": 0.0, "forward": 0.4})
    from features.motion import band_components

    comps = band_components(motion, fps, MOUNT)
    truth = Calibration(gain_pitch=(0.2, 0.9, 1.1, 0.8, 0.5), gain_heave=(0.7, 0.3, 0.0, 0.1, 0.0))
    target = comps @ truth.coefficients()
    fit = fit_calibration([comps], [target], ["d0"])
    np.testing.assert_allclose(fit.gain_pitch, truth.gain_pitch, atol=0.02)
    np.testing.assert_allclose(fit.gain_heave, truth.gain_heave, atol=0.02)
    acc = acceleration(motion, fps, MOUNT, fit)
    np.testing.assert_allclose(acc.a_z, target, atol=0.05 * np.std(target))
    assert Calibration.from_dict(fit.to_dict()) == fit


def test_calibration_keeps_the_targets_amplitude_where_the_estimate_is_noisy():
    """Least squares on a noisy estimate shrinks it by its noise share; the calibrated a_z
    has the target's RMS instead, and the same correlation with it."""
    from features.motion import band_components

    rng = np.random.default_rng(5)
    n, fps = 3000, 30.0
    true_pitch = np.cumsum(rng.normal(0, 1e-4, n))  # rad per pair: a smooth random walk
    motion = pd.DataFrame({"t": (np.arange(n) + 0.5) / fps, "pitch": true_pitch, "heave": 0.0,
                           "d_paper": np.nan, "roll": 0.0, "forward": 0.4})
    target = band_components(motion, fps, MOUNT) @ Calibration(gain_pitch=(1.0,) * 5,
                                                                gain_heave=(0.0,) * 5).coefficients()
    noisy = motion.assign(pitch=true_pitch + rng.normal(0, 1e-4, n))  # most of the estimate is noise
    comps = band_components(noisy, fps, MOUNT)
    fit = fit_calibration([comps], [target], ["d0"])
    a_z = comps @ fit.coefficients()
    assert np.std(a_z) == pytest.approx(np.std(target), rel=0.01)
    ls = np.linalg.lstsq(comps, target, rcond=None)[0]
    assert np.std(comps @ ls) < 0.8 * np.std(target)  # what least squares alone reads
    assert np.corrcoef(a_z, target)[0, 1] == pytest.approx(np.corrcoef(comps @ ls, target)[0, 1], abs=0.01)
    # An estimate of pure noise is not blown up to the target's amplitude: at most 2x least squares.
    unrelated = band_components(motion.assign(pitch=rng.normal(0, 1e-4, n)), fps, MOUNT)
    guess = unrelated @ fit_calibration([unrelated], [target], ["d0"]).coefficients()
    ls_guess = unrelated @ np.linalg.lstsq(unrelated, target, rcond=None)[0]
    assert np.std(guess) == pytest.approx(2.0 * np.std(ls_guess), rel=0.02) and np.std(guess) < 0.5 * np.std(target)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 7, 10, 331, 400])
def test_the_fits_median_is_numpys(n):
    # the robust scale's one-partition median gives np.median's value, odd and even counts alike
    rng = np.random.default_rng(n)
    for _ in range(50):
        x = np.abs(rng.standard_normal(n)) * rng.uniform(0.01, 100)
        assert finite_median(x) == float(np.median(x))
    assert finite_median(np.array([3.0, 1.0])) == 2.0
    assert math.isnan(finite_median(np.array([])))
