"""The heave the pitch implies through the wheelbase, checked on a rigid two-axle body."""

import numpy as np
import pandas as pd
import pytest

from features.motion import Calibration, Mount, acceleration, band_components, fit_calibration
from features.signal import band_derivative
from features.wheelbase import front_heave

FPS, L = 30.0, 2.75


def two_axle_drive(seconds: float = 60.0, seed: int = 0):
    """A rigid body whose axles ride a random road at 7-23 m/s: the front end's height (m),
    the pitch rate (rad/s, nose down > 0: the front lower) and the speed (m/s) per frame."""
    t = np.arange(int(seconds * FPS)) / FPS
    v = 15.0 + 8.0 * np.sin(2 * np.pi * t / 40.0)
    x = np.cumsum(v) / FPS
    rng = np.random.default_rng(seed)
    k = rng.uniform(0.05, 3.0, 60)  # rad/m: road waves of 2-125 m
    amp, phase = 0.01 / k**0.8 * rng.uniform(0.5, 1.0, 60), rng.uniform(0, 2 * np.pi, 60)

    def road(s):
        return (amp[:, None] * np.sin(k[:, None] * s[None, :] + phase[:, None])).sum(axis=0)

    front, rear = road(x), road(x - L)
    return front, np.gradient((rear - front) / L) * FPS, v


def band_r_and_gain(truth: np.ndarray, est: np.ndarray, lo: float, hi: float) -> tuple[float, float]:
    a, b = (band_derivative(z, FPS, lo, hi, order=2)[150:-150] for z in (truth, est))
    return float(np.corrcoef(a, b)[0, 1]), float(np.std(b) / np.std(a))


def test_the_front_ends_height_follows_from_the_pitch_at_a_changing_speed():
    """Below the first whole-wheelbase frequency (v / L, here at least 2.5 Hz) the pitch
    history gives the front end's vertical acceleration back: r 0.98, amplitude within 10 %.
    Solved as if the speed were constant (its mean), r falls to 0.85. Over 0.5-8 Hz, where
    the whole-wheelbase frequencies lie, r is 0.73 with the body's wheelbase and 0.34 with
    one of 1.8 m."""
    front, pitch_rate, v = two_axle_drive()
    r, gain = band_r_and_gain(front, front_heave(pitch_rate, v, FPS, L), 0.5, 2.0)
    assert r > 0.97 and 0.9 < gain < 1.1
    r_constant, _ = band_r_and_gain(front, front_heave(pitch_rate, np.full(v.size, v.mean()), FPS, L), 0.5, 2.0)
    assert r_constant < r - 0.08
    r_full, _ = band_r_and_gain(front, front_heave(pitch_rate, v, FPS, L), 0.5, 8.0)
    r_wrong, _ = band_r_and_gain(front, front_heave(pitch_rate, v, FPS, 1.8), 0.5, 8.0)
    assert r_full > 0.65 and r_wrong < r_full - 0.25


def test_a_pitch_wave_one_wheelbase_long_gives_no_heave_and_a_longer_one_does():
    """Where the road repeats every wheelbase both axles rise together, so a pitch at that
    wavenumber carries no heave: the regularised inversion gives it none (gain 0 there), while
    a wave 1.5 wheelbases long comes out at its full gain L / |1 - e^{-ikL}| = L / 2."""
    t = np.arange(1800) / FPS
    v = np.full(t.size, 20.0)
    x = v * t
    mid = slice(300, -300)
    heave = {}
    for wavelength in (L, 1.5 * L):
        theta = 0.01 * np.sin(2 * np.pi * x / wavelength)
        heave[wavelength] = np.std(front_heave(np.gradient(theta) * FPS, v, FPS, L)[mid]) / np.std(theta[mid])
    assert heave[1.5 * L] == pytest.approx(L / 2, rel=0.05)
    assert heave[L] < 0.01 * L / 2


def test_the_calibration_fits_the_wheelbase_term_and_a_card_without_it_reads_as_before():
    """A target made of the pitch, heave and wheelbase terms gives their gains back; a
    calibration written before the term (no gain_wheelbase, no wheelbase_m) reads as no term
    and computes its a_z with the two columns per band it always had."""
    front, pitch_rate, v = two_axle_drive(seed=1)
    n = front.size
    rng = np.random.default_rng(3)
    motion = pd.DataFrame({"t": (np.arange(n) + 0.5) / FPS, "pitch": pitch_rate / FPS,
                           "heave": rng.normal(0, 2e-3, n), "d_paper": np.nan, "roll": 0.0, "forward": v / FPS})
    mount = Mount()
    comps = band_components(motion, FPS, mount, wheelbase_m=L)
    assert comps.shape == (n, 15)
    truth = Calibration(gain_pitch=(0.0, 0.9, 0.6, 0.7, 0.2), gain_heave=(0.5, 0.2, 0.0, 0.2, 0.0),
                        gain_wheelbase=(0.4, 0.3, 0.0, 0.1, 0.0), wheelbase_m=L)
    target = comps @ truth.coefficients()
    fit = fit_calibration([comps], [target], ["d0"], wheelbase_m=L)
    np.testing.assert_allclose(fit.gain_wheelbase, truth.gain_wheelbase, atol=0.03)
    np.testing.assert_allclose(fit.gain_pitch, truth.gain_pitch, atol=0.03)
    assert fit.uses_wheelbase and Calibration.from_dict(fit.to_dict()) == fit
    np.testing.assert_allclose(acceleration(motion, FPS, mount, fit).a_z, target, atol=0.05 * np.std(target))
    with pytest.raises(ValueError, match="component columns"):  # components of another layout
        fit_calibration([comps], [target], ["d0"])

    old = {k: v for k, v in truth.to_dict().items() if k not in ("gain_wheelbase", "wheelbase_m")}
    before = Calibration.from_dict(old)
    assert not before.uses_wheelbase and before.coefficients().size == 10
    two = band_components(motion, FPS, mount)
    np.testing.assert_array_equal(two, comps.reshape(n, 5, 3)[:, :, :2].reshape(n, 10))
    by_hand = sum(g * two[:, 2 * b] + h * two[:, 2 * b + 1]
                  for b, (g, h) in enumerate(zip(truth.gain_pitch, truth.gain_heave, strict=True)))
    np.testing.assert_allclose(acceleration(motion, FPS, mount, before).a_z, by_hand, rtol=1e-12, atol=1e-12)
    assert np.std(target - by_hand) > 0.05 * np.std(target)  # the term is not nothing on this drive
