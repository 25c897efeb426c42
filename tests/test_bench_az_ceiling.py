"""bench_az_ceiling: the wheelbase relation recovers a heave the pitch implies, and the heave
composition reads known weights back."""

import numpy as np

from features.signal import bandpass


def band_limited(rng, n, fps, lo=0.6, hi=4.0):
    return bandpass(rng.standard_normal(n), fps, lo, hi)


def test_the_wheelbase_relation_recovers_the_heave_of_a_body_whose_rear_repeats_its_front(load_bench):
    bench = load_bench("bench_az_ceiling")
    rng = np.random.default_rng(3)
    fps, speed, wheelbase, cg_to_front = 30.0, 20.0, 2.7, 1.2
    n = 900  # 30 s
    t = np.arange(n) / fps
    front = 0.01 * band_limited(rng, n, fps)  # m: body height over the front axle, 0.6-4 Hz
    rear = np.interp(t - wheelbase / speed, t, front, left=0.0)  # the same road, wheelbase / speed later
    pitch = -(front - rear) / wheelbase  # rad, nose down > 0: the front lower
    heave = front + cg_to_front * pitch  # the centre of mass, cg_to_front behind the front axle
    got = bench.wheelbase_heave(pitch, fps, speed, wheelbase, cg_to_front)
    inner = slice(90, n - 90)  # away from the ends the filters need
    wrong = bench.wheelbase_heave(pitch, fps, 2 * speed, wheelbase, cg_to_front)  # the delay is what carries it
    want, got, wrong = (bandpass(x, fps, 0.8, 3.5)[inner] for x in (heave, got, wrong))
    assert np.corrcoef(want, got)[0, 1] > 0.98
    assert abs(np.std(got) / np.std(want) - 1) < 0.1
    assert np.corrcoef(want, wrong)[0, 1] < 0.9 or abs(np.std(wrong) / np.std(want) - 1) > 0.3


def test_the_heave_composition_reads_back_known_weights(load_bench):
    bench = load_bench("bench_az_ceiling")
    rng = np.random.default_rng(4)
    fps, n = 25.0, 500
    heave, lever_pitch = band_limited(rng, n, fps), band_limited(rng, n, fps)
    camera = 0.3 * heave + 0.8 * lever_pitch + 0.05 * band_limited(rng, n, fps)
    w_heave, w_pitch, explained = bench.heave_composition(camera, heave, lever_pitch, fps)
    assert abs(w_heave - 0.3) < 0.05 and abs(w_pitch - 0.8) < 0.05 and explained > 0.95
