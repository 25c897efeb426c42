"""`pipeline export` and `score --runtime onnx`: the exported net gives torch's outputs, the
shipped export is the bundled checkpoint's, scoring with it imports no torch, and bad
inputs are one line each."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")
pytest.importorskip("onnxscript")

import torch  # noqa: E402
from conftest import PRESETS  # noqa: E402

from models import checkpoint, onnx_runtime  # noqa: E402
from models.network import StepNet  # noqa: E402
from models.train import TrainConfig, predict_steps  # noqa: E402
from pipeline import layout, scoring  # noqa: E402
from pipeline.cli import main  # noqa: E402
from pipeline.io import atomic_write_bytes, file_sha256  # noqa: E402

BUNDLED = layout.BUNDLED_MODEL_DIR
EXTRA_LINE = "needs the [onnx] extra: pip install 'roadvib[onnx]'"
# One 6 s drive at 160x120 with a bump or pothole every 2.5-3 s.
DRIVE = """
[drive]
duration_s = 6.0
speed_mps = [10.0, 10.0]
vehicles = ["sedan"]
[camera]
width = 160
height = 120
[road]
rough_fraction = 0.0
defect_mix = { bump = 0.5, hump = 0.0, pothole = 0.5 }
[sim]
defect_gap_s = [2.5, 3.0]
""" + PRESETS


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    root = tmp_path_factory.mktemp("onnx_drive")
    (root / "drive.toml").write_text(DRIVE)
    assert main(["-q", "generate", "--out", str(root / "data"), "--drives", "1", "--seed", "1",
                 "--config", str(root / "drive.toml"), "--workers", "1"]) == 0
    return root / "data" / "drives" / "drive_00000" / "video.mp4"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A model folder holding a small untrained StepNet with the bundled model's card and
    normaliser, exported to model.onnx beside it (a fast export) with --force over an old file."""
    folder = tmp_path_factory.mktemp("tiny_model")
    _, norm, payload = checkpoint.load(layout.MODEL.at(BUNDLED))
    torch.manual_seed(0)
    net = StepNet(len(norm.channels), len(payload["classes"]), width=8, dilations=(1, 4, 16), kernel=3)
    atomic_write_bytes(layout.MODEL.at(folder), checkpoint.to_bytes(net, norm, tuple(payload["classes"]),
                                                                    TrainConfig(), payload["card"]))
    layout.ONNX_MODEL.at(folder).write_bytes(b"an older export")
    assert main(["-q", "export", "--model", str(folder), "--out", str(layout.ONNX_MODEL.at(folder)), "--force"]) == 0
    return folder


@pytest.fixture(scope="module")
def torch_scored(video, tmp_path_factory):
    """(result folder, the step table the net saw) of scoring ``video`` with the bundled torch model."""
    seen = []
    original = scoring.LoadedModel.predict

    def spy(self, steps):
        seen.append(steps.copy())
        return original(self, steps)

    out = tmp_path_factory.mktemp("scored") / "torch"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(scoring.LoadedModel, "predict", spy)
        res = scoring.score_video(video, None, out, progress=False)
    assert not res["complete"] and len(seen) == 1
    return out, seen[0]


def test_export_writes_the_net_and_its_card_beside_it(tiny):
    import onnx

    path, card_path = layout.ONNX_MODEL.at(tiny), layout.ONNX_CARD.at(tiny)
    assert card_path == layout.onnx_card_path(path)
    meta = json.loads(card_path.read_text())
    _, norm, payload = checkpoint.load(layout.MODEL.at(tiny))
    assert meta["schema"] == onnx_runtime.CARD_SCHEMA == "onnx_card/1"
    assert meta["card"] == payload["card"] and meta["normaliser"] == norm.to_dict()
    assert meta["classes"] == list(layout.CLASSES) and meta["radius"] == 1 + 4 + 16
    assert meta["checkpoint_sha256"] == file_sha256(layout.MODEL.at(tiny))
    assert meta["onnx_sha256"] == file_sha256(path)
    proto = onnx.load(str(path))
    assert meta["opset"] == next(o.version for o in proto.opset_import if o.domain in ("", "ai.onnx")) >= 17
    assert sorted(p.name for p in tiny.iterdir()) == ["model.card.json", "model.onnx", "model.pt"]  # no temporaries


def test_the_exported_net_gives_torchs_outputs_on_a_scored_videos_steps(tiny, torch_scored):
    _, steps = torch_scored
    assert len(steps) > 100 and steps.usable.mean() > 0.5
    for folder in (tiny, BUNDLED):  # a fresh export, and the one the package ships
        net, norm, _ = checkpoint.load(layout.MODEL.at(folder))
        ort_net, _ = onnx_runtime.load(layout.ONNX_MODEL.at(folder), layout.ONNX_CARD.at(folder))
        want = predict_steps(net, norm, steps)
        for got in (ort_net.predict(steps), ort_net.predict(steps, chunk=37)):  # whole, and in halo'd chunks
            np.testing.assert_allclose(got.probs, want.probs, atol=1e-4, rtol=0)
            np.testing.assert_allclose(got.severity_cm, want.severity_cm, atol=1e-4, rtol=0)
            np.testing.assert_allclose(got.iri_m_km, want.iri_m_km, atol=1e-4, rtol=1e-4)
        assert want.probs.shape == (len(steps), 4)
    # The drive's defects are there in the outputs both runtimes agree on (not a flat, untrained answer).
    assert want.probs[:, 2:].sum(axis=1).max() > 0.5 > want.probs[:, 2:].sum(axis=1).min()


def test_the_numpy_normaliser_is_the_torch_ones():
    _, norm, _ = checkpoint.load(layout.MODEL.at(BUNDLED))
    rng = np.random.default_rng(1)
    df = pd.DataFrame({c: rng.normal(0, 3, 400) for c in norm.channels})
    df.iloc[::7, 0], df.iloc[::11, 1], df.iloc[5, 2] = np.nan, np.inf, -np.inf
    df.insert(0, "t", np.arange(400) / 20.0)
    mine = onnx_runtime.ArrayNormaliser(**norm.to_dict())
    np.testing.assert_allclose(mine.transform(df), norm.transform(df).numpy(), atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="trained on 0.05 s"):
        mine.transform(df.assign(t=np.arange(400) / 30.0))


def test_the_shipped_export_is_the_bundled_checkpoints():
    meta = json.loads(layout.ONNX_CARD.at(BUNDLED).read_text())
    assert meta["checkpoint_sha256"] == file_sha256(layout.MODEL.at(BUNDLED)), \
        "pipeline/bundled/model.onnx is stale: pipeline export --model pipeline/bundled " \
        "--out pipeline/bundled/model.onnx --force"
    model = scoring.load_model(None, "onnx")
    assert model.runtime == "onnx" and model.path == layout.ONNX_MODEL.at(BUNDLED)
    assert model.card == scoring.load_model(None).card


def test_score_runtime_onnx_gives_torchs_events_without_importing_torch(video, torch_scored, tmp_path):
    torch_out, _ = torch_scored
    out = tmp_path / "onnx"
    code = ("import sys; from pipeline.cli import main; rc = main(['-q', 'score', sys.argv[1], '--out', sys.argv[2], "
            "'--runtime', 'onnx']); print('torch' in sys.modules); sys.exit(rc)")
    proc = subprocess.run([sys.executable, "-c", code, str(video), str(out)], capture_output=True, text=True,
                          env={**os.environ, "MUJOCO_GL": "egl"}, cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "False", "score --runtime onnx imported torch"
    want, got = pd.read_csv(layout.SCORE_EVENTS.at(torch_out)), pd.read_csv(layout.SCORE_EVENTS.at(out))
    assert len(want) >= 1 and set(want.label) <= {"bump", "pothole"}, want  # the drive's defects are found
    pd.testing.assert_frame_equal(got.drop(columns=["severity_cm"]), want.drop(columns=["severity_cm"]))
    np.testing.assert_allclose(got.severity_cm, want.severity_cm, atol=2e-3)  # rounded to 3 decimals
    a, b = layout.SCORE_STEPS.read(torch_out), layout.SCORE_STEPS.read(out)
    assert (a.label == b.label).all()
    for c in [f"p_{c}" for c in layout.CLASSES] + ["severity_cm", "confidence"]:
        np.testing.assert_allclose(b[c], a[c], atol=1e-4, rtol=0, equal_nan=True)
    # The identity holds the runtime: onnx results are not mixed into torch's folder.
    assert main(["-q", "score", str(video), "--out", str(torch_out), "--runtime", "onnx"]) == 2
    assert main(["-q", "score", str(video), "--out", str(out), "--runtime", "onnx"]) == 0  # complete already


def error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: "), err
    return err.strip()


def test_export_without_the_extra_is_one_line(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "onnxscript", None)  # as if not installed: its import fails
    assert main(["export", "--out", str(tmp_path / "m.onnx")]) == 2
    assert error_line(capsys) == f"error: pipeline export: {EXTRA_LINE}"
    assert not list(tmp_path.iterdir())


def test_score_onnx_without_onnxruntime_is_one_line(monkeypatch, video, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "onnxruntime", None)
    assert main(["score", str(video), "--out", str(tmp_path / "o"), "--runtime", "onnx"]) == 2
    assert error_line(capsys) == f"error: score --runtime onnx: {EXTRA_LINE}"


def test_an_existing_out_or_card_is_refused_without_force(tiny, tmp_path, capsys):
    out = tmp_path / "m.onnx"
    out.write_bytes(b"mine")
    assert main(["export", "--model", str(tiny), "--out", str(out)]) == 2
    assert "m.onnx exists; pass --force" in error_line(capsys) and out.read_bytes() == b"mine"
    out.unlink()
    layout.onnx_card_path(out).write_text("{}")
    assert main(["export", "--model", str(tiny), "--out", str(out)]) == 2
    assert "m.card.json exists; pass --force" in error_line(capsys) and not out.exists()
    # (--force replacing an existing export: the `tiny` fixture.)


@pytest.mark.parametrize("model, out, message", [
    ("missing", "m.onnx", "no such model folder or checkpoint file"),
    ("junk.pt", "m.onnx", "not a roadvib checkpoint"),
    ("imu", "m.onnx", "a model of imu features cannot score a video"),
    (None, "m.pt", "name the file NAME.onnx"),
])
def test_bad_export_inputs_are_one_line(tmp_path, capsys, model, out, message):
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    args = {"missing": [str(tmp_path / "missing")], "junk.pt": [str(tmp_path / "junk.pt")],
            "imu": [str(layout.IMU_MODEL.at(BUNDLED))], None: []}[model]
    assert main(["export", *(["--model", *args] if args else []), "--out", str(tmp_path / out)]) == 2
    assert message in error_line(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["junk.pt"]


def test_bad_onnx_models_for_score_are_one_line(tiny, video, tmp_path, capsys):
    def score(model):
        return main(["score", str(video), "--out", str(tmp_path / "o"), "--runtime", "onnx", "--model", str(model)])

    empty = tmp_path / "empty"
    empty.mkdir()
    assert score(empty) == 2 and "no such ONNX model" in error_line(capsys)
    alone = tmp_path / "alone.onnx"
    shutil.copy(layout.ONNX_MODEL.at(tiny), alone)
    assert score(alone) == 2 and "no card beside it (alone.card.json)" in error_line(capsys)
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    shutil.copy(layout.ONNX_MODEL.at(BUNDLED), layout.ONNX_MODEL.at(mixed))
    shutil.copy(layout.ONNX_CARD.at(tiny), layout.ONNX_CARD.at(mixed))
    assert score(mixed) == 2 and "belongs to another ONNX file" in error_line(capsys)
    stale = tmp_path / "stale"
    shutil.copytree(tiny, stale)
    shutil.copy(layout.MODEL.at(BUNDLED), layout.MODEL.at(stale))  # retrained after the export
    assert score(stale) == 2 and "stale" in error_line(capsys)
    assert not (tmp_path / "o").exists()
