"""The issue's contracts, through the real CLI: every dataset fault, damaged model file and
unusable result folder is refused with one ``error:`` line naming its file, before anything
is written; a killed or a second concurrent run never leaves a mix; featureless video is
scored ``unknown``, never guessed; ``validate`` counts frames without decoding.

Runs pass ``-q`` (no progress bars), so stderr holds nothing but what the user must read;
it is captured at the file-descriptor level (``capfd``), FFmpeg's own lines included.
"""

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from test_score import moving_texture

from pipeline import layout
from pipeline.cli import main
from pipeline.io import write_parquet
from pipeline.outputs import LOCK, RECORD

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO), "MUJOCO_GL": "egl"}
TRAIN_TOML = "[train]\nepochs = 2\nensemble = 1\n"
SCORE_FILES = sorted(Path(a.path).name for a in layout.SCORE_FILES)
MODEL_FILES = sorted(Path(a.path).name for a in layout.MODEL_FILES)


@pytest.fixture(scope="module", autouse=True)
def _restore_tqdm_env():
    """``-q`` sets TQDM_DISABLE in this process; put it back for the other test modules."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("TQDM_DISABLE", "1")
        yield


# --- fixtures -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def featured(featured_tiny):
    return featured_tiny


@pytest.fixture
def data(featured_data):
    return featured_data


@pytest.fixture(scope="module")
def train_toml(tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "train.toml"
    path.write_text(TRAIN_TOML)
    return path


@pytest.fixture(scope="module")
def model(featured, train_toml, tmp_path_factory):
    out = tmp_path_factory.mktemp("model") / "model"
    assert main(["-q", "train", "--data", str(featured), "--out", str(out), "--config", str(train_toml)]) == 0
    return out


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """3 s of a textured road sliding in the frame: a video score accepts."""
    path = tmp_path_factory.mktemp("clip") / "clip.mp4"
    write_mp4v(path, moving_texture(90))
    return path


# --- helpers ------------------------------------------------------------------------------------

def write_mp4v(path, frames, size=(160, 120), fps=30.0):
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    assert w.isOpened()
    for f in frames:
        w.write(f)
    w.release()


def snapshot(folder):
    """Every path under ``folder``: files with (mtime ns, size), folders with None."""
    return {str(p.relative_to(folder)): (p.stat().st_mtime_ns, p.stat().st_size) if p.is_file() else None
            for p in sorted(Path(folder).rglob("*"))}


def listing(folder):
    return sorted(p.name for p in Path(folder).iterdir())


def refused(capfd, argv, *needles):
    """Run the CLI: exit 2 and stderr exactly one ``error: `` line holding every needle."""
    rc = main(["-q", *map(str, argv)])
    out, err = capfd.readouterr()
    assert rc == 2, f"exit {rc}\nstdout: {out}\nstderr: {err}"
    assert "Traceback" not in err, err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for n in needles:
        assert n in lines[0], err
    return lines[0]


def wait_for(cond, timeout_s, step_s=0.01):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(step_s)
    return cond()


def video(root, i):
    return layout.drive_dir(root, layout.drive_id(i)) / "video.mp4"


def rgb_frames(path):
    import av

    with av.open(str(path)) as c:
        return [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]


def reencode(path, frames, codec="h264"):
    """Write ``frames`` (RGB) over the video at ``path`` as the generator does."""
    from sim.video import VideoWriter

    tmp = path.with_name("reencoded.mp4")
    with VideoWriter(tmp, 30, 160, 120, codec) as w:
        for f in frames:
            w.write(f)
    os.replace(tmp, path)


def swap_videos(root, a=0, b=1):
    va, vb = video(root, a), video(root, b)
    tmp = va.with_name("swap.mp4")
    os.replace(va, tmp)
    os.replace(vb, va)
    os.replace(tmp, vb)


def edit_table(path, artifact, edit):
    """Rewrite a Parquet table through ``edit``, keeping its schema string."""
    write_parquet(edit(pd.read_parquet(path)), path, artifact.schema)


def edit_manifest(root, edit):
    edit_table(layout.DRIVES.at(root), layout.DRIVES, edit)


def edit_events(root, i, edit):
    edit_table(layout.EVENTS.at(root, drive_id=layout.drive_id(i)), layout.EVENTS, edit)


def edit_info(root, **changes):
    path = layout.INFO.at(root)
    info = json.loads(path.read_text())
    info.update(changes)
    path.write_text(json.dumps(info, indent=2))


# --- dataset content: features refuses with one line, validate lists it and exits 1 --------------

V0, V1 = "drives/drive_00000/video.mp4", "drives/drive_00001/video.mp4"
EV0 = "drives/drive_00000/events.parquet"
MANIFEST = "meta/drives.parquet"
DIFFERS = "its content differs from the one recorded at generate"

DATASET_FAULTS = {
    # case: (damage, needles of the features error line, needles validate must print)
    "video shorter": (lambda r: reencode(video(r, 1), rgb_frames(video(r, 1))[:100]),
                      [f"{V1}: 100 frames, the manifest says 180"], [f"{V1}: 100 frames, the manifest says 180"]),
    "video longer": (lambda r: reencode(video(r, 1), (f := rgb_frames(video(r, 1))) + f[-30:]),
                     [f"{V1}: 210 frames, the manifest says 180"], [f"{V1}: 210 frames, the manifest says 180"]),
    "unknown event label": (lambda r: edit_events(r, 0, lambda e: e.assign(label="crater")),
                            [f"{EV0}: unknown event label(s) crater"], [f"{EV0}: unknown event label(s) crater"]),
    "manifest fps wrong": (lambda r: edit_manifest(r, lambda d: d.assign(fps=d.fps.where(d.index != 0, 25.0))),
                           [f"{V0}: 30 Hz, the manifest says 25 Hz"], [f"{V0}: 30 Hz, the manifest says 25 Hz"]),
    "videos swapped": (swap_videos, [f"{V0}: {DIFFERS}"], [f"{V0}: {DIFFERS}", f"{V1}: {DIFFERS}"]),
    "split banana": (lambda r: edit_manifest(r, lambda d: d.assign(split=["train", "banana", "test"])),
                     [f"{MANIFEST}: unknown split(s) banana"], [f"{MANIFEST}: unknown split(s) banana"]),
    "manifest row duplicated": (lambda r: edit_manifest(r, lambda d: d.iloc[[0, 0, 2]].reset_index(drop=True)),
                                [f"{MANIFEST}: drive drive_00000 is listed twice"],
                                [f"{MANIFEST}: drive drive_00000 is listed twice"]),
    "manifest row appended": (lambda r: edit_manifest(r, lambda d: pd.concat([d, d.iloc[[0]]], ignore_index=True)),
                              [f"{MANIFEST}: lists 4 drives, meta/info.json says 3"],
                              [f"{MANIFEST}: lists 4 drives, meta/info.json says 3"]),
    "info.json binary": (lambda r: layout.INFO.at(r).write_bytes(np.random.default_rng(0).bytes(2048)),
                         ["meta/info.json: not JSON text"], ["meta/info.json: not JSON text"]),
    "info field a string": (lambda r: edit_info(r, imu_hz="200"),
                            ["meta/info.json: imu_hz: expected an integer, got '200'"],
                            ["meta/info.json: imu_hz: expected an integer, got '200'"]),
    "events without label": (lambda r: edit_events(r, 0, lambda e: e.drop(columns="label")),
                             [f"{EV0}: no column 'label'"], [f"{EV0}: no column 'label'"]),
    "NaN camera height": (lambda r: edit_manifest(r, lambda d: d.assign(cam_height_m=d.cam_height_m.where(
        d.index != 1))), [f"{MANIFEST}: column 'cam_height_m' row 1 is nan"],
        [f"{MANIFEST}: column 'cam_height_m' row 1 is nan"]),
    "video re-encoded": (lambda r: reencode(video(r, 0), rgb_frames(video(r, 0)), codec="mp4v"),
                         [f"{V0}: {DIFFERS}"], [f"{V0}: {DIFFERS}"]),
}


@pytest.mark.parametrize("case", list(DATASET_FAULTS))
def test_a_dataset_fault_is_refused_by_features_and_listed_by_validate(data, capfd, case):
    damage, features_needles, validate_needles = DATASET_FAULTS[case]
    damage(data)
    before = snapshot(data)
    refused(capfd, ["features", "--data", data], *features_needles)
    assert snapshot(data) == before  # no motion, windows or fidelity rewritten, nothing new

    assert main(["-q", "validate", str(data)]) == 1
    out, err = capfd.readouterr()
    assert "Traceback" not in err and "error:" not in err, err
    lines = out.splitlines()
    assert lines[-1].startswith(f"{data}: ") and lines[-1].endswith("problem(s)"), out
    for n in validate_needles:
        assert any(n in line and line.startswith(str(data)) for line in lines[:-1]), (n, out)
    assert snapshot(data) == before


def test_validate_counts_frames_from_packets_without_decoding(featured, capfd, monkeypatch):
    def no_decoding(*args, **kwargs):
        raise AssertionError("validate decoded a video")

    monkeypatch.setattr(cv2, "VideoCapture", no_decoding)
    before = snapshot(featured)
    assert main(["validate", str(featured)]) == 0  # not -q: it says what it found
    out, err = capfd.readouterr()
    assert out.strip() == f"{featured}: valid, 3 drives", out + err
    assert snapshot(featured) == before


# --- model files ----------------------------------------------------------------------------------

def edit_checkpoint(edit):
    def damage(path):
        import torch

        payload = torch.load(path, weights_only=True)
        edit(payload)
        torch.save(payload, path)
    return damage


def _grow_first_tensor(payload):
    import torch

    sd = payload["state_dict"]
    name = next(iter(sd))
    sd[name] = torch.zeros(sd[name].shape[0] + 1, *sd[name].shape[1:])


def _set_grid_step(payload):
    payload["card"]["motion"]["grid_step_px"] = -3


MODEL_FAULTS = {
    "random bytes": (lambda p: p.write_bytes(np.random.default_rng(1).bytes(4096)), "not a roadvib checkpoint"),
    "no normaliser": (edit_checkpoint(lambda p: p.pop("normaliser")), "damaged checkpoint"),
    "wrong tensor shape": (edit_checkpoint(_grow_first_tensor), "damaged checkpoint"),
    "card out of range": (edit_checkpoint(_set_grid_step), "invalid model card: motion.grid_step_px: -3"),
    "no card": (edit_checkpoint(lambda p: p.pop("card")), "no model card"),
}


@pytest.mark.parametrize("case", list(MODEL_FAULTS))
def test_a_damaged_model_file_is_one_line_and_nothing_is_scored(model, clip, tmp_path, capfd, case):
    damage, needle = MODEL_FAULTS[case]
    bad = tmp_path / "model"
    shutil.copytree(model, bad)
    damage(bad / "model.pt")
    before = snapshot(bad)
    out = tmp_path / "out"
    line = refused(capfd, ["score", clip, "--model", bad, "--out", out], f"{bad / 'model.pt'}: {needle}")
    assert "weights_only" not in line and "pickle" not in line.lower()
    assert not out.exists() and snapshot(bad) == before


def test_train_method_must_be_a_method_name_not_a_path(featured, train_toml, tmp_path, capfd):
    out = tmp_path / "model"
    before = snapshot(featured)
    with pytest.raises(SystemExit) as exc:
        main(["-q", "train", "--data", str(featured), "--out", str(out), "--method", "../../other/features/dis",
              "--config", str(train_toml)])
    assert exc.value.code == 2
    err = capfd.readouterr().err
    assert "argument --method: invalid choice: '../../other/features/dis'" in err and "Traceback" not in err
    assert not out.exists() and snapshot(featured) == before


# --- result folders -------------------------------------------------------------------------------

def test_score_into_a_file_is_refused_before_any_work(model, tmp_path, capfd, monkeypatch):
    long = tmp_path / "long.mp4"
    write_mp4v(long, moving_texture(300))
    real = cv2.VideoCapture
    reads = []

    class CountingCapture:  # OpenCV's capture, counting the frames decoded
        def __init__(self, *args, **kwargs):
            self._cap = real(*args, **kwargs)

        def read(self, *args):
            reads.append(1)
            return self._cap.read(*args)

        def __getattr__(self, name):
            return getattr(self._cap, name)

    monkeypatch.setattr(cv2, "VideoCapture", CountingCapture)
    f = tmp_path / "results"
    f.write_text("mine")
    stamp = f.stat().st_mtime_ns
    t0 = time.perf_counter()
    refused(capfd, ["score", long, "--model", model, "--out", f], f"--out {f}: exists and is not a folder")
    assert time.perf_counter() - t0 < 5.0
    assert len(reads) < 10  # a probe at most: the video was not streamed
    assert f.read_text() == "mine" and f.stat().st_mtime_ns == stamp and listing(tmp_path) == ["long.mp4", "results"]


def test_generate_into_a_file_is_refused(tmp_path, capfd):
    f = tmp_path / "data"
    f.write_text("mine")
    stamp = f.stat().st_mtime_ns
    refused(capfd, ["generate", "--out", f, "--drives", "1"], f"--out {f}: exists and is not a folder")
    assert f.read_text() == "mine" and f.stat().st_mtime_ns == stamp and listing(tmp_path) == ["data"]


def test_score_into_an_unwritable_folder_is_refused(model, clip, unwritable_dir, capfd):
    for out in (unwritable_dir, unwritable_dir / "new" / "deeper"):
        line = refused(capfd, ["score", clip, "--model", model, "--out", out], f"--out {out}: cannot write here (")
        assert line.endswith(("(Operation not permitted)", "(Permission denied)")), line
    assert listing(unwritable_dir) == []


def _unshare_works():
    return shutil.which("unshare") is not None and subprocess.run(
        ["unshare", "-m", "true"], capture_output=True).returncode == 0


FULL_DISK = """
    import contextlib, io, json, os, subprocess, sys, traceback
    from pipeline.cli import main

    def score(clip, model, out):
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                rc = main(["-q", "score", clip, "--model", model, "--out", out])
            except BaseException:  # a traceback is a finding: report it, do not stop
                rc = None
                traceback.print_exc()
        return {"rc": rc, "err": err.getvalue(),
                "out": sorted(os.listdir(out)) if os.path.isdir(out) else None}

    clip, model, *mounts = sys.argv[1:]
    res = []
    for m in mounts:
        out = os.path.join(m, "out")
        full = score(clip, model, out)
        # Room again (many inodes): the same command must now finish, without --force.
        subprocess.run(["mount", "-o", "remount,nr_inodes=1000", m], check=True)
        res.append({"full": full, "rerun": score(clip, model, out)})
    print(json.dumps(res))
"""


@pytest.mark.skipif(not _unshare_works(), reason="needs unshare -m (root)")
def test_score_onto_a_full_disk_is_one_line_and_leaves_no_partial_files(model, clip, tmp_path):
    """A 1 MB tmpfs (below the free-space floor), through ``python -m pipeline``; then
    tmpfs of room enough but a handful of inodes, so the disk fills (ENOSPC) at each step
    of the run in turn: locking, staging, committing, recording the set. Each failure is
    one line; the folder holds nothing of the set, or (failed after the commit log) the
    whole new set that the rerun finishes. Once there is room, the rerun completes."""
    small = tmp_path / "small"
    small.mkdir()
    inode_limits = range(3, 12)
    mounts = [tmp_path / f"inodes{n}" for n in inode_limits]
    script = tmp_path / "full.py"
    script.write_text(textwrap.dedent(FULL_DISK))
    sh = ["set -e", f"mount -t tmpfs -o size=1m tmpfs {small}"]
    sh += [f"mkdir {m}\nmount -t tmpfs -o size=100m,nr_inodes={n} tmpfs {m}"
           for m, n in zip(mounts, inode_limits, strict=True)]
    sh += ["set +e", f"{sys.executable} -m pipeline -q score {clip} --model {model} --out {small / 'out'} "
                     f"2>{tmp_path / 'err'}",
           f"echo $? > {tmp_path / 'rc'}", f"ls -A {small} > {tmp_path / 'ls'}",
           f"exec {sys.executable} {script} {clip} {model} {' '.join(map(str, mounts))}"]
    (tmp_path / "full.sh").write_text("\n".join(sh) + "\n")
    proc = subprocess.run(["unshare", "-m", "sh", str(tmp_path / "full.sh")], env=ENV, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "rc").read_text().strip() == "2"
    assert (tmp_path / "err").read_text() == (f"error: --out {small / 'out'}: only 1.0 MB free on its filesystem, "
                                              "50.0 MB needed\n")
    assert (tmp_path / "ls").read_text() == ""  # not even the out folder
    results = json.loads(proc.stdout)
    complete = sorted([RECORD, *SCORE_FILES])
    assert any(r["full"]["rc"] == 2 for r in results) and any(r["full"]["rc"] == 0 for r in results), results
    for n, r in zip(inode_limits, results, strict=True):
        full, rerun = r["full"], r["rerun"]
        assert rerun["rc"] == 0 and rerun["out"] == complete, (n, r)
        if full["rc"] == 0:
            assert full["out"] == complete, (n, r)
            continue
        assert full["rc"] == 2, (n, r)
        lines = full["err"].splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"error: {mounts[n - inode_limits[0]] / 'out'}: ") \
            and "(No space left on device)" in lines[0], (n, r)
        if lines[0].endswith("nothing was changed"):  # no result, staging, lock or log; at most an empty folder
            assert full["out"] in (None, []), (n, r)
        else:  # the commit was logged: the whole new set is in place, its bookkeeping left to the rerun
            assert lines[0].endswith("the next run in this folder finishes the commit"), (n, r)
            assert set(SCORE_FILES) <= set(full["out"]), (n, r)


def test_a_killed_train_is_finished_by_a_plain_rerun(featured, train_toml, tmp_path, capfd):
    out = tmp_path / "model"
    argv = ["train", "--data", str(featured), "--out", str(out), "--config", str(train_toml)]
    proc = subprocess.Popen([sys.executable, "-m", "pipeline", "-q", *argv], env=ENV,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        staged = wait_for(lambda: proc.poll() is not None or any(out.glob(".roadvib-set~*/model.pt")), 120)
        assert staged and proc.poll() is None, f"train ended (exit {proc.poll()}) before model.pt was staged: " \
                                               f"{proc.stderr.read() if proc.poll() is not None else ''}"
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=10) == -signal.SIGKILL
    finally:
        with contextlib.suppress(ProcessLookupError):
            proc.kill()
        proc.wait(timeout=10)
    assert not any((out / n).exists() for n in MODEL_FILES)  # killed before the commit: no result
    assert main(["-q", *argv]) == 0  # no --force
    capfd.readouterr()
    assert listing(out) == sorted([RECORD, *MODEL_FILES])  # the dead run's staging is gone too
    assert json.loads((out / "metrics.json").read_text())["method"] == "dis"


def test_a_second_score_into_the_same_folder_is_refused_while_the_first_runs(model, clip, tmp_path, capfd):
    long = tmp_path / "long.mp4"
    write_mp4v(long, moving_texture(450))
    out = tmp_path / "out"
    first = subprocess.Popen([sys.executable, "-m", "pipeline", "-q", "score", str(long), "--model", str(model),
                              "--out", str(out)], env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        def holds_lock():
            try:
                return (out / LOCK).read_text().strip() == str(first.pid)
            except OSError:
                return first.poll() is not None
        assert wait_for(holds_lock, 60) and first.poll() is None, first.communicate()
        refused(capfd, ["score", clip, "--model", model, "--out", out],
                f"{out}: another roadvib run (pid {first.pid}) is writing here")
        stdout, stderr = first.communicate(timeout=120)
    finally:
        with contextlib.suppress(ProcessLookupError):
            first.kill()
    assert first.returncode == 0, stderr
    assert listing(out) == sorted([RECORD, *SCORE_FILES])
    assert len(pd.read_parquet(out / "acceleration.parquet")) == 449  # the first run's video, whole


# --- featureless video ----------------------------------------------------------------------------

def black(n):
    for _ in range(n):
        yield np.zeros((120, 160, 3), np.uint8)


CAMERA_GUESS = "camera not fully described: assumed"


def white_noise(n, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)


@pytest.mark.parametrize("frames", [black, white_noise], ids=["black", "white noise"])
def test_featureless_video_is_unknown_with_a_warning(model, tmp_path, capfd, frames):
    path = tmp_path / "in.mp4"
    write_mp4v(path, frames(90))
    out = tmp_path / "out"
    assert main(["-q", "score", str(path), "--model", str(model), "--out", str(out)]) == 0
    err = capfd.readouterr().err
    lines = [ln for ln in err.splitlines() if CAMERA_GUESS not in ln]  # no camera was described
    assert len(lines) == 1 and lines[0].startswith(f"warning: {path}: "), err
    assert "carry no usable optical flow" in lines[0]
    w = pd.read_parquet(out / "steps.parquet")
    assert len(w) > 0 and (w.label == "unknown").all() and not w.usable.any(), w
    assert w.p_bump.isna().all() and pd.read_csv(out / "events.csv").empty


def test_textured_moving_video_has_no_unknown_steps(model, clip, tmp_path, capfd):
    out = tmp_path / "out"
    assert main(["-q", "score", str(clip), "--model", str(model), "--out", str(out)]) == 0
    err = capfd.readouterr().err.splitlines()
    # the camera it had to assume, and (the texture bobs in place, never advancing) a standstill
    assert len(err) == 2 and "reads a standstill" in err[0] and CAMERA_GUESS in err[1], err
    w = pd.read_parquet(out / "steps.parquet")
    assert len(w) > 0 and (w.label != "unknown").all() and w.usable.all(), w
