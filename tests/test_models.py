"""The per-step net on sequences whose answer is known; chunked prediction; checkpoints."""

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
import torch

from models import checkpoint
from models.data import StepNormaliser, encode_labels, step_targets
from models.network import Ensemble, StepNet
from models.train import TrainConfig, class_weights, predict_steps
from models.train import train as train_net

CLASSES = ("smooth", "rough", "bump", "pothole")
CHANNELS = ("a_z", "speed", "noise")
LOGS = ("noise",)
BUMP = np.array([0.5, 1.0, 0.5])  # a_z per cm of severity, scaled by GAIN
POTHOLE = np.array([-0.6, -1.0, 0.0, 1.0, 0.6])
GAIN = 0.6  # m/s² per cm
SEVERITY_CM = (3.0, 10.0)


def sequence(seed, duration_s=60.0, dt=0.05, n_defects=6):
    """Noise (sd 0.3) with one rough stretch (sd 1.0, IRI 6 m/km against 1.5), and defects: a bump is
    a short positive impulse, a pothole a negative-then-positive doublet, both of amplitude ∝ severity.
    ``speed`` and ``noise`` (a log channel) carry no extra answer; 2 % of a_z is missing."""
    rng = np.random.default_rng(seed)
    n = int(round(duration_s / dt))
    y, iri, sev = np.zeros(n, dtype=np.int64), np.full(n, 1.5), np.full(n, np.nan)
    a = rng.normal(0, 0.3, n)
    start = int(rng.integers(0, n // 2))
    rough = slice(start, start + int(rng.integers(n // 8, n // 4)))
    y[rough], iri[rough] = 1, 6.0
    a[rough] = rng.normal(0, 1.0, len(a[rough]))
    free = np.ones(n, bool)
    for _ in range(n_defects):
        cls = int(rng.integers(2, 4))
        shape = BUMP if cls == 2 else POTHOLE
        i = int(rng.integers(5, n - 10))
        while not free[i - 4:i + 10].all():
            i = int(rng.integers(5, n - 10))
        cm = float(rng.uniform(*SEVERITY_CM))
        span = slice(i, i + len(shape))
        a[span] += GAIN * cm * shape
        y[span], sev[span], iri[span] = cls, cm, np.nan
        free[i - 4:i + 10] = False
    a[rng.random(n) < 0.02] = np.nan
    return pd.DataFrame({"t": np.arange(n) * dt, "a_z": a, "speed": rng.uniform(8, 20) + rng.normal(0, 0.1, n),
                         "noise": np.abs(a) + 0.01, "y": y, "severity_cm": sev, "iri_m_km": iri})


def train(train_seqs, val_seqs, cfg, **kw):
    return train_net(train_seqs, val_seqs, CHANNELS, LOGS, CLASSES, cfg, **kw)


SMALL = {"width": 16, "dilations": (1, 2, 4, 8)}
LEARN = TrainConfig(epochs=30, patience=100, draws_per_epoch=6, lr=5e-3, ensemble=1, seed=1, **SMALL)
QUICK = TrainConfig(epochs=2, ensemble=2, seed=4, **SMALL)


@pytest.fixture(scope="module")
def quick():
    return train([sequence(s, 20.0) for s in range(4)], [sequence(50, 20.0)], QUICK)


def recovers_the_answer(predict, seqs) -> tuple[bool, dict]:
    """Per-step recall and precision of every class, and the median severity error (cm) at
    defect steps, against thresholds an untrained net cannot pass."""
    preds = [predict(d) for d in seqs]
    truth = np.concatenate([d.y for d in seqs])
    called = np.concatenate([p.probs.argmax(axis=1) for p in preds])
    stats = {}
    for k, c in enumerate(CLASSES):
        tp = np.sum((called == k) & (truth == k))
        stats[c] = (tp / max(1, np.sum(truth == k)), tp / max(1, np.sum(called == k)))
    sev_true = np.concatenate([d.severity_cm for d in seqs])
    sev = np.concatenate([p.severity_cm for p in preds])
    at = np.isfinite(sev_true)
    stats["severity_mae_cm"] = float(np.median(np.abs(sev[at] - sev_true[at])))
    ok = (all(r > 0.6 and p > 0.6 for r, p in (stats["bump"], stats["pothole"]))
          and stats["rough"][0] > 0.85 and stats["rough"][1] > 0.8 and stats["smooth"][1] > 0.95
          and stats["severity_mae_cm"] < 0.3 * (SEVERITY_CM[1] - SEVERITY_CM[0]))
    return ok, stats


def test_per_step_classes_and_severity_are_learned():
    tr = train([sequence(s) for s in range(12)], [sequence(100 + s) for s in range(3)], LEARN)
    test = [sequence(200 + s) for s in range(4)]
    ok, stats = recovers_the_answer(tr.predict, test)
    assert ok, stats
    iri_true = np.concatenate([d.iri_m_km for d in test])
    iri = np.concatenate([tr.predict(d).iri_m_km for d in test])
    at = np.isfinite(iri_true)
    assert np.median(np.abs(iri[at] / iri_true[at] - 1)) < 0.2
    # Class weights counter the imbalance: the rare defect classes weigh most.
    w = dict(zip(CLASSES, tr.class_weights, strict=True))
    assert w["bump"] > w["rough"] > w["smooth"] and w["pothole"] > w["rough"]

    torch.manual_seed(0)
    untrained = Ensemble([StepNet(len(CHANNELS), len(CLASSES), **SMALL)])
    ok, stats = recovers_the_answer(lambda d: predict_steps(untrained, tr.normaliser, d), test)
    assert not ok, stats


def test_class_weights_are_inverse_frequency_to_a_power():
    y = torch.tensor([0] * 90 + [1] * 9 + [2] * 1 + [-1] * 50)
    w = class_weights(y, 4, 0.5)
    assert w[3] == 0  # no pothole steps
    np.testing.assert_allclose((w[2] / w[0]).item(), np.sqrt(90), rtol=1e-5)
    np.testing.assert_allclose((w[:3] * torch.tensor([0.9, 0.09, 0.01])).sum().item(), 1.0, rtol=1e-5)
    assert torch.equal(class_weights(y, 4, 0.0)[:3], torch.ones(3))


def test_any_length_and_chunked_prediction_equal_one_pass():
    torch.manual_seed(2)
    model = Ensemble([StepNet(3, 4, 8, (1, 3, 9), 5), StepNet(3, 4, 8, (1, 3, 9), 5)])
    assert model.radius == 2 * 13
    df = sequence(3, duration_s=250.0)  # 5000 steps
    norm = StepNormaliser.fit([df], CHANNELS, LOGS)
    whole = predict_steps(model, norm, df, chunk=10**6)
    assert whole.probs.shape == (5000, 4) and whole.severity_cm.shape == whole.iri_m_km.shape == (5000,)
    np.testing.assert_allclose(whole.probs.sum(axis=1), 1.0, rtol=1e-5)
    assert (whole.severity_cm >= 0).all()
    for chunk in (997, 64, 7):  # down to chunks shorter than the receptive radius
        part = predict_steps(model, norm, df, chunk=chunk)
        for a, b in ((part.probs, whole.probs), (part.severity_cm, whole.severity_cm),
                     (part.iri_m_km, whole.iri_m_km)):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    for n in (0, 1, 2, 31):
        out = predict_steps(model, norm, df.iloc[:n])
        assert out.probs.shape == (n, 4)
        np.testing.assert_allclose(out.probs, predict_steps(model, norm, df.iloc[:n], chunk=3).probs, atol=1e-5)


def test_a_padded_batch_gives_each_sequence_its_own_output():
    torch.manual_seed(0)
    net = StepNet(3, 4, 8, (1, 2, 4)).eval()
    a, b = torch.randn(1, 3, 40), torch.randn(1, 3, 25)
    x = torch.zeros(2, 3, 40)
    x[0], x[1, :, :25] = a[0], b[0]
    mask = torch.zeros(2, 40, dtype=torch.bool)
    mask[0], mask[1, :25] = True, True
    with torch.no_grad():
        batched, alone = net(x, mask), net(b)
    for got, want in zip(batched, alone, strict=True):
        torch.testing.assert_close(got[1:2, ..., :25], want, rtol=1e-5, atol=1e-6)


def test_small_and_sized_by_its_arguments():
    assert sum(p.numel() for p in StepNet(8).parameters()) < 200_000
    assert sum(p.numel() for p in StepNet(8, width=64).parameters()) < 200_000
    with pytest.raises(ValueError, match="odd"):
        StepNet(3, kernel=4)


def test_training_is_seeded(quick):
    again = train([sequence(s, 20.0) for s in range(4)], [sequence(50, 20.0)], QUICK)
    other = train([sequence(s, 20.0) for s in range(4)], [sequence(50, 20.0)], replace(QUICK, seed=9))
    test = sequence(60, 20.0)
    a, b, c = quick.predict(test), again.predict(test), other.predict(test)
    np.testing.assert_array_equal(a.probs, b.probs)
    np.testing.assert_array_equal(a.severity_cm, b.severity_cm)
    assert not np.array_equal(a.probs, c.probs)
    assert [h["member"] for h in quick.history] == [0, 0, 1, 1]


def test_val_score_picks_the_kept_epoch_and_early_stopping_reports_progress():
    probe, seen, ticks = sequence(70, 10.0), [], []

    def score(predict):
        seen.append(predict(probe).probs)
        return -abs(len(seen) - 1 - 2)  # best at epoch 2

    cfg = TrainConfig(epochs=20, patience=3, ensemble=1, **SMALL)
    tr = train([sequence(s, 20.0) for s in range(3)], [], cfg, progress=ticks.append, val_score=score)
    assert tr.best_epoch == 2 and len(tr.history) == 6 == len(seen)
    assert sum(ticks) == 20 and ticks[-1] == 14
    assert [h["val_score"] for h in tr.history] == [-2, -1, 0, -1, -2, -3]
    # The kept weights are epoch 2's (the ensemble's log-mean-softmax round trip costs ~1e-7).
    np.testing.assert_allclose(tr.predict(probe).probs, seen[2], rtol=1e-5, atol=1e-6)
    assert not np.allclose(seen[2], seen[5], rtol=1e-5, atol=1e-6)


def test_without_val_score_the_lowest_val_loss_is_kept():
    cfg = TrainConfig(epochs=6, patience=100, ensemble=1, **SMALL)
    tr = train([sequence(s, 20.0) for s in range(3)], [sequence(9, 20.0)], cfg)
    losses = [h["val_loss"] for h in tr.history]
    assert tr.best_epoch == int(np.argmin(losses)) and len(set(losses)) == 6


def save(path, tr, card=None):
    path.write_bytes(checkpoint.to_bytes(tr.model, tr.normaliser, CLASSES, tr.config, card or {"method": "dis"}))


def test_checkpoint_round_trip_gives_identical_predictions(tmp_path, quick):
    path = tmp_path / "model.pt"
    save(path, quick)
    payload = torch.load(path, weights_only=True)
    assert payload["classes"] == list(CLASSES) and payload["checkpoint_version"] == 3
    assert payload["net"] == {"n_inputs": 3, "width": 16, "dilations": [1, 2, 4, 8], "kernel": 3}
    model, norm, meta = checkpoint.load(path)
    test = sequence(61, 30.0)
    got, want = predict_steps(model, norm, test), quick.predict(test)
    for a, b in ((got.probs, want.probs), (got.severity_cm, want.severity_cm), (got.iri_m_km, want.iri_m_km)):
        np.testing.assert_array_equal(a, b)
    assert meta["card"]["method"] == "dis" and meta["train_config"]["width"] == 16
    assert isinstance(norm, StepNormaliser) and norm.to_dict() == quick.normaliser.to_dict()
    single = tmp_path / "single.pt"
    single.write_bytes(checkpoint.to_bytes(quick.model.members[0], norm, CLASSES, QUICK, {}))
    assert isinstance(checkpoint.load(single)[0], StepNet)


def test_garbage_and_damaged_checkpoints_are_one_line_errors(tmp_path, quick):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(checkpoint.CheckpointError, match="not a roadvib checkpoint") as err:
        checkpoint.load(bad)
    assert "\n" not in str(err.value) and "weights_only" not in str(err.value)
    with pytest.raises(checkpoint.CheckpointError, match="no such"):
        checkpoint.load(tmp_path / "none.pt")
    with pytest.raises(checkpoint.CheckpointError, match="a folder"):
        checkpoint.load(tmp_path)
    path = tmp_path / "model.pt"
    save(path, quick)
    payload = torch.load(path, weights_only=True)
    for damage in ("missing key", "wrong shape", "missing tensor", "short normaliser", "old version"):
        p = dict(payload, state_dict=dict(payload["state_dict"]), normaliser=dict(payload["normaliser"]))
        if damage == "missing key":
            del p["net"]
        elif damage == "wrong shape":
            p["state_dict"][next(iter(p["state_dict"]))] = torch.zeros(3, 3)
        elif damage == "missing tensor":
            del p["state_dict"][next(iter(p["state_dict"]))]
        elif damage == "short normaliser":
            p["normaliser"]["mean"] = p["normaliser"]["mean"][:1]
        else:
            p["checkpoint_version"] = 2
        torch.save(p, tmp_path / "damaged.pt")
        with pytest.raises(checkpoint.CheckpointError, match="retrain") as err:
            checkpoint.load(tmp_path / "damaged.pt")
        assert "\n" not in str(err.value), damage
        if damage == "old version":
            assert "version 2" in str(err.value)


def test_normaliser_compresses_logs_standardises_and_zeroes_missing():
    df = pd.DataFrame({"t": np.arange(6) * 0.1, "a": [1.0, 2.0, 3.0, np.nan, 5.0, 6.0],
                       "e": [1.0, 10.0, 100.0, 1000.0, 1.0, 10.0]})
    norm = StepNormaliser.fit([df], ["a", "e"], ["e"])
    assert norm.mean[0] == pytest.approx(3.4) and norm.dt_s == pytest.approx(0.1)
    assert norm.mean[1] == pytest.approx(np.mean(np.log(df.e + 1e-6)))
    x = norm.transform(df)
    assert x.shape == (2, 6) and x.dtype == torch.float32
    assert x[0, 3] == 0  # missing -> the mean
    # Standardised, then squashed by asinh: sinh undoes the squash to mean 0, sd 1.
    z = torch.sinh(x)
    assert z[0].sum().item() == pytest.approx(0.0, abs=1e-5) and z[1].std(unbiased=False).item() == pytest.approx(1.0)
    far = norm.transform(df.assign(a=[1.0, 2.0, 3.0, 3.4 + 100 * norm.std[0], 5.0, 6.0]))
    assert far[0, 3].item() == pytest.approx(np.arcsinh(100.0), rel=1e-5)  # a 100-sd outlier reads 5.3
    assert StepNormaliser(**norm.to_dict()) == norm
    with pytest.raises(ValueError, match="time step is 0.2 s"):
        norm.transform(df.assign(t=df.t * 2))
    with pytest.raises(ValueError, match="not among"):
        StepNormaliser.fit([df], ["a"], ["e"])


def test_a_failed_fits_huge_value_does_not_set_the_scale():
    rng = np.random.default_rng(3)
    a = rng.normal(0.2, 1.5, 5000)
    wild = a.copy()
    wild[[100, 2000]] = [1.3e12, -4e13]  # a diverged fit's rates
    t = np.arange(a.size) * 0.05
    clean = StepNormaliser.fit([pd.DataFrame({"t": t, "a": a})], ["a"], [])
    norm = StepNormaliser.fit([pd.DataFrame({"t": t, "a": wild})], ["a"], [])
    assert norm.mean[0] == pytest.approx(clean.mean[0], abs=0.01)
    assert norm.std[0] == pytest.approx(clean.std[0], rel=0.01)
    assert clean.std[0] == pytest.approx(1.5, rel=0.05)
    # A constant channel with a rare departure keeps its statistics (no spread to judge by).
    flag = np.ones(a.size)
    flag[:50] = 0.0
    kept = StepNormaliser.fit([pd.DataFrame({"t": t, "u": flag})], ["u"], [])
    assert kept.mean[0] == pytest.approx(0.99)


def test_a_missing_input_column_is_an_error_not_dropped(quick):
    df = sequence(5, 10.0).drop(columns=["speed"])
    with pytest.raises(ValueError, match="speed"):
        StepNormaliser.fit([df], CHANNELS, LOGS)
    with pytest.raises(ValueError, match="speed"):
        quick.predict(df)
    with pytest.raises(ValueError, match="severity_cm"):
        train([sequence(5, 10.0).drop(columns=["severity_cm"])], [], QUICK)


def test_labels_and_targets():
    np.testing.assert_array_equal(encode_labels(["bump", None, "smooth", np.nan], CLASSES), [2, -1, 0, -1])
    with pytest.raises(ValueError, match="hump"):
        encode_labels(["hump"], CLASSES)
    df = pd.DataFrame({"y": [0, -1, 3], "severity_cm": [np.nan, np.nan, 4.0], "iri_m_km": [2.0, 0.0, np.nan]})
    y, sev, log_iri = step_targets(df, 4)
    assert y.tolist() == [0, -1, 3] and sev[2] == 4.0 and np.isnan(sev[0].item())
    assert log_iri[0].item() == pytest.approx(np.log(2.0)) and np.isnan(log_iri[2].item())
    with pytest.raises(ValueError, match="class indices"):
        step_targets(df.assign(y=[0, 4, 1]), 4)
