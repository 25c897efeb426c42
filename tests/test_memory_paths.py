"""What keeps `pipeline score` flat in memory on long videos, checked by behaviour
(the peak itself is measured by bench/bench_memory.py, not here)."""

import subprocess
import sys

import numpy as np
import pandas as pd

from features.windows import CHUNK_WINDOWS, WindowConfig, signal_windows


def loaded_after_help(verb):
    code = ("import sys\nfrom pipeline.cli import main\n"
            f"try:\n    main(['{verb}', '--help'])\nexcept SystemExit:\n    pass\n"
            "print('torch' in sys.modules, 'mujoco' in sys.modules, 'scipy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    return dict(zip(("torch", "mujoco", "scipy"), (v == "True" for v in out[-3:]), strict=True))


def test_a_verb_imports_only_its_own_stack():
    assert loaded_after_help("generate")["torch"] is False
    # scipy (~60 MB resident) serves only the IMU side; the camera path is numpy.
    # torch loads only when a torch model is (score --runtime onnx never loads it).
    assert loaded_after_help("score") == {"torch": False, "mujoco": False, "scipy": False}


def test_chunked_window_features_equal_one_pass():
    fs = 30.0
    t = np.arange(int(fs * 200)) / fs
    x = np.sin(2 * np.pi * 1.3 * t) + 0.1 * np.random.default_rng(0).normal(size=t.size)
    x[1000:1100] = np.nan  # an empty window row inside a chunk
    cfg = WindowConfig()
    starts = np.arange(0, 198, 0.5)
    assert len(starts) > 1.5 * CHUNK_WINDOWS
    out = signal_windows(t, x, fs, starts, cfg, rates={"pitch_rate": x})
    assert list(out.index) == list(range(len(starts)))
    one = pd.concat([signal_windows(t, x, fs, starts[i:i + 1], cfg, rates={"pitch_rate": x}).set_axis([i])
                     for i in (0, CHUNK_WINDOWS - 1, CHUNK_WINDOWS, len(starts) - 1)])
    pd.testing.assert_frame_equal(out.loc[one.index, one.columns], one)
    assert out.loc[[int(1000 / fs / 0.5)]].isna().all(axis=None)


def test_a_long_trace_is_drawn_as_its_min_max_band():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pipeline.report import _dense_line

    x = np.arange(18000) / 30.0
    y = np.random.default_rng(1).normal(size=x.size)
    fig, ax = plt.subplots()
    _dense_line(ax, x, y, color="k")
    (line,) = ax.lines
    band = line.get_ydata()
    assert len(band) == 2 * 1500 and band.max() == y.max() and band.min() == y.min()
    plt.close(fig)
    fig, ax = plt.subplots()
    _dense_line(ax, x[:500], y[:500], color="k")  # short: the line itself
    assert len(ax.lines) == 1 and len(ax.lines[0].get_xdata()) == 500
    plt.close(fig)
