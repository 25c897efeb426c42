"""sim.raytrace's asphalt texture, and bench_renderer's ray-traced copy of a simulated drive."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from test_periodic_surface import MOUNT, K, _patch_shift

from features.motion import MotionConfig, RoadPlane
from pipeline import layout
from pipeline.dataset import Dataset
from sim.raytrace import asphalt_ground, prefilter_ladder, render


@pytest.mark.parametrize("p", [(0, 0, 0, 0, 0.04, 0), (0.003, 0, 0, 0, 0, 0)], ids=["forward", "pitch"])
def test_asphalt_moves_as_road_plane_flow_predicts(p):
    """On the asphalt texture too a patch's shift between two rendered frames is
    RoadPlane.flow at the patch: the renderer's motion is the estimator's model. (The
    pavers' test checks the heave as well; a heave's flow expands across a patch, and on
    asphalt's uneven gradients a translation fit weighs it unevenly, 0.13 px off the
    patch's plain mean at the sides.)"""
    ladder = prefilter_ladder(asphalt_ground(np.random.default_rng(4)), K, MOUNT)
    a = render(ladder, K, MOUNT, 0.0, 0.0, 0.0)
    b = render(ladder, K, MOUNT, p[4], p[0], p[3])
    for x, y in ((160, 150), (90, 165), (230, 160), (160, 180)):
        pts = np.stack(np.meshgrid(np.arange(x - 16, x + 16), np.arange(y - 16, y + 16)), -1).reshape(-1, 2)
        model = RoadPlane(pts, K, MOUNT).flow(np.array(p, dtype=float)).reshape(2, -1).mean(axis=1)
        assert np.abs(model).max() > 0.4, "a shift worth measuring"
        np.testing.assert_allclose(_patch_shift(a, b, x, y, half=16), model, atol=0.1)


def test_asphalt_is_textured_at_every_scale_the_flow_reads():
    """Grain of a few mm to patches of metres: a road the flow can match near and far, with
    no period inside the 8 m tile (its autocorrelation has no second peak along the road)."""
    g = asphalt_ground(np.random.default_rng(0))
    assert 15 < g.std() < 40 and 80 < g.mean() < 140
    fine = g - cv2.GaussianBlur(g, (0, 0), 2)  # texture under 2 cm
    assert fine.std() > 3
    row = g[g.shape[0] // 2] - g[g.shape[0] // 2].mean()
    ac = np.fft.irfft(np.abs(np.fft.rfft(row)) ** 2)
    assert ac[5:len(ac) // 2].max() < 0.6 * ac[0]


def test_the_raytraced_copy_follows_the_drives_body_motion(tiny_dataset, load_bench, tmp_path):
    """bench_renderer's copy of a simulated drive has its frames, and the estimator reads the
    drive's true pitch from it (r of the pitch increments above 0.9) and the camera's heave
    (the chassis's less lever x sin(pitch)) better than with the lever's sign flipped."""
    from features.extract import DEFAULT_METHOD, video_motion

    bench = load_bench("bench_renderer")
    data, _ = tiny_dataset
    ds = Dataset.open(data)
    did = ds.ids()[0]
    video = tmp_path / "copy.mp4"
    bench.raytraced_copy(str(data), did, "asphalt", str(video))
    truth = layout.TRUTH.read(ds.root, columns=["t", "pitch", "heave"], drive_id=did)
    cap = cv2.VideoCapture(str(video))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == len(truth)
    cap.release()
    k = dataclasses.replace(ds.intrinsics(did), k1=0.0, k2=0.0)
    mount = dataclasses.replace(ds.mount(did), roll_deg=0.0)
    motion, _, _ = video_motion(video, DEFAULT_METHOD, intrinsics=k, mount=mount, cfg=MotionConfig())
    r = np.corrcoef(motion.pitch.to_numpy(), np.diff(truth.pitch.to_numpy()))[0, 1]
    assert r > 0.9, r
    # and the camera's own heave: the chassis's less lever x sin(pitch) (a wrong sign or lever reads worse)
    camera = truth.heave.to_numpy() - mount.lever_m * np.sin(truth.pitch.to_numpy())
    r_heave = np.corrcoef(motion.heave_fit.to_numpy(), np.diff(camera))[0, 1]
    r_wrong = np.corrcoef(motion.heave_fit.to_numpy(), np.diff(truth.heave.to_numpy() + mount.lever_m *
                                                                  np.sin(truth.pitch.to_numpy())))[0, 1]
    assert r_heave > 0.8 and r_heave > r_wrong + 0.1, (r_heave, r_wrong)


def test_the_gate_table_reads_a_perfect_match_near_one_and_noise_near_zero(load_bench):
    """bench_renderer's gate table: under the true flow of a still or slow camera the
    statistic is a perfect match, on two independent noise frames none; it only falls as
    the step grows (the shipped statistic's limit the README describes), and not at all
    when taken at matched scale."""
    rows = load_bench("bench_renderer").gate_table(["asphalt"], ((320, 240),))
    by_step = {r["step_m"]: r["match_corr"] for r in rows if r["texture"] == "asphalt"}
    assert by_step[0.0] > 0.99 and by_step[0.3] > 0.95
    corr = [by_step[s] for s in sorted(by_step)]
    assert corr == sorted(corr, reverse=True)
    (noise,) = [r for r in rows if r["texture"] == "white noise"]
    assert abs(noise["match_corr"]) < 0.2 and abs(noise["matched_scale"]) < 0.2
    # At matched scale (the second frame warped back by the true homography) a true match stays one.
    assert min(r["matched_scale"] for r in rows if r["texture"] == "asphalt") > 0.99
