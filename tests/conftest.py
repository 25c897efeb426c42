import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

TINY = """
[drive]
duration_s = 6.0
[camera]
width = 160
height = 120
"""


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
