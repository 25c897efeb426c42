"""The RTS smoother on rates whose truth is known: noise goes down, its own uncertainty is
honest, lost and distrusted pairs are bridged, and a confident outlier stays local."""

from pathlib import Path

import numpy as np
import pytest

from features.smoother import smooth_rate

FPS = 30.0


def pitch_rate(n: int) -> np.ndarray:
    """A car's pitch rate (rad/s): a 1.4 Hz body mode and a decaying 6 Hz bump response."""
    t = np.arange(n) / FPS
    return 0.02 * np.sin(2 * np.pi * 1.4 * t) + 0.03 * np.exp(-((t - 5) % 10)) * np.sin(2 * np.pi * 6 * t)


def body_rate(n: int) -> np.ndarray:
    """Pitch rate (rad/s) of a smooth road: the body mode and a little 3 Hz."""
    t = np.arange(n) / FPS
    return 0.02 * np.sin(2 * np.pi * 1.4 * t) + 0.005 * np.sin(2 * np.pi * 3.1 * t)


def test_smoothing_lowers_the_noise_and_reports_it_conservatively():
    rng = np.random.default_rng(0)
    truth = body_rate(900)
    sd = np.full(truth.size, 0.006)
    est, post = smooth_rate(truth + rng.normal(0, 1, truth.size) * sd, sd, FPS)
    err = np.sqrt(np.mean((est - truth)[30:-30] ** 2))
    assert err < 0.6 * sd[0]  # at least 40 % less noise than the raw pairs
    assert np.corrcoef(est, truth)[0, 1] > 0.95
    # The posterior sd is conservative: never below the actual error, at most a few times it.
    assert 0.8 < np.median(post[30:-30]) / err < 6.0


def test_each_pair_weighted_by_its_own_error_beats_equal_weights():
    """A fifth of the pairs (blurred, half occluded) are 5x noisier, and their fits say so."""
    rng = np.random.default_rng(4)
    truth = body_rate(900)
    sd = np.where(rng.random(truth.size) < 0.2, 0.03, 0.006)
    z = truth + rng.normal(0, 1, truth.size) * sd
    weighted, _ = smooth_rate(z, sd, FPS)
    equal, _ = smooth_rate(z, np.full(truth.size, np.median(sd)), FPS)
    def rms(x):
        return np.sqrt(np.mean((x - truth)[30:-30] ** 2))
    assert rms(weighted) < 0.75 * rms(equal)
    assert rms(weighted) < 0.35 * rms(z)


def test_a_lost_or_distrusted_stretch_is_bridged():
    rng = np.random.default_rng(1)
    truth = pitch_rate(600)
    sd = np.full(truth.size, 0.004)
    z = truth + rng.normal(0, 1, truth.size) * sd
    z[200:206] = np.nan  # lost pairs
    z[400:404] = 5.0  # garbage the fit knew was garbage...
    sd[400:404] = 50.0  # ...as its standard error says
    est, post = smooth_rate(z, sd, FPS)
    assert np.isfinite(est).all()
    for gap in (slice(200, 206), slice(400, 404)):
        assert np.max(np.abs(est[gap] - truth[gap])) < 0.02
        assert post[gap].mean() > post[100:180].mean()  # less certain where nothing was seen


def test_a_confidently_wrong_pair_does_not_drag_its_neighbours():
    rng = np.random.default_rng(2)
    truth = pitch_rate(600)
    sd = np.full(truth.size, 0.004)
    noise = rng.normal(0, 1, truth.size) * sd
    clean, _ = smooth_rate(truth + noise, sd, FPS)
    z = truth + noise
    z[300] += 40 * sd[300]  # a fit that locked onto the wrong thing, with a small error bar
    est, _ = smooth_rate(z, sd, FPS)
    near = np.r_[290:300, 301:311]
    assert np.max(np.abs(est[near] - clean[near])) < 0.2 * 40 * sd[0]  # a fifth of the jump at most


def test_too_few_measurements_give_nan():
    est, post = smooth_rate(np.array([0.1, np.nan, np.nan, 0.2]), np.full(4, 0.01), FPS)
    assert np.isnan(est).all() and np.isnan(post).all()


@pytest.mark.parametrize("fps", [10.0, 60.0])
def test_any_frame_rate_and_units(fps):
    """The grids are relative to the data's scale: mm/s heave at 10 or 60 fps works alike."""
    rng = np.random.default_rng(3)
    t = np.arange(int(20 * fps)) / fps
    truth = 30.0 * np.sin(2 * np.pi * 1.1 * t)  # mm/s
    sd = np.full(t.size, 8.0)
    est, _ = smooth_rate(truth + rng.normal(0, 1, t.size) * sd, sd, fps)
    assert np.sqrt(np.mean((est - truth) ** 2)) < 0.8 * sd[0]


def test_a_failed_fits_huge_value_does_not_break_the_smoother():
    """The pitch-rate fits of a 10 fps drive of the 300-drive dataset (drive_00179, seed
    2027): one failed fit reads 7e9 rad/s with a standard error of 3e10 among values of
    about 1. Its variance once set the filter's diffuse start (1e19), the update lost
    everything to rounding, the covariance went negative and the backward pass died in an
    SVD (the whole features stage with it). Now every output is finite and the rates are
    the data's scale."""
    d = np.load(Path(__file__).parent / "fixtures" / "smoother_wild_fit.npz")
    x, post = smooth_rate(d["z"], d["sd"], float(d["fps"]))
    assert np.isfinite(x).all() and np.isfinite(post).all() and (post > 0).all()
    assert np.median(np.abs(x)) < 5 * np.median(np.abs(d["z"]))
