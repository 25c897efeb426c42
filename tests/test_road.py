"""Road synthesis against the ISO 8608 definition and the IRI's Golden Car."""

import numpy as np
import pytest
from scipy import signal

from sim.road import (
    GOLDEN_CAR,
    IRI_SPEED_MPS,
    ISO8608_GD_N0,
    ISO8608_N0,
    RoadConfig,
    defect_profile,
    generate_road,
    iri,
    iso8608_profile,
)

DX = 0.02


def class_iri(cls: str, seed: int, length_m: float = 400.0) -> float:
    z = iso8608_profile(int(length_m / DX), DX, ISO8608_GD_N0[cls], np.random.default_rng(seed))
    return iri(z, DX)


def test_profile_psd_follows_iso8608():
    rng = np.random.default_rng(0)
    gd0 = ISO8608_GD_N0["C"]
    z = iso8608_profile(int(2000 / DX), DX, gd0, rng)
    n, psd = signal.welch(z, fs=1 / DX, nperseg=int(200 / DX))
    for n_check in (0.05, 0.1, 0.5, 1.0, 2.0):
        i = np.argmin(np.abs(n - n_check))
        expected = gd0 * (n[i] / ISO8608_N0) ** -2
        assert psd[i] == pytest.approx(expected, rel=0.35), n_check
    # Outside the ISO band the profile has no power.
    assert psd[np.argmin(np.abs(n - 4.0))] < 1e-3 * gd0 * (4.0 / ISO8608_N0) ** -2


def test_iri_of_flat_and_sloped_road_is_zero():
    x = np.arange(0, 200, DX)
    assert iri(np.zeros_like(x), DX) == pytest.approx(0.0, abs=1e-9)
    assert iri(0.03 * x + 1.0, DX) == pytest.approx(0.0, abs=1e-6)


def golden_car_rate_gain(wavelength_m: float) -> float:
    """|zs' - zu'| per metre of sinusoidal profile amplitude, from the Golden Car ODE
    solved in the frequency domain (independent of the discrete filter)."""
    k1, k2, c, mu = (GOLDEN_CAR[k] for k in ("k1", "k2", "c", "mu"))
    w = 2 * np.pi * IRI_SPEED_MPS / wavelength_m
    s = 1j * w
    # zs (s^2 + c s + k2) = (c s + k2) zu ; zu (mu s^2 + c s + k1 + k2) - (c s + k2) zs = k1 y
    a = (c * s + k2) / (s**2 + c * s + k2)
    zu = k1 / (mu * s**2 + c * s + k1 + k2 - (c * s + k2) * a)
    zs = a * zu
    return abs(s * (zs - zu))


@pytest.mark.parametrize("wavelength", [1.5, 3.0, 8.0, 20.0])
def test_iri_of_a_sinusoid_matches_the_golden_car_response(wavelength):
    amp = 0.005
    x = np.arange(0, 400, DX)
    z = amp * np.sin(2 * np.pi * x / wavelength)
    # The 250 mm moving average scales a sinusoid by sinc(base / wavelength).
    smooth = np.sinc(0.25 / wavelength)
    expected = 2 / np.pi * golden_car_rate_gain(wavelength) * amp * smooth / IRI_SPEED_MPS * 1000
    assert iri(z, DX, lead_in_m=60) == pytest.approx(expected, rel=0.03)


def test_iri_orders_iso_classes_in_published_ranges():
    a = np.mean([class_iri("A", s) for s in range(4)])
    d = np.mean([class_iri("D", s) for s in range(4)])
    # World Bank scale: new and good paved roads 1-3.5 m/km; class D (poor) sits with
    # damaged pavements and rough unpaved roads, 8-25 m/km.
    assert 1.0 < a < 3.5
    assert 8.0 < d < 25.0
    # IRI is linear in profile amplitude, and amplitude goes with sqrt(Gd(n0)).
    assert d / a == pytest.approx(np.sqrt(ISO8608_GD_N0["D"] / ISO8608_GD_N0["A"]), rel=0.15)


@pytest.mark.parametrize("kind", ["sinusoidal", "circular", "parabolic", "hump"])
def test_bump_shapes_have_their_height_and_extent(kind):
    x = np.linspace(-1, 6, 7001)
    length = 4.0 if kind == "hump" else 0.6
    z = defect_profile(kind, x, length, 0.08)
    assert z.max() == pytest.approx(0.08, rel=1e-3)
    assert z.min() == pytest.approx(0.0, abs=1e-9)
    assert x[z > 1e-6].min() >= 0 and x[z > 1e-6].max() <= length


def test_pothole_is_a_depression_with_a_flat_bottom():
    x = np.linspace(-1, 2, 3001)
    z = defect_profile("pothole", x, 1.0, 0.05)
    assert z.min() == pytest.approx(-0.05)
    assert np.mean(np.isclose(z, -0.05)) > 0.25
    assert z.max() == 0.0


def test_road_is_deterministic_labeled_and_calm_in_its_lead_in():
    cfg = RoadConfig()
    a = generate_road(cfg, 800, np.random.default_rng(5), lead_in_m=40)
    b = generate_road(cfg, 800, np.random.default_rng(5), lead_in_m=40)
    np.testing.assert_array_equal(a.z, b.z)
    assert a.z.shape == (2, a.x.size)
    assert not np.array_equal(a.z[0], a.z[1]), "tracks must have independent profiles"
    ev = a.events
    assert set(ev.label) <= {"bump", "pothole", "rough"}
    assert (ev.x_start >= 40).all() and (ev.x_end > ev.x_start).all()
    bumps = ev[ev.label == "bump"]
    humps = bumps[bumps.kind == "hump"]
    short = bumps[bumps.kind != "hump"]
    assert ((humps.x_end - humps.x_start).between(3.7, 4.3)).all()
    assert ((short.x_end - short.x_start).between(0.3, 0.9)).all()
    assert (bumps.amplitude_m.between(0.05, 0.10)).all()
    potholes = ev[ev.label == "pothole"]
    assert (potholes.amplitude_m.between(0.03, 0.10)).all()
    assert set(potholes.tracks) <= {"left", "right", "both"}
    seg = a.segments
    assert seg.x_start.iloc[0] == 0 and seg.x_end.iloc[-1] == pytest.approx(800)
    np.testing.assert_allclose(seg.x_start.iloc[1:].to_numpy(), seg.x_end.iloc[:-1].to_numpy())
    assert set(seg[seg.label == "smooth"].iso_class) == {"A"}
    assert set(seg[seg.label == "rough"].iso_class) <= {"B", "C", "D", "E"}
    # Rough classes are rougher: the ISO profile's IRI grows with the class.
    by_class = seg.groupby("iso_class").iri_profile.mean()
    assert list(by_class.sort_index()) == sorted(by_class)


def test_every_road_sample_is_defined_and_bounded():
    """The sample grid may overrun the road length; no sample is left unset."""
    for seed, length in ((1, 105.818), (2, 333.333), (3, 99.99)):
        road = generate_road(RoadConfig(), length, np.random.default_rng(seed), lead_in_m=20)
        assert np.isfinite(road.z).all()
        assert np.abs(road.z).max() < 0.5  # class E plus a 10 cm defect stays within decimetres
        again = generate_road(RoadConfig(), length, np.random.default_rng(seed), lead_in_m=20)
        np.testing.assert_array_equal(road.z, again.z)


def test_smooth_scale_scales_only_the_smooth_road_and_zero_draws_it_flat():
    """The same draws at smooth_scale 1, 0.5 and 0: the smooth road's heights scale with it
    (clear of the blends), the rough segments' do not, and at 0 with no rough segments the
    road is flat and its IRI is zero."""
    no_defects = {"bump": 0.0, "hump": 0.0, "pothole": 0.0}
    roads = {s: generate_road(RoadConfig(rough_fraction=0.5, defect_mix=no_defects, smooth_scale=s), 900,
                              np.random.default_rng(8)) for s in (1.0, 0.5, 0.0)}
    x, seg = roads[1.0].x, roads[1.0].segments
    blend = RoadConfig().blend_m

    def inside(label):
        keep = np.zeros(x.size, bool)
        for s in seg[seg.label == label].itertuples():
            keep |= (x > s.x_start + blend) & (x < s.x_end - blend)
        return keep

    smooth, rough = inside("smooth"), inside("rough")
    assert smooth.sum() > 5000 and rough.sum() > 5000
    np.testing.assert_allclose(roads[0.5].z[:, smooth], 0.5 * roads[1.0].z[:, smooth], atol=1e-15)
    assert np.abs(roads[0.0].z[:, smooth]).max() == 0.0 < np.abs(roads[1.0].z[:, smooth]).max()
    np.testing.assert_array_equal(roads[0.0].z[:, rough], roads[1.0].z[:, rough])
    flat = generate_road(RoadConfig(rough_fraction=0.0, defect_mix=no_defects, smooth_scale=0.0), 300,
                         np.random.default_rng(8))
    assert np.abs(flat.z).max() == 0.0 and (flat.segments.iri == 0).all() and flat.events.empty
