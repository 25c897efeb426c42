"""The command line: --version, help with examples and defaults, -q, and OSErrors as one line."""

import argparse
import errno
import os
import subprocess
import sys
import textwrap
from importlib import metadata

import pytest

import pipeline.validate
from pipeline.cli import HelpFormatter, build_parser, main


def exit_output(capsys, argv):
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 0
    return capsys.readouterr().out


def test_version_is_the_installed_one(capsys):
    assert exit_output(capsys, ["--version"]) == f"pipeline (roadvib) {metadata.version('roadvib')}\n"


def test_help_shows_examples_as_written(capsys):
    out = exit_output(capsys, ["--help"])
    assert "examples:" in out
    for verb in ("demo", "generate", "features", "train", "bundle", "score", "validate"):
        assert f"\n  pipeline {verb} " in out, verb
    # RawDescription: the example lines are not re-wrapped.
    assert "\n  pipeline score drive.mp4 --out scored          # with the bundled model" in out
    assert "example_config('scenario')" in out
    assert "-q, --quiet" in out and "no progress bars or tables; errors and warnings only" in out


def test_every_verb_parser_shows_defaults():
    parser = build_parser()
    verbs = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    assert set(verbs) == {"demo", "generate", "features", "train", "bundle", "score", "evaluate", "inspect",
                          "validate", "export"}
    assert all(p.formatter_class is HelpFormatter for p in verbs.values())


def test_verb_help_shows_defaults_once(capsys):
    out = exit_output(capsys, ["score", "--help"])
    assert "(default: False)" in out  # --force
    assert "default: None" not in out  # an option without a default says nothing
    out = exit_output(capsys, ["inspect", "--help"])
    assert out.count("default") == 1  # its help already names the default: not repeated


@pytest.fixture
def fake_validate(monkeypatch):
    """Replace `pipeline validate`'s run; returns the namespaces it was called with."""
    calls = []

    def run(args):
        calls.append(args)
        if getattr(run, "error", None):
            raise run.error
        return 0

    monkeypatch.setattr(pipeline.validate, "run", run)
    monkeypatch.setenv("TQDM_DISABLE", "")  # so that teardown removes what main() sets
    monkeypatch.delenv("TQDM_DISABLE")
    return run, calls


def test_quiet_is_stored_and_disables_tqdm(fake_validate, tmp_path):
    _, calls = fake_validate
    assert main(["validate", str(tmp_path)]) == 0
    assert calls[-1].quiet is False and "TQDM_DISABLE" not in os.environ
    assert main(["-q", "validate", str(tmp_path)]) == 0
    assert calls[-1].quiet is True and os.environ["TQDM_DISABLE"] == "1"
    assert main(["--quiet", "validate", str(tmp_path)]) == 0 and calls[-1].quiet is True


PROBE = textwrap.dedent("""
    import sys, types
    from pipeline import cli
    assert "tqdm" not in sys.modules, "the CLI must not import tqdm before it reads -q"
    probe = types.ModuleType("pipeline.probe")
    def run(args):
        from tqdm import tqdm
        print("bar disabled" if tqdm(total=1).disable else "bar enabled")
        return 0
    probe.add_parser = lambda sub: sub.add_parser("probe").set_defaults(run=run)
    sys.modules["pipeline.probe"] = probe
    cli.VERBS = (*cli.VERBS, "probe")
    code = cli.main(sys.argv[1:])
    print("torch loaded" if "torch" in sys.modules else "torch not loaded")
    sys.exit(code)
""")


@pytest.mark.parametrize(("argv", "bar"), [(["-q", "probe"], "bar disabled"), (["probe"], "bar enabled")])
def test_quiet_turns_off_a_real_progress_bar(argv, bar):
    env = {k: v for k, v in os.environ.items() if k != "TQDM_DISABLE"}
    done = subprocess.run([sys.executable, "-c", PROBE, *argv], capture_output=True, text=True, env=env,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines() == [bar, "torch not loaded"]


def test_version_loads_no_verb_module():
    code = "import sys; from pipeline.cli import main\ntry: main(['--version'])\nexcept SystemExit: pass\n" \
           "print(sorted(m for m in sys.modules if m in ('torch', 'mujoco', 'pipeline.train', 'pipeline.score')))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.stdout.splitlines() == ["pipeline (roadvib) " + metadata.version("roadvib"), "[]"], done.stderr


@pytest.mark.parametrize(("error", "line"), [
    (PermissionError(errno.EACCES, "Permission denied", "/data/out/info.json"),
     "error: /data/out/info.json: Permission denied"),
    (OSError(errno.ENOSPC, "No space left on device"), "error: No space left on device"),
    (OSError(errno.EXDEV, "Invalid cross-device link", "/a/x.tmp", None, "/b/x"),  # as os.replace raises
     "error: /a/x.tmp -> /b/x: Invalid cross-device link"),
])
def test_an_os_error_is_one_line_and_exit_2(fake_validate, capsys, tmp_path, error, line):
    run, _ = fake_validate
    run.error = error
    assert main(["validate", str(tmp_path)]) == 2
    captured = capsys.readouterr()
    assert captured.err == line + "\n" and captured.out == ""


def test_a_real_os_error_from_a_verb(monkeypatch, capsys, tmp_path):
    def run(args):
        args.data.write_text("x")  # the path is a folder
        return 0

    monkeypatch.setattr(pipeline.validate, "run", run)
    assert main(["validate", str(tmp_path)]) == 2
    assert capsys.readouterr().err == f"error: {tmp_path}: Is a directory\n"


@pytest.mark.parametrize("argv, what", [
    (["score", "v.mp4", "--out", "o", "--threshold", "abc"], "error: pipeline score: argument --threshold: invalid"),
    (["score", "v.mp4"], "error: pipeline score: the following arguments are required: --out"),
    (["nosuchverb"], "error: pipeline: argument VERB: invalid choice: 'nosuchverb'"),
])
def test_usage_errors_are_one_line(capsys, tmp_path, monkeypatch, argv, what):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as stop:
        main(argv)
    err = capsys.readouterr().err
    assert stop.value.code == 2 and err.count("\n") == 1 and err.startswith(what), err
    assert not (tmp_path / "o").exists()


def test_a_text_file_named_mp4_gives_one_line_not_ffmpeg_chatter(tmp_path):
    fake = tmp_path / "notes.mp4"
    fake.write_text("not a video\n")
    env = {k: v for k, v in os.environ.items() if k != "OPENCV_FFMPEG_LOGLEVEL"}
    run = subprocess.run([sys.executable, "-m", "pipeline", "score", str(fake), "--out", str(tmp_path / "o")],
                         capture_output=True, text=True, env=env, timeout=120)
    assert run.returncode == 2
    assert run.stderr == f"error: {fake}: not a video OpenCV can read\n"
