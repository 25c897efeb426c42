"""The per-pair tracker: the plane homography is exact, the flow starts from a first guess,
and points that stay wrong or still are learned and left out. (A lost tracker finding a
large forward step, and a hood over the road band, are checked on rendered pavers in
test_periodic_surface.py.)"""

import cv2
import numpy as np
import pytest

from features.flow import make_flow
from features.motion import Intrinsics, MotionConfig, Mount, RoadPlane, grid, road_rows
from features.road_tracker import PersistentOutliers, predicted_field, through_homography

K = Intrinsics.from_fov(320, 240, 50.0)
MOUNT = Mount(height_m=1.4, tilt_deg=8.0, lever_m=2.0)


def road_plane() -> RoadPlane:
    y0, y1 = road_rows(K, MOUNT, MotionConfig())
    return RoadPlane(grid(K.width, K.height, 8, y0, y1), K, MOUNT)


@pytest.mark.parametrize("p", [[0, 0, 0, 0, 0.7, 0], [3e-3, 1e-3, 2e-3, 0.01, 0.7, 0.02], [-2e-3, 0, 0, -4e-3, 2.5, 0]])
def test_the_plane_homography_moves_every_road_point_as_the_exact_projection(p):
    plane = road_plane()
    p = np.array(p, dtype=float)
    moved = through_homography(plane.homography(p), plane.points)
    n = len(plane.points)
    flow = plane.flow(p)
    np.testing.assert_allclose(moved - plane.points, np.column_stack([flow[:n], flow[n:]]), atol=1e-6)


def random_texture(shape, seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.random(shape).astype(np.float32), (0, 0), 1.5)
    return ((img - img.min()) / np.ptp(img) * 255).astype(np.uint8)


@pytest.mark.parametrize("method", ["dis", "farneback", "lk", "hs"])
def test_every_flow_method_starts_from_the_first_guess(method):
    """A 24 px shift of fine texture: found from a guess 2 px off it."""
    big = random_texture((260, 400))
    prev, nxt = big[40:140, 40:340], big[64:164, 40:340]  # content moves up 24 px
    pts = grid(300, 100, 10, 20, 80) + np.array([0, 0], dtype=np.float32)
    pts = pts[(pts[:, 0] > 30) & (pts[:, 0] < 270)]
    guess = np.zeros((100, 300, 2), np.float32)
    guess[..., 1] = -22.0
    flow = make_flow(method)
    got = flow(prev, nxt, pts, init=guess)
    assert np.nanmedian(np.abs(got[:, 1] + 24.0)) < 0.3
    with pytest.raises(ValueError, match="init"):
        flow(prev, nxt, pts, init=guess[:50])


def test_predicted_field_is_the_homography_at_every_pixel():
    plane = road_plane()
    h = plane.homography(np.array([0, 0, 0, 0, 0.5, 0.0]))
    field = predicted_field(h, K.width, 150, 200)
    assert field.shape == (50, K.width, 2)
    x, y = 100, 170
    np.testing.assert_allclose(field[y - 150, x], through_homography(h, np.array([[x, y]]))[0] - [x, y], atol=1e-4)


def test_a_point_that_stays_wrong_or_still_is_masked_and_comes_back_when_it_agrees():
    mask = PersistentOutliers(10, fps=30.0, tau_s=1.0)
    rng = np.random.default_rng(0)
    road = np.tile([0.0, 3.0], (10, 1))  # px per pair: the road moves down the image
    resid = np.full(10, 0.2)
    resid[3] = 6.0  # a car ahead: moves, but not as the road does
    for _ in range(30):
        flow = road + rng.normal(0, 0.1, (10, 2))
        flow[7] = rng.normal(0, 0.1, 2)  # the hood: noise about zero
        mask.update(resid, flow)
    assert mask.masked().tolist() == [i in (3, 7) for i in range(10)]
    mask.update(np.where(np.arange(10) == 5, 6.0, 0.2), road)  # one bad pair: not persistent
    assert not mask.masked()[5]
    for _ in range(90):
        mask.update(np.full(10, 0.2), road)
    assert not mask.masked().any()
    for _ in range(90):  # a car at a standstill: nothing moves, nothing is masked for it
        mask.update(np.full(10, 0.05), rng.normal(0, 0.05, (10, 2)))
    assert not mask.masked().any()


def test_a_far_road_point_at_low_speed_moves_little_but_as_its_depth_says_and_stays_in():
    """Forward flow grows as s^2 down the band: the far row sees 3 % of the bottom row's."""
    weight = np.array([1.0, 1.0, 0.3, 0.03, 0.03, 1.0])
    mask = PersistentOutliers(6, fps=30.0, tau_s=1.0, depth_weight=weight)
    road = 2.0 * weight  # px per pair down the image: 2 px at the bottom, 0.06 px far away
    for _ in range(60):
        flow = np.column_stack([np.zeros(6), road])
        flow[5] = 0.0  # a hood at the bottom
        mask.update(np.full(6, 0.1), flow)
    assert mask.masked().tolist() == [False, False, False, False, False, True]


def test_a_diverged_fit_is_a_failed_fit_and_a_cars_motion_is_kept():
    from features.motion import Fit
    from features.road_tracker import MAX_RATES, plausible

    fps = 30.0
    car = np.array([0.5, 0.2, 0.3, 0.4, 25.0, 1.0]) / fps  # rad/s and m/s as per-pair steps
    sd = np.full(6, 1e-4)
    # A hard drive (3 rad/s, 4 m/s heave, 60 m/s, 8 m/s sideways) read over one pair spanning 3
    # ticks of a clock that dropped frames, by a camera 2.5x lower than assumed, is kept.
    hard = np.array([3.0, 3.0, 3.0, 4.0, 60.0, 8.0]) * 3 * 2.5 / fps
    np.testing.assert_array_equal(plausible(Fit(hard, sd, 0.3, 200), fps).p, hard)
    kept = plausible(Fit(car, sd, 0.3, 200), fps)
    np.testing.assert_array_equal(kept.p, car)
    # One read 4e13 m/s on a real drive; each parameter just past its bound fails alone.
    for i in range(6):
        wild = car.copy()
        wild[i] = 1.01 * MAX_RATES[i] / fps
        failed = plausible(Fit(wild, sd, 0.3, 200), fps)
        assert np.isnan(failed.p).all() and np.isnan(failed.sd).all() and failed.n_used == 200
    # The bounds are rates: a 2 m step per pair is 60 m/s at 30 fps (kept), 600 m/s at 300 fps.
    fast = car.copy()
    fast[4] = 60.0 / 30.0
    assert np.isfinite(plausible(Fit(fast, sd, 0.3, 200), 30.0).p).all()
    assert np.isnan(plausible(Fit(fast, sd, 0.3, 200), 300.0).p).all()


def test_a_diverged_solve_is_not_the_next_pairs_first_guess(monkeypatch):
    """The tracker asks plausible(): a pair whose solve ran away is a failed fit, and the next
    pair starts from no guess rather than from it."""
    from features import road_tracker
    from features.motion import Fit

    wild = np.array([0.0, 0.0, 0.0, 0.0, 4.6e13 / 30.0, 0.0])  # the 4.6e13 m/s of a real drive
    monkeypatch.setattr(road_tracker, "fit_motion",
                        lambda plane, flow, cfg, prior=None: Fit(wild, np.full(6, 1e-3), 0.2, 200))
    pm = road_tracker.PairMeasurer(K, MOUNT, MotionConfig(), make_flow("dis", preset="medium"), 30.0)
    img = random_texture((K.height, K.width))
    fit, _ = pm.measure(img, img)
    assert np.isnan(fit.p).all() and pm.last is None and pm.score == -1.0


def test_each_pair_is_fitted_with_the_heave_prior_of_its_rate_and_lever(monkeypatch):
    """The tracker hands fit_motion the prior of its clock and the mount's lever (the joint
    fit with the far field's rows too), and none when heave_prior_mps is 0."""
    from features import road_tracker
    from features.motion import Fit, prior_precision

    seen = []

    def fake_fit(plane, flow, cfg, prior=None, extra=None):
        seen.append(prior)
        return Fit(np.zeros(6), np.full(6, 1e-3), 0.2, 200)

    monkeypatch.setattr(road_tracker, "fit_motion", fake_fit)
    img = random_texture((K.height, K.width))
    for cfg, fps in ((MotionConfig(), 24.0), (MotionConfig(heave_prior_mps=0.0), 30.0)):
        seen.clear()
        road_tracker.PairMeasurer(K, MOUNT, cfg, make_flow("dis", preset="medium"), fps).measure(img, img)
        assert seen and all(np.array_equal(p, prior_precision(cfg, fps, MOUNT.lever_m)) for p in seen)
    assert not seen[0].any()  # no prior: a zero precision


def test_point_texture_is_the_weaker_gradient_and_fit_points_keeps_enough():
    from features.road_tracker import TEXTURED_MIN_POINTS, TEXTURED_MIN_SHARE, fit_points, point_texture

    img = random_texture((100, 200)).astype(np.float32)
    img[:, 100:150] = 90  # flat road: nothing for the flow to match
    img[:, 150:] = np.where(np.arange(200)[None, 150:] < 175, 60.0, 160.0)  # an edge: the flow across it only
    pts = grid(200, 100, 10, 10, 90).astype(np.float32)
    tex = point_texture(img, pts)
    x = pts[:, 0]
    assert tex[x < 90].min() > 1.0 and tex[(x > 110) & (x < 140)].max() < 1e-3
    assert tex[(x > 160) & (x < 190)].max() < 1e-3  # strong along x, none along y: the weaker is 0
    np.testing.assert_allclose(point_texture(2 * img, pts), 2 * tex, rtol=1e-4)  # gray levels/px
    # The fit takes the textured unmasked points; the gate off, or too few of them, takes all unmasked.
    masked = np.zeros(len(pts), bool)
    masked[:5] = True
    np.testing.assert_array_equal(fit_points(tex, masked, 0.3), (tex >= 0.3) & ~masked)
    np.testing.assert_array_equal(fit_points(tex, masked, 0.0), ~masked)
    np.testing.assert_array_equal(fit_points(None, masked, 0.3), ~masked)
    need = int(np.ceil(max(TEXTURED_MIN_SHARE * (~masked).sum(), TEXTURED_MIN_POINTS)))  # 24 of 155 here
    few = np.zeros(len(pts))
    few[5:5 + need - 1] = 5.0  # textured and unmasked, one short of what the fit needs
    np.testing.assert_array_equal(fit_points(few, masked, 0.3), ~masked)
    few[5 + need - 1] = 5.0
    assert fit_points(few, masked, 0.3).sum() == need
    few[:] = 0.0
    few[:need] = 5.0  # as many textured, but 5 of them masked: too few again
    np.testing.assert_array_equal(fit_points(few, masked, 0.3), ~masked)
    # On a small band the least count decides: 19 of 40 unmasked points textured is too few.
    small_masked = np.zeros(40, bool)
    small = np.where(np.arange(40) < TEXTURED_MIN_POINTS - 1, 5.0, 0.0)
    assert TEXTURED_MIN_POINTS - 1 > TEXTURED_MIN_SHARE * 40
    assert fit_points(small, small_masked, 0.3).all()
    small[TEXTURED_MIN_POINTS - 1] = 5.0
    assert fit_points(small, small_masked, 0.3).sum() == TEXTURED_MIN_POINTS


def test_persistent_outliers_keep_the_averages_of_points_the_fit_did_not_use():
    mask = PersistentOutliers(4, fps=10.0, tau_s=1.0)
    mask.update(np.full(4, 0.2), np.tile([0.0, 3.0], (4, 1)))
    before_resid, before_flow = mask.resid.copy(), mask.flow.copy()
    used = np.array([True, True, False, False])
    mask.update(np.full(4, 5.0), np.tile([0.0, 9.0], (4, 1)), where=used)
    np.testing.assert_array_equal(mask.resid[~used], before_resid[~used])
    np.testing.assert_array_equal(mask.flow[~used], before_flow[~used])
    assert (mask.resid[used] > before_resid[used]).all() and (mask.flow[used, 1] > 3.0).all()
    fresh = PersistentOutliers(2, fps=10.0)  # a point never used keeps no average at all
    fresh.update(np.full(2, 0.2), np.zeros((2, 2)), where=np.array([True, False]))
    assert np.isnan(fresh.flow[1]).all() and np.isfinite(fresh.flow[0]).all()


@pytest.mark.parametrize("noise", [0.0, 2.0])
def test_flat_road_pulls_the_pitch_towards_zero_unless_textureless_points_are_left_out(noise):
    """A uniform vertical shift (a pitch of -shift / fy rad) of a frame whose right 60 % is flat
    grey, with fresh sensor noise of ``noise`` gray levels on every frame: on the flat part the
    flow finds nothing to match and stays near its first guess, the predicted motion with no
    pitch, and the fit reads well under the pitch; with min_point_texture 0.3 gray levels/px
    (measured on the smoothed band, above what the noise leaves) it fits only the textured
    points and reads it whole."""
    from features.road_tracker import estimate_motion

    rng = np.random.default_rng(1)
    base = cv2.GaussianBlur(rng.random((400, 480)).astype(np.float32), (0, 0), 2.0)
    base = ((base - base.min()) / np.ptp(base) * 255).astype(np.uint8)
    base[:, 80 + 128:] = 90
    shifts = 0.6 * np.sin(np.arange(40) * 0.4)  # px per pair
    offsets = np.concatenate([[0], np.cumsum(shifts)])
    frames = [np.clip(cv2.warpAffine(base, np.float32([[1, 0, -80], [0, 1, o - 80]]), (320, 240),
                                     flags=cv2.INTER_CUBIC) + rng.normal(0, noise, (240, 320)), 0, 255).astype(np.uint8)
              for o in offsets]
    gains, used = {}, {}
    for thr in (0.0, 0.3):
        # the road band's gate alone: the far field would read the frame's uniform shift anyway
        m = estimate_motion(frames, 30.0, K, MOUNT, MotionConfig(min_point_texture=thr, far_field=False),
                            flow=make_flow("dis"))
        est = -m.pitch_fit.to_numpy() * K.fy
        gains[thr], used[thr] = np.polyfit(shifts, est, 1)[0], np.median(m.n_used)
        if thr:
            assert np.median(np.abs(est - shifts)) < 0.06
            assert m.inlier_frac.median() > 0.9  # it explains the points it fits
    # It fits the textured 40 % (and, with noise, some of the flat road).
    assert 0.3 < used[0.3] / used[0.0] < (0.5 if noise == 0 else 0.8)
    assert gains[0.0] < 0.75 and 0.9 < gains[0.3] < 1.1


def test_predicted_field_gives_no_guess_where_the_homography_sends_a_row_to_infinity():
    """w = 1 - y / 128: the row y = 128 maps to infinity and the rows below it behind the
    camera; near it the guesses leave the frame. Each gets 0, without a warning, and every
    other pixel keeps its exact mapping."""
    import warnings

    h = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0 / 128, 1.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        field = predicted_field(h, 16, 0, 136)
    assert np.isfinite(field).all()
    assert not field[128:].any()
    ys, xs = np.mgrid[0:136, 0:16]
    pts = np.column_stack([xs.ravel(), ys.ravel()]).astype(float)
    with np.errstate(divide="ignore", invalid="ignore"):  # the row at infinity
        exact = through_homography(h, pts) - pts
    kept = (pts[:, 1] < 128) & (np.abs(exact) <= 136).all(axis=1)
    assert 0.3 < kept.mean() < 0.75  # both kinds are there
    np.testing.assert_allclose(field.reshape(-1, 2)[kept], exact[kept], rtol=1e-4)
    assert not field.reshape(-1, 2)[~kept].any()


@pytest.mark.parametrize("step_m", [3.0, 4.0])
def test_road_the_camera_passes_within_the_step_gets_no_guess(step_m):
    """A forward step longer than the distance to the band's nearest road (a low frame rate
    at speed): rows that end up behind the camera get 0, not a huge finite guess; the road
    still ahead keeps the exact homography."""
    plane = road_plane()
    h = plane.homography(np.array([0, 0, 0, 0, step_m, 0.0]))
    field = predicted_field(h, K.width, 120, K.height).reshape(-1, 2)
    ys, xs = np.mgrid[120:K.height, 0:K.width]
    pts = np.column_stack([xs.ravel(), ys.ravel()]).astype(float)
    w = np.column_stack([pts, np.ones(len(pts))]) @ h[2]
    behind = w <= 0
    assert behind.mean() > 0.2
    assert not field[behind].any()
    exact = through_homography(h, pts[~behind]) - pts[~behind]
    near = (np.abs(exact) <= K.height).all(axis=1)
    assert near.mean() > 0.4
    np.testing.assert_allclose(field[~behind][near], exact[near], rtol=1e-3, atol=1e-2)


def test_inlier_frac_counts_only_the_points_the_fit_used():
    """``explained``: points left out of the fit (masked or textureless) that miss by 10 px,
    and a fitted point without flow, are not counted; of the rest, one that misses by 2 px
    (over 3 huber_px) is. A failed fit explains none."""
    from features.motion import Fit
    from features.road_tracker import PairMeasurer

    pair = PairMeasurer(K, MOUNT, MotionConfig(), make_flow("dis"), 30.0)
    n = len(pair.road_pts)
    p = np.array([0.002, 0.0, 0.0, 0.0, 0.6, 0.0])
    flow = pair.plane.flow(p)
    vec = np.column_stack([flow[:n], flow[n:]])
    pair.in_fit = np.arange(n) % 2 == 0  # the odd points are out of the fit
    vec[~pair.in_fit] += 10.0
    vec[0] = np.nan  # fitted, but no flow
    vec[2] += [2.0, 0.0]  # fitted and missed
    fit = Fit(p, np.zeros(6), 0.3, int(pair.in_fit.sum()) - 1)
    used = int(pair.in_fit.sum()) - 1
    assert pair.explained(fit, vec) == pytest.approx((used - 1) / used)
    assert pair.explained(Fit(np.full(6, np.nan), np.full(6, np.nan), np.nan, 0), vec) == 0.0
    pair.in_fit[:] = False
    assert pair.explained(fit, vec) == 0.0


@pytest.mark.parametrize("step_m", [1.0, 2.0])
def test_a_step_that_zooms_the_near_road_is_measured_through_the_warped_frame(step_m):
    """A forward step of 1 or 2 m per frame (10-20 m/s at 10 fps) with a pitch of 4 mrad: the
    near road's image grows by 23-46 % between the frames, so the flow's patches, which match
    by translation, miss it from the predicted first guess (the fit reads the pitch low and
    explains under 85 % of its points). Through the second frame warped by the predicted
    motion, the flow finds only what the prediction missed, between images of one scale, and
    the fit reads the pitch and step to within 10 % and 0.5 %."""
    from features.road_tracker import PARAMS, PairMeasurer

    k, mount = Intrinsics.from_fov(320, 240, 60), Mount(height_m=1.4, tilt_deg=6.0, lever_m=2.0)
    first = cv2.GaussianBlur(np.random.default_rng(3).uniform(40, 200, (240, 320)).astype(np.float32), (0, 0),
                             1.5).astype(np.uint8)
    p = np.zeros(len(PARAMS))
    p[PARAMS.index("forward")], p[PARAMS.index("pitch")] = step_m, 0.004
    fits = {}
    for zoom in (0.0, 0.1):
        m = PairMeasurer(k, mount, MotionConfig(warp_zoom=zoom, heave_prior_mps=0.0, far_field=False),
                         make_flow("dis"), 10.0)
        second = cv2.warpPerspective(first, m.plane.homography(p), (320, 240), flags=cv2.INTER_LINEAR)
        m.last, m.started, m.score = p.copy(), True, 1.0  # tracking: the last pair's motion is the guess
        fit, vec = m.measure(first, second)
        fits[zoom] = (fit.p, m.explained(fit, vec), m.zoom(p))
    plain, warped = fits[0.0], fits[0.1]
    assert warped[2] > 0.2  # the near road zooms
    assert abs(warped[0][PARAMS.index("pitch")] / 0.004 - 1) < 0.1 and warped[1] > 0.9
    assert abs(warped[0][PARAMS.index("forward")] / step_m - 1) < 0.005
    assert abs(plain[0][PARAMS.index("pitch")] / 0.004 - 1) > 0.2 and plain[1] < 0.85


def zooming_tracker(warp_zoom: float, calls: list):
    """(measurer, first frame, second frame, step) of a tracking PairMeasurer at 10 fps on a
    textured road whose true step (1.5 m forward) zooms its near road by about a third; each
    flow call appends whether it was given a first guess to ``calls``."""
    from features.road_tracker import PARAMS, PairMeasurer

    k, mount = Intrinsics.from_fov(320, 240, 60), Mount(height_m=1.4, tilt_deg=6.0, lever_m=2.0)
    first = cv2.GaussianBlur(np.random.default_rng(5).uniform(40, 200, (240, 320)).astype(np.float32), (0, 0),
                             1.5).astype(np.uint8)
    dis = make_flow("dis")

    def counted(*args, **kwargs):
        calls.append(kwargs.get("init") is not None)
        return dis(*args, **kwargs)

    m = PairMeasurer(k, mount, MotionConfig(warp_zoom=warp_zoom, heave_prior_mps=0.0, far_field=False), counted, 10.0)
    p = np.zeros(len(PARAMS))
    p[PARAMS.index("forward")] = 1.5
    second = cv2.warpPerspective(first, m.plane.homography(p), (320, 240), flags=cv2.INTER_LINEAR)
    m.last, m.started, m.score = p.copy(), True, 1.0  # tracking: the last pair's motion is the guess
    return m, first, second, p


def test_a_zooming_stream_runs_the_flow_both_ways_only_every_warp_check():
    """Both ways (plain and warped) on the first zooming pair and every WARP_CHECK_S; in
    between only the way that won (the warped one, on this zooming road): one flow per pair."""
    from features.road_tracker import WARP_CHECK_S

    calls = []
    m, first, second, _ = zooming_tracker(0.1, calls)
    pairs = int(WARP_CHECK_S * m.fps)
    per_pair = []
    for _ in range(pairs + 1):
        calls.clear()
        m.measure(first, second)
        per_pair.append(len(calls))
    assert m.warped and per_pair == [2] + [1] * (pairs - 1) + [2], per_pair


def test_warp_zoom_zero_never_warps_a_zooming_stream(monkeypatch):
    """warp_zoom = 0 is motion model 14's flow: on a road that zooms 30 % per pair it never
    warps the frame and runs one flow per pair from the predicted first guess."""
    import features.road_tracker as rt

    def no_warp(*args, **kwargs):
        raise AssertionError("warped_crop ran with warp_zoom = 0")

    monkeypatch.setattr(rt, "warped_crop", no_warp)
    calls = []
    m, first, second, p = zooming_tracker(0.0, calls)
    assert m.zoom(p) > 0.3 and not m.warps(p)
    for _ in range(int(rt.WARP_CHECK_S * m.fps) + 2):
        calls.clear()
        m.measure(first, second)
        assert calls == [True] and not m.pair_warped


@pytest.mark.parametrize("matched", [False, True])
@pytest.mark.parametrize("warped", [False, True])
def test_match_corr_leaves_out_masked_points_only_through_the_warped_frame(monkeypatch, warped, matched):
    """Through a warped frame a masked point (a static overlay) gets no true flow, so the
    stream's match correlation leaves it out; from the plain first guess its flow is real
    (the overlay's own, near zero) and it stays in. So point for point (the f9049861
    estimator's statistic) and at matched scale, where a sample whose blur reaches past the
    frame's edge is left out too."""
    import features.road_tracker as rt
    from features.motion import PARAMS, Fit

    stream = rt.MotionStream(10.0, K, MOUNT, MotionConfig(matched_corr=matched), make_flow("dis"))
    n = len(stream.pair.road_pts)
    vec = np.full((n, 2), 1.5)  # off the integer px, so no sample sits exactly at the blur margin
    masked = np.zeros(n, bool)
    masked[: n // 3] = True

    def measure(prev, frame, prev_s=None, frame_s=None):
        stream.pair.masked, stream.pair.pair_warped, stream.pair.photo_forward = masked, warped, None
        return Fit(np.zeros(len(PARAMS)), np.full(len(PARAMS), 0.01), 0.3, n), vec

    seen = []
    monkeypatch.setattr(stream.pair, "measure", measure)
    monkeypatch.setattr(rt.quality, "match_corr", lambda a, b, pts, v: seen.append(v.copy()) or 0.9)
    frame = np.random.default_rng(0).integers(0, 255, (K.height, K.width), dtype=np.uint8)
    stream.push(frame)
    row = stream.push(frame)
    assert row[rt.MOTION_COLUMNS.index("match_corr")] == 0.9
    left_out = ~np.isfinite(seen[0]).all(axis=1)
    expected = masked if warped else np.zeros(n, bool)
    if matched:  # p = 0: the identity warp, so the blur's reach is 10 px of the frame itself
        landed = stream.pair.road_pts + vec
        inner = ((landed >= 10) & (landed <= [K.width - 11, K.height - 11])).all(axis=1)
        assert 0 < (~inner).sum() < n / 4
        expected = expected | ~inner
    assert (left_out == expected).all()


def test_match_corr_at_matched_scale_reads_a_true_zooming_match_high_and_a_wrong_one_low():
    """A 1.5 m step at 10 fps grows the near road's image by about a third, so point for point
    the blur covers another patch of road in each frame and a true match on fine texture reads
    low; with the second frame warped back by the step's homography before the blur it reads
    about 1. The same flow 8 px off (a wrong match) reads low, and a motion without a finite
    homography falls back to the point-for-point statistic."""
    from features import quality
    from features.road_tracker import PARAMS, RoadBand, matched_scale_corr

    k, mount = Intrinsics.from_fov(320, 240, 60), Mount(height_m=1.4, tilt_deg=6.0, lever_m=2.0)
    band = RoadBand.of(k, mount, MotionConfig())
    plane = RoadPlane(band.points, k, mount)
    first = cv2.GaussianBlur(np.random.default_rng(4).uniform(0, 255, (240, 320)).astype(np.float32), (0, 0),
                             0.8).astype(np.uint8)
    p = np.zeros(len(PARAMS))
    p[PARAMS.index("forward")] = 1.5
    second = cv2.warpPerspective(first, plane.homography(p), (320, 240), flags=cv2.INTER_LINEAR)
    true = plane.flow(p).reshape(2, -1).T
    a, b = (quality.smooth(f[band.top:band.bottom]) for f in (first, second))
    point_for_point = quality.match_corr(a, b, band.crop_points, true)
    matched = matched_scale_corr(plane, band, a, second, p, true)
    assert matched > 0.98 and point_for_point < 0.85, (matched, point_for_point)
    assert matched_scale_corr(plane, band, a, second, p, true + [8.0, 0.0]) < 0.3
    lost = np.full(len(PARAMS), np.nan)
    assert matched_scale_corr(plane, band, a, second, lost, true) == pytest.approx(point_for_point)
