"""bench_frame_step reads every k-th frame at fps / k: the motion's units must not change."""

import numpy as np
import pandas as pd


def test_every_kth_keeps_frames_0_k_2k(load_bench):
    bench = load_bench("bench_frame_step")
    assert list(bench.every_kth(iter(range(10)), 3)) == [0, 3, 6, 9]
    assert list(bench.every_kth(iter(range(4)), 1)) == [0, 1, 2, 3]


def test_speed_error_is_the_median_ratio_over_pairs_fast_enough_to_count(load_bench):
    bench = load_bench("bench_frame_step")
    truth = pd.DataFrame({"t": [0.0, 10.0], "speed": [0.0, 20.0]})  # 2 m/s per s
    t = np.array([0.2, 2.0, 4.0, 6.0, 8.0])  # true 0.4 (left out), 4, 8, 12, 16 m/s
    cam = np.array([9.0, 2.0, 8.0, 9.0, np.nan])  # ratios 0.5, 1.0, 0.75
    assert bench.speed_error(t, cam, truth) == np.float64(0.75 - 1.0)
    assert np.isnan(bench.speed_error(t[:1], cam[:1], truth))


def test_reading_every_second_frame_reads_the_same_speed(tiny_dataset, load_bench):
    """On a lossless simulated drive the camera's speed read from every 2nd frame (the step
    over two frames at half the rate) matches the one from every frame and the truth."""
    from pipeline.dataset import Dataset

    bench = load_bench("bench_frame_step")
    root, _ = tiny_dataset
    did = Dataset.open(root).ids()[0]
    one, two = (bench.measure_drive(str(root), did, k) for k in (1, 2))
    assert abs(one["speed_error"]) < 0.1 and abs(two["speed_error"]) < 0.1
    assert abs(two["speed_error"] - one["speed_error"]) < 0.05
    assert one["r"] > 0.5 and two["r"] > 0.5
