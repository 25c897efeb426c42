import os
import shutil
import subprocess

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

#: The fixed presets of before [variety]: preset cars, the [camera], no image effects, the plain scene.
PRESETS = """
[variety]
enabled = false
[imaging]
enabled = false
[scene]
surfaces = ["fine_asphalt"]
shadow_share = 0.0
traffic_ahead_per_km = [0.0, 0.0]
traffic_oncoming_per_km = [0.0, 0.0]
parked_per_km = [0.0, 0.0]
dusk_share = 0.0
"""
TINY = """
[drive]
duration_s = 6.0
[camera]
width = 160
height = 120
""" + PRESETS


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """Three 6 s drives at 160x120 (train, val, test), made once per test session.
    Tests must not modify it; copy it first."""
    from pipeline.cli import main

    root = tmp_path_factory.mktemp("gen")
    cfg = root / "tiny.toml"
    cfg.write_text(TINY)
    out = root / "data"
    assert main(["generate", "--out", str(out), "--drives", "3", "--seed", "7",
                 "--config", str(cfg), "--workers", "2"]) == 0
    return out, cfg


@pytest.fixture(scope="session")
def featured_tiny(tiny_dataset, tmp_path_factory):
    """The tiny dataset with dis features, made once per session. Tests copy it first
    (the ``featured_data`` fixture) before changing anything."""
    from pipeline.cli import main

    src, _ = tiny_dataset
    root = tmp_path_factory.mktemp("featured") / "data"
    shutil.copytree(src, root)
    assert main(["-q", "features", "--data", str(root)]) == 0
    return root


@pytest.fixture
def featured_data(featured_tiny, tmp_path):
    """A private copy of ``featured_tiny`` that a test may damage."""
    root = tmp_path / "data"
    shutil.copytree(featured_tiny, root)
    return root


@pytest.fixture
def unwritable_dir(tmp_path):
    """A folder nobody may create files in. Root ignores modes, so as root the folder is made
    immutable (chattr +i), which the kernel enforces for root too."""
    d = tmp_path / "locked"
    d.mkdir()
    if os.geteuid() == 0:
        if subprocess.run(["chattr", "+i", str(d)], capture_output=True).returncode:
            pytest.skip("chattr +i is not supported here")
        undo = ["chattr", "-i", str(d)]
    else:
        d.chmod(0o555)
        undo = ["chmod", "755", str(d)]
    yield d
    subprocess.run(undo, check=True)


@pytest.fixture(scope="session")
def dead_pid():
    """The pid of a process that has exited: what a killed run leaves in temp names."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    return int(proc.stdout)


def temp_name(final: str, pid: int) -> str:
    """A temporary name as pipeline.io writes it, owned by ``pid`` on this machine."""
    from pipeline.io import owner_token

    return f".{final}~{owner_token()}~{pid}~0000.tmp"


def remux_index_first(src, dst):
    """The same stream with the MP4 index at the front, so a cut file still decodes."""
    import av

    with av.open(str(src)) as i, av.open(str(dst), "w", format="mp4", options={"movflags": "faststart"}) as o:
        out = o.add_stream_from_template(i.streams.video[0])
        for pkt in i.demux(i.streams.video[0]):
            if pkt.dts is not None:
                pkt.stream = out
                o.mux(pkt)


def posed_road(base, plane, poses):
    """Frames of the image ``base`` moved by the road ``plane``'s homography of each pose (PARAMS,
    from the first frame), uint8, and each pair's exact displacement of the plane's points (px)."""
    import cv2
    import numpy as np

    hom = [plane.homography(np.asarray(p, dtype=float)) for p in poses]
    frames = [np.clip(cv2.warpPerspective(base, h, base.shape[::-1]), 0, 255).astype(np.uint8) for h in hom]
    ones = np.column_stack([plane.points, np.ones(len(plane.points))])
    exact = []
    for a, b in zip(hom, hom[1:], strict=False):
        pts = ones @ (b @ np.linalg.inv(a)).T
        exact.append(pts[:, :2] / pts[:, 2:] - plane.points)
    return frames, exact


@pytest.fixture
def load_bench():
    """A function loading bench/<name>.py as a module (benches are scripts, not a package)."""
    import importlib.util
    from pathlib import Path

    def load(name: str):
        path = Path(__file__).resolve().parents[1] / "bench" / f"{name}.py"
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load
