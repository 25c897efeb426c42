"""Result folders: checked before any work, written as one set, safe from kills, full disks
and a second run; pool workers die with their parent."""

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pandas as pd
import pytest

from pipeline import outputs
from pipeline.io import InputError, atomic_write_text, write_parquet
from pipeline.outputs import COMMITTING, LOCK, LOG, RECORD, ResultSet, changed_inputs, check_out_dir

NAMES = ("a.txt", "b.txt", "c.txt")
REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO)}


def write_set(out, tag, identity=None, force=False, names=NAMES):
    """Each file says which run wrote it: ``<tag>:<name>``. Returns ``complete``."""
    with ResultSet(out, names, identity or tag, force=force) as rs:
        if not rs.complete:
            for n in names:
                atomic_write_text(rs.path(n), f"{tag}:{n}\n")
    return rs.complete


def listing(folder):
    return sorted(p.name for p in Path(folder).iterdir())


def tags(folder, names=NAMES):
    return {Path(folder, n).read_text().split(":")[0] for n in names}


def run_script(tmp_path, code, *args, **kw):
    script = tmp_path / f"script_{len(list(tmp_path.glob('script_*')))}.py"
    script.write_text(textwrap.dedent(code))
    return subprocess.Popen([sys.executable, str(script), *map(str, args)], env=ENV, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kw)


def alive(pid):
    """False for a process that is gone or a zombie (exited, not yet reaped)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] not in ("Z", "X")


def wait_for(cond, timeout_s):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return cond()


# --- check_out_dir ---------------------------------------------------------------------------

def test_an_out_that_is_a_file_is_refused_by_name(tmp_path):
    f = tmp_path / "results"
    f.write_text("mine")
    with pytest.raises(InputError, match=rf"^--out {f}: exists and is not a folder$"):
        check_out_dir(f)
    with pytest.raises(InputError, match=rf"^--out {f / 'sub'}: {f} is not a folder$"):
        ResultSet(f / "sub", NAMES, "x").__enter__()
    assert f.read_text() == "mine"




def test_a_parent_another_process_creates_meanwhile_is_shared_not_refused(tmp_path, monkeypatch):
    """Two evaluate workers score drives into one new drives/ folder: each finds it missing,
    and the slower one's mkdir meets the faster one's folder. That folder is used, and a
    run that fails later removes only the folders it made itself."""
    from pipeline import outputs

    shared = tmp_path / "eval" / "drives"
    real_mkdir = Path.mkdir

    def racing_mkdir(self, *args, **kwargs):
        if self == shared and not self.exists():
            real_mkdir(self)  # the other worker, just in time
        return real_mkdir(self, *args, **kwargs)

    monkeypatch.setattr(Path, "mkdir", racing_mkdir)
    created = outputs._prepare(shared / "drive_00000", "--out", 0)
    assert (shared / "drive_00000").is_dir()
    assert created == [tmp_path / "eval", shared / "drive_00000"]  # drives/ is the other worker's


def test_an_unwritable_out_is_refused_and_nothing_is_created(unwritable_dir):
    for out in (unwritable_dir, unwritable_dir / "new" / "deeper"):
        with pytest.raises(InputError, match=rf"^--out {out}: cannot write here \((Operation not permitted|"
                                             r"Permission denied)\)$"):
            check_out_dir(out)
    assert listing(unwritable_dir) == []


def test_a_nearly_full_filesystem_is_refused_saying_how_much_is_free(tmp_path):
    with pytest.raises(InputError, match=r"only [\d.]+ MB free on its filesystem, 1000000000000.0 MB needed"):
        check_out_dir(tmp_path / "out", min_free_bytes=10**18)
    assert not (tmp_path / "out").exists()


def test_a_probe_failure_of_a_read_only_filesystem_is_one_line(tmp_path, monkeypatch):
    """The probe as it fails on a read-only mount (the real mount is in test_real_tmpfs...)."""
    def read_only(path):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))

    monkeypatch.setattr(outputs, "temp_path", read_only)
    with pytest.raises(InputError, match=r"cannot write here \(Read-only file system\)$"):
        check_out_dir(tmp_path / "x" / "y", what="--model")
    assert not (tmp_path / "x").exists()  # the folders it made are removed again


def _unshare_works():
    return subprocess.run(["unshare", "-m", "true"], capture_output=True).returncode == 0


@pytest.mark.skipif(not shutil.which("unshare") or not _unshare_works(), reason="needs unshare -m (root)")
def test_real_tmpfs_read_only_full_and_too_small(tmp_path):
    """Real filesystems in a private mount namespace: a read-only one, and a 1 MB one that
    fills up halfway through the new set (pyarrow raises ENOSPC)."""
    script = tmp_path / "fs.py"
    script.write_text(textwrap.dedent("""
        import json, sys
        from pathlib import Path
        import pandas as pd
        from pipeline.io import InputError, atomic_write_text, write_parquet
        from pipeline.outputs import ResultSet, check_out_dir
        ro, small = Path(sys.argv[1]), Path(sys.argv[2])
        res = {}
        for key, call in [("ro", lambda: check_out_dir(ro / "out")),
                          ("floor", lambda: check_out_dir(small / "out"))]:
            try:
                call()
            except InputError as exc:
                res[key] = str(exc)
        out = small / "out"
        with ResultSet(out, ("a.txt", "b.parquet"), "old", min_free_bytes=0) as rs:
            atomic_write_text(rs.path("a.txt"), "old")
            write_parquet(pd.DataFrame({"x": [1.0]}), rs.path("b.parquet"), "t/1")
        before = {p.name: p.read_bytes() for p in out.iterdir()}
        try:
            with ResultSet(out, ("a.txt", "b.parquet"), "new", force=True, min_free_bytes=0) as rs:
                atomic_write_text(rs.path("a.txt"), "new")
                write_parquet(pd.DataFrame({"x": range(400_000)}), rs.path("b.parquet"), "t/1")
        except InputError as exc:
            res["full"] = str(exc)
        res["unchanged"] = before == {p.name: p.read_bytes() for p in out.iterdir()}
        print(json.dumps(res))
    """))
    ro, small = tmp_path / "ro", tmp_path / "small"
    ro.mkdir()
    small.mkdir()
    sh = (f"mount -t tmpfs -o ro,size=100m tmpfs {ro} && mount -t tmpfs -o size=1m tmpfs {small} && "
          f"exec {sys.executable} {script} {ro} {small}")
    proc = subprocess.run(["unshare", "-m", "sh", "-c", sh], env=ENV, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout)
    assert res["ro"] == f"--out {ro / 'out'}: cannot write here (Read-only file system)"
    assert res["floor"] == f"--out {small / 'out'}: only 1.0 MB free on its filesystem, 50.0 MB needed"
    assert res["full"] == f"{small / 'out'}: cannot write results (No space left on device); nothing was changed"
    assert res["unchanged"] is True


# --- ResultSet --------------------------------------------------------------------------------

def test_same_identity_is_complete_other_needs_force_and_force_spares_user_files(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("user notes")
    assert write_set(out, "A") is False
    assert tags(out) == {"A"} and listing(out) == [RECORD, *NAMES, "notes.txt"]
    assert write_set(out, "A") is True  # a rerun finds its set: nothing to do
    with pytest.raises(InputError, match=rf"^{out} already holds a.txt, b.txt, c.txt; pass --force to replace "
                                         r"them or choose another --out$"):
        write_set(out, "B")
    assert tags(out) == {"A"}
    assert write_set(out, "B", force=True) is False
    assert tags(out) == {"B"} and (out / "notes.txt").read_text() == "user notes"
    assert listing(out) == [RECORD, *NAMES, "notes.txt"]  # no lock, log or staging left


def test_force_replaces_the_previous_set_as_a_whole(tmp_path):
    """A smaller new set leaves none of the old one's other files (no mix of two runs, e.g. a
    rescore without GPS beside the old map); files that were never a set's stay."""
    out = tmp_path / "out"
    write_set(out, "A")
    (out / "mine.txt").write_text("the user's")
    write_set(out, "B", force=True, names=("a.txt", "b.txt"))
    assert tags(out, ("a.txt", "b.txt")) == {"B"} and not (out / "c.txt").exists()
    assert (out / "mine.txt").read_text() == "the user's"
    assert json.loads((out / RECORD).read_text())["names"] == ["a.txt", "b.txt"]


def test_same_identity_with_a_file_lost_is_redone_without_force(tmp_path):
    out = tmp_path / "out"
    write_set(out, "A")
    (out / "b.txt").unlink()
    assert write_set(out, "A") is False
    assert tags(out) == {"A"}


def test_files_of_our_names_from_elsewhere_are_never_replaced(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "b.txt").write_text("made by hand")
    for force in (False, True):
        with pytest.raises(InputError, match="holds b.txt, which its result record does not list"):
            write_set(out, "A", force=force)
        assert listing(out) == ["b.txt"] and (out / "b.txt").read_text() == "made by hand"
    # beside a set of ours, a hand-made file of a name that set did not list is the user's too
    out2 = tmp_path / "out2"
    with ResultSet(out2, ("a.txt",), "A") as rs:
        atomic_write_text(rs.path("a.txt"), "A")
    (out2 / "b.txt").write_text("made by hand")
    with pytest.raises(InputError, match="holds b.txt, which its result record"):
        write_set(out2, "B", force=True)
    assert (out2 / "b.txt").read_text() == "made by hand" and (out2 / "a.txt").read_text() == "A"


def test_a_set_of_other_names_is_never_written_over(tmp_path):
    # a score into a model folder would retire the model's files with the commit: refused
    out = tmp_path / "model"
    with ResultSet(out, ("model.pt", "metrics.json"), "M") as rs:
        for n in ("model.pt", "metrics.json"):
            atomic_write_text(rs.path(n), "weights")
    for force in (False, True):
        with pytest.raises(InputError, match="holds another kind of result"):
            write_set(out, "S", force=force)
    assert [n for n in listing(out) if not n.startswith(".")] == ["metrics.json", "model.pt"]
    assert (out / "model.pt").read_text() == "weights"


def test_disk_full_midway_leaves_the_old_set_byte_identical(tmp_path, monkeypatch):
    out, names = tmp_path / "out", ("a.txt", "b.parquet", "c.txt")
    with ResultSet(out, names, "A") as rs:
        atomic_write_text(rs.path("a.txt"), "A")
        write_parquet(pd.DataFrame({"x": [1.0, 2.0]}), rs.path("b.parquet"), "t/1")
        atomic_write_text(rs.path("c.txt"), "A")
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def full(table, where, **kw):  # pyarrow as it fails on a full disk: part written, then ENOSPC
        Path(where).write_bytes(b"PAR1 half")
        raise OSError(errno.ENOSPC, "Error writing bytes to file. Detail: [errno 28] No space left on device")

    monkeypatch.setattr("pipeline.io.pq.write_table", full)
    with pytest.raises(InputError) as err:
        with ResultSet(out, names, "B", force=True) as rs:
            atomic_write_text(rs.path("a.txt"), "B")
            write_parquet(pd.DataFrame({"x": [3.0]}), rs.path("b.parquet"), "t/1")
            atomic_write_text(rs.path("c.txt"), "B")
    assert str(err.value) == f"{out}: cannot write results (No space left on device); nothing was changed"
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # also: no staging folder left


def test_other_errors_propagate_unchanged_and_discard_the_staging(tmp_path):
    out = tmp_path / "out"
    write_set(out, "A")
    before = listing(out)
    with pytest.raises(PermissionError):  # an unreadable input is not the result folder's fault
        with ResultSet(out, NAMES, "B", force=True) as rs:
            atomic_write_text(rs.path("a.txt"), "B:a.txt")
            raise PermissionError(errno.EACCES, "Permission denied", str(tmp_path / "video.mp4"))
    with pytest.raises(RuntimeError, match=r"misses b.txt, c.txt; nothing was changed"):
        with ResultSet(out, NAMES, "B", force=True) as rs:
            atomic_write_text(rs.path("a.txt"), "B:a.txt")
    assert listing(out) == before and tags(out) == {"A"}
    with pytest.raises(ValueError, match="not one of"):
        with ResultSet(out, NAMES, "A") as rs:
            rs.path("d.txt")
    with pytest.raises(ValueError, match="plain file names"):
        ResultSet(out, ("a.txt", ".hidden"), "A")


def test_a_failed_run_into_a_new_folder_leaves_no_folder(tmp_path):
    out = tmp_path / "new" / "out"
    with pytest.raises(KeyError):
        with ResultSet(out, NAMES, "A"):
            raise KeyError("bad model")
    assert not (tmp_path / "new").exists()


@pytest.mark.parametrize("killed", ["before the log", "after the log", "after one rename"])
def test_a_commit_killed_midway_is_undone_or_rolled_forward(tmp_path, killed):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("user notes")
    write_set(out, "A")
    rs = ResultSet(out, NAMES, "B", force=True).__enter__()
    for n in NAMES:
        atomic_write_text(rs.path(n), f"B:{n}\n")
    rs._begin_commit()
    if killed == "before the log":
        (out / LOG).unlink()
    if killed == "after one rename":
        os.replace(out / COMMITTING / "a.txt", out / "a.txt")
        assert tags(out) == {"A", "B"}  # on disk, for now, a mix
    os.close(rs._fd)  # the process dies: the kernel drops its lock, nothing else runs
    rs._fd = None
    assert (out / LOCK).exists()  # a dead run's lock file does not lock

    if killed == "before the log":  # the old set stands; the unlogged new one is dropped
        assert write_set(out, "A") is True
        assert tags(out) == {"A"}
    else:
        assert write_set(out, "B") is True  # the rerun finds the new set finished
        assert tags(out) == {"B"}
    assert listing(out) == [RECORD, *NAMES, "notes.txt"]


WRITER = """
    import sys, time
    from pipeline.io import atomic_write_text
    from pipeline.outputs import ResultSet
    out, tag, delay = sys.argv[1], sys.argv[2], float(sys.argv[3])
    with ResultSet(out, ("a.txt", "b.txt", "c.txt"), tag, force=True) as rs:
        print("locked", flush=True)
        if not rs.complete:
            for n in ("a.txt", "b.txt", "c.txt"):
                atomic_write_text(rs.path(n), f"{tag}:{n}\\n")
                print("staged", n, flush=True)
                time.sleep(delay)
    print("complete" if rs.complete else "written", flush=True)
"""


def test_a_sigkilled_run_never_leaves_a_mix_and_its_rerun_finishes(tmp_path):
    out = tmp_path / "out"
    write_set(out, "A")
    proc = run_script(tmp_path, WRITER, out, "B", 30)
    assert proc.stdout.readline() == "locked\n" and proc.stdout.readline() == "staged a.txt\n"
    with pytest.raises(InputError, match=rf"^{out}: another roadvib run \(pid {proc.pid}\) is writing here"):
        write_set(out, "C", force=True)  # a second run is refused before it does any work
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    assert tags(out) == {"A"}  # the old set, whole

    rerun = run_script(tmp_path, WRITER, out, "B", 0)
    assert rerun.communicate(timeout=60)[0].splitlines()[-1] == "written"
    assert tags(out) == {"B"} and listing(out) == [RECORD, *NAMES]  # the dead run's staging is gone
    again = run_script(tmp_path, WRITER, out, "B", 0)
    assert again.communicate(timeout=60)[0].splitlines()[-1] == "written"  # --force: redone
    assert write_set(out, "B") is True  # without --force: already complete


def test_the_lock_is_released_when_its_holder_dies(tmp_path):
    out = tmp_path / "out"
    holder = run_script(tmp_path, """
        import sys, time
        from pipeline.outputs import ResultSet
        with ResultSet(sys.argv[1], ("a.txt",), "x"):
            print("locked", flush=True)
            time.sleep(60)
    """, out)
    assert holder.stdout.readline() == "locked\n"
    with pytest.raises(InputError, match=rf"another roadvib run \(pid {holder.pid}\) is writing here"):
        write_set(out, "A")
    holder.kill()
    holder.wait(timeout=10)
    assert write_set(out, "A") is False and tags(out) == {"A"}


# --- workers die with their parent -------------------------------------------------------------

SLOW_TASKS = """
    import os, sys, time
    from pathlib import Path
    from pipeline.executor import Executor, run_tasks

    def slow(folder, i):
        Path(folder, f"pid-{i}").write_text(str(os.getpid()))
        time.sleep(30)
        Path(folder, f"done-{i}").write_text("written after the parent died")

    if __name__ == "__main__":
        folder, kind, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
        run_tasks(slow, [(folder, i) for i in range(n)], Executor(kind=kind, workers=n), root=folder)
"""


@pytest.mark.parametrize("kind,n", [("local", 2), ("dask", 1)])
def test_killing_the_parent_stops_its_workers(tmp_path, kind, n):
    folder = tmp_path / "data"
    folder.mkdir()
    parent = run_script(tmp_path, SLOW_TASKS, folder, kind, n)
    pid_files = [folder / f"pid-{i}" for i in range(n)]
    try:
        assert wait_for(lambda: all(p.exists() for p in pid_files), 60), parent.stderr.read()
        workers = [int(p.read_text()) for p in pid_files]
        assert all(alive(w) for w in workers)
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        assert wait_for(lambda: not any(alive(w) for w in workers), 5), f"orphan workers {workers} still run"
    finally:
        parent.kill()
        for p in pid_files:
            if p.exists() and alive(int(p.read_text())):
                os.kill(int(p.read_text()), signal.SIGKILL)
    assert not list(folder.glob("done-*"))


ORPHAN = """
import os, sys, time
from pathlib import Path
from pipeline.executor import _die_with_parent
_die_with_parent(os.getppid())
Path(sys.argv[1], "pid").write_text(str(os.getpid()))
time.sleep(30)
Path(sys.argv[1], "done").write_text("written by an orphan")
"""


def test_a_worker_whose_parent_died_without_a_death_signal_exits_by_its_watchdog(tmp_path):
    """The watchdog alone (no prctl): the parent dies, the child notices within WATCH_S."""
    parent = run_script(tmp_path, """
        import subprocess, sys
        subprocess.Popen([sys.executable, "-c", sys.argv[1], sys.argv[2]]).wait()
    """, ORPHAN, tmp_path)
    try:
        assert wait_for(lambda: (tmp_path / "pid").exists(), 30), parent.stderr.read()
        child = int((tmp_path / "pid").read_text())
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        assert wait_for(lambda: not alive(child), 3)
    finally:
        parent.kill()
    assert not (tmp_path / "done").exists()


def test_a_refusal_names_the_inputs_that_changed(tmp_path):
    out = tmp_path / "out"
    first = json.dumps({"video": "v1", "rules": {"threshold": 0.6, "min_gap_s": 0.4}, "fps": None})
    write_set(out, "A", identity=first)
    again = json.dumps({"video": "v1", "rules": {"threshold": 0.3, "min_gap_s": 0.4}, "fps": 30.0})
    with pytest.raises(InputError, match=r"from other inputs \(fps, rules.threshold changed\); pass --force"):
        write_set(out, "B", identity=again)
    # plain hashes cannot say what changed: the refusal stays as it was
    out2 = tmp_path / "out2"
    write_set(out2, "A")
    with pytest.raises(InputError, match=r"already holds a.txt, b.txt, c.txt; pass --force"):
        write_set(out2, "B")
    assert changed_inputs("not json", first) == [] and changed_inputs(first, first) == []

