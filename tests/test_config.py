"""Bad configuration gets one clear line naming the field, exit status 2, nothing written."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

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
        ((), "[drive]\nspeed_mps = [-3.0, 10.0]\n", "drive.speed_mps[0]", "[5, 25]"),
        ((), "[drive]\nspeed_mps = [30.0, 40.0]\n", "drive.speed_mps[0]", "[5, 25]"),
        (("--drives", "0"), None, "--drives", "[1, 100000]"),
        (("--drives", "-2"), None, "--drives", "[1, 100000]"),
        ((), '[drive]\nvehicles = ["sedan", "tank"]\n', "drive.vehicles[1]", "compact, sedan, suv"),
        ((), "[drive]\ncolour = 3\n", "drive.colour", "duration_s, speed_mps, vehicles"),
        ((), "[wheather]\nfog = true\n", "wheather", "drive, camera"),
        ((), "[camera]\nfps = 7\n", "sim.physics_hz", "multiple of camera.fps"),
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


def test_the_documented_scenario_is_the_default():
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "configs" / "scenario.toml"
    assert load_generate_config(path) == GenerateConfig()
