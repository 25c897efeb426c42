"""bench_fidelity's still road: only a flat, defect-free dataset may stand for zero truth."""

from types import SimpleNamespace

import pandas as pd
import pytest

from pipeline.io import InputError

STILL_ROAD = {"smooth_scale": 0.0, "rough_fraction": 0.0, "defect_mix": {"bump": 0.0, "hump": 0.0, "pothole": 0.0}}


def dataset(road: dict) -> SimpleNamespace:
    return SimpleNamespace(info=SimpleNamespace(config={"road": road}))


def test_only_a_flat_road_without_defects_counts_as_still(load_bench):
    bench = load_bench("bench_fidelity")
    bench.check_still("runs/still/data", dataset(STILL_ROAD))
    for change in ({"smooth_scale": 1.0}, {"rough_fraction": 0.1}, {"defect_mix": {"bump": 0.2}}):
        with pytest.raises(InputError, match="--still .*not a flat road"):
            bench.check_still("runs/x/data", dataset({**STILL_ROAD, **change}))
    with pytest.raises(InputError, match="not a flat road"):
        bench.check_still("runs/x/data", dataset({}))  # made before smooth_scale existed


def test_still_summary_is_the_camera_floor_per_variant_and_slice(load_bench):
    bench = load_bench("bench_fidelity")
    df = pd.DataFrame({"dataset": "still", "variant": ["a"] * 4 + ["b"] * 4,
                       "nf_cam": [0.1, 0.2, 0.3, 1.0, 0.05, 0.1, 0.1, 0.4],
                       "nf_imu": [0.001] * 8, "surface": ["gravel", "gravel", "wet", "wet"] * 2,
                       "traffic": ["none"] * 8, "fps": ["30"] * 8})
    twin = df.assign(dataset="still_lossless", nf_cam=df.nf_cam / 10)
    both = bench.still_summary(pd.concat([df, twin]))
    assert both["still_lossless"]["a"]["nf_cam_median"] == pytest.approx(0.025), "each dataset apart"
    s = both["still"]
    assert s["a"]["nf_cam_median"] == pytest.approx(0.25) and s["b"]["nf_cam_median"] == pytest.approx(0.1)
    assert s["a"][f"share_le_{bench.STILL_TARGET}"] == 0.25 and s["b"][f"share_le_{bench.STILL_TARGET}"] == 0.75
    assert s["a"]["by"]["surface"]["wet"] == {"n": 2, "nf_cam_median": pytest.approx(0.65)}
    lost = bench.still_summary(df.assign(nf_cam=df.nf_cam.where(df.index != 0)))["still"]["a"]
    assert (lost["n"], lost["n_without"]) == (3, 1), "a drive without a floor is counted apart"
    assert lost[f"share_le_{bench.STILL_TARGET}"] == 0.0 and lost["nf_cam_median"] == pytest.approx(0.3)
