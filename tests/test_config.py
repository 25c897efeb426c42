"""Bad configuration gets one clear line naming the field, exit status 2, nothing written."""

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from models.train import TrainConfig
from pipeline.cli import main
from pipeline.config import ConfigError, GenerateConfig, from_dict, load_generate_config


def run_cli(tmp_path, capsys, *args, toml=None):
    out = tmp_path / "data"
    argv = ["generate", "--out", str(out), *args]
    if toml is not None:
        cfg = tmp_path / "scenario.toml"
        cfg.write_text(toml)
        argv += ["--config", str(cfg)]
    code = main(argv)
    err = capsys.readouterr().err.strip()
    return code, err, out


@pytest.mark.parametrize(
    "args, toml, field, allowed",
    [
        ((), "[drive]\nspeed_mps = [-3.0, 10.0]\n", "drive.speed_mps[0]", "[3, 35]"),
        ((), "[drive]\nspeed_mps = [30.0, 40.0]\n", "drive.speed_mps[1]", "[3, 35]"),
        (("--drives", "0"), None, "--drives", "[1, 100000]"),
        (("--drives", "-2"), None, "--drives", "[1, 100000]"),
        ((), '[drive]\nvehicles = ["sedan", "tank"]\n', "drive.vehicles[1]", "compact, sedan, suv"),
        ((), "[drive]\ncolour = 3\n", "drive.colour", "duration_s, speed_mps, vehicles"),
        ((), "[wheather]\nfog = true\n", "wheather", "drive, camera"),
        ((), "[variety]\nenabled = false\n[camera]\nfps = 7\n", "sim.physics_hz", "camera frame rate (7)"),
        ((), '[variety.camera]\nfps_weights = { "7" = 1.0 }\n', "variety.camera.fps_weights.7", "unknown key"),
        ((), "[camera]\nwidth = 'wide'\n", "camera.width", "expected an integer"),
        ((), "[drive\n", "--config", "not valid TOML"),
        (("--workers", "0"), None, "--workers", "[1, 256]"),
    ],
)
def test_bad_config_is_one_clear_line_and_writes_nothing(tmp_path, capsys, args, toml, field, allowed):
    code, err, out = run_cli(tmp_path, capsys, *args, toml=toml)
    assert code == 2
    assert err.startswith("error: ") and len(err.splitlines()) == 1
    assert field in err and allowed in err
    assert "Traceback" not in err
    assert not out.exists()


def test_a_valid_toml_overrides_only_its_fields(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("[drive]\nspeed_mps = [10, 12]\n[camera]\nwidth = 640\nheight = 480\n")
    cfg = load_generate_config(path)
    assert cfg.drive.speed_mps == (10.0, 12.0)
    assert (cfg.camera.width, cfg.camera.height, cfg.camera.fps) == (640, 480, 30)
    assert cfg.road == GenerateConfig().road


junk = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                 st.floats(allow_nan=True), st.text(max_size=5), st.lists(st.integers(), max_size=3))


@settings(max_examples=150, deadline=None)
@given(section=st.sampled_from(["drive", "camera", "sim", "road", "scene", "video", "split"]),
       key=st.sampled_from(["duration_s", "speed_mps", "vehicles", "width", "fps", "imu_hz",
                            "dx_m", "defect_mix", "fog", "codec", "test_fraction", "nonsense"]),
       value=junk)
def test_random_values_give_config_errors_never_other_exceptions(section, key, value):
    try:
        from_dict(GenerateConfig, {section: {key: value}}).check()
    except ConfigError as exc:
        assert str(exc).split(":")[0].startswith((section, f"{section}.{key}", "sim.physics_hz"))


def toml_value(v):
    """A TOML literal for the scalar/list values the strategies below make."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if v != v else ("inf" if v > 0 else "-inf") if abs(v) == float("inf") else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return str(v)


toml_junk = st.one_of(st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True), st.text(max_size=5),
                      st.lists(st.integers(-5, 5), max_size=3), st.lists(st.floats(allow_nan=True), max_size=3))
STAGE_FIELDS = {
    "features": {"motion": ["grid_step_px", "s_min", "s_max", "huber_px", "irls_passes", "margin_px", "bogus"],
                 "windows": ["length_s", "hop_s", "trace_len", "band_hz", "min_valid", "bogus"]},
    "train": {"train": ["epochs", "batch_size", "lr", "weight_decay", "patience", "width", "dropout", "seed",
                        "ensemble", "bogus"], "motion": ["s_min"]},
}


@settings(max_examples=60, deadline=None)
@given(verb=st.sampled_from(["generate", "features", "train"]), data=st.data())
def test_random_toml_files_give_one_error_line_through_every_verb(tmp_path_factory, verb, data):
    tmp = tmp_path_factory.mktemp("cfg")
    sections = STAGE_FIELDS.get(verb, {"drive": ["duration_s", "speed_mps", "vehicles"],
                                       "camera": ["width", "height", "fps", "fovy_deg"],
                                       "video": ["codec"], "split": ["val_fraction", "test_fraction"]})
    section = data.draw(st.sampled_from(sorted(sections)))
    key = data.draw(st.sampled_from(sections[section]))
    text = f"[{section}]\n{key} = {toml_value(data.draw(toml_junk))}\n"
    (tmp / "c.toml").write_text(text)
    busy = tmp / "not-a-dataset"  # every verb must stop here, config valid or not
    busy.mkdir()
    (busy / "precious.txt").write_text("keep")
    argv = {"generate": ["generate", "--out", str(busy)], "features": ["features", "--data", str(busy)],
            "train": ["train", "--data", str(busy), "--out", str(tmp / "model")]}[verb]
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main([*argv, "--config", str(tmp / "c.toml")])
    assert code == 2, text
    lines = err.getvalue().strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), (text, err.getvalue())
    assert sorted(p.name for p in busy.iterdir()) == ["precious.txt"] and not (tmp / "model").exists()
    # An invalid value is refused by name; a valid one gets as far as the missing dataset.
    from pipeline.features import load_features_config
    from pipeline.train import load_train_config

    loader = {"generate": load_generate_config, "features": load_features_config, "train": load_train_config}[verb]
    try:
        loader(tmp / "c.toml")
    except ConfigError as exc:
        assert lines[0] == f"error: {exc}", (text, lines[0])
        assert str(exc).startswith((section, "--config", "sim.physics_hz")), (text, str(exc))
    else:
        assert "dataset" in lines[0], (text, lines[0])


@settings(max_examples=40, deadline=None)
@given(blob=st.binary(max_size=64))
def test_random_bytes_as_a_config_file_are_refused_cleanly(tmp_path_factory, blob):
    from pipeline.features import load_features_config
    from pipeline.train import load_train_config

    path = tmp_path_factory.mktemp("blob") / "c.toml"
    path.write_bytes(blob)
    for load, default in ((load_generate_config, load_generate_config(None)),
                          (load_features_config, load_features_config(None)), (load_train_config, TrainConfig())):
        try:
            cfg = load(path)
        except ConfigError as exc:
            msg = str(exc)
            # One line that names the file (not TOML, unreadable) or the field it refuses.
            assert "\n" not in msg and (msg.startswith(f"--config: {path}") or ": unknown " in msg
                                          or ": expected" in msg), msg
        else:  # the bytes parsed as TOML and set nothing: only whitespace or comments do
            assert cfg == default, blob


def test_cross_field_feature_settings_are_checked():
    from pipeline.features import features_config

    with pytest.raises(ConfigError, match="motion.s_min: 0.3 must be below motion.s_max"):
        features_config({"motion": {"s_min": 0.3, "s_max": 0.2}})
    with pytest.raises(ConfigError, match="windows.band_hz"):
        features_config({"windows": {"band_hz": [4.0, 4.0]}})
    with pytest.raises(ConfigError, match="motion: expected a table"):
        features_config({"motion": 3})


def test_a_field_hashed_only_when_set_leaves_older_datasets_their_identity():
    """road.smooth_scale came after datasets were made: at its default the config hashes as
    it did without the field (so those datasets resume), and set it changes the hash."""
    import hashlib

    from pipeline.config import config_hash, to_dict

    plain = to_dict(GenerateConfig())
    del plain["road"]["smooth_scale"]
    before = hashlib.sha256(json.dumps(plain, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]
    assert config_hash(GenerateConfig()) == before
    flat = from_dict(GenerateConfig, {"road": {"smooth_scale": 0.0}})
    assert config_hash(flat) != before
