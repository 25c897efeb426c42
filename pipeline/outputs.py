"""Result folders written as one set: a killed, full or concurrent run never leaves a mix.

``pipeline score`` and ``pipeline train`` write a fixed set of named files into a folder the
user chose, which may hold files of theirs; those are never touched. ``ResultSet`` stages
the new files inside ``out`` and commits them with a log:

1. stage: the caller writes every name to ``rs.path(name)``, in ``out/.roadvib-set~…~pid~….tmp/``;
2. the staging folder becomes ``.roadvib-commit.d`` and ``.roadvib-commit.json`` (names,
   identity, sizes) is written atomically: from here on the new set wins;
3. each file is ``os.replace``d into ``out``, ``.roadvib-set.json`` records the set, and the
   log and ``.roadvib-commit.d`` are removed.

Killed before step 2, the old set is untouched and the staging folder is a dead temporary
that the next run removes; killed after it, the next ``ResultSet`` on ``out`` finishes the
renames before anything else. So, seen through ``ResultSet``, ``out`` holds the previous set
or the new one, never a mix (a bare ``ls`` during the few renames of step 3 can see both).
An exclusive ``flock`` on ``out/.roadvib.lock`` keeps a second run out; the kernel drops it
when its holder dies.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import shutil
from collections.abc import Iterable, Iterator
from pathlib import Path

from pipeline.io import InputError, atomic_path, remove_dead_temps, temp_path

LOCK = ".roadvib.lock"
RECORD = ".roadvib-set.json"
LOG = ".roadvib-commit.json"
COMMITTING = ".roadvib-commit.d"
MIN_FREE_BYTES = 50_000_000  # refuse a folder whose filesystem has less free (bytes)
# Write failures that are the folder's fault, not roadvib's: reported as one line.
WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM})


def check_out_dir(out: Path, what: str = "--out", min_free_bytes: int = MIN_FREE_BYTES) -> None:
    """Create ``out`` if needed and prove a file can be written there; an InputError says why
    not (a file in the way, no permission, a read-only filesystem, less than
    ``min_free_bytes`` free). Folders it created are removed again if the check fails."""
    _prepare(Path(out), what, min_free_bytes)


def fingerprint(*parts: object) -> str:
    """A short hash of JSON-able ``parts`` (settings, ``file_stamp``s): a result set's identity."""
    text = json.dumps(parts, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def file_stamp(path: Path) -> dict:
    """Absolute path, size (bytes) and modification time (ns) of an input file."""
    path = Path(path).resolve()
    st = path.stat()
    return {"path": str(path), "size": st.st_size, "mtime_ns": st.st_mtime_ns}


def recorded_identity(folder: Path) -> dict | None:
    """The identity that the output set in ``folder`` records (its RECORD; ``score``'s
    names the model file, roadvib version and schemas), or None where the record is
    missing or unreadable or its identity is not a JSON object."""
    record = _read_json(Path(folder) / RECORD)
    try:
        identity = json.loads(record["identity"])
    except (TypeError, KeyError, ValueError):
        return None
    return identity if isinstance(identity, dict) else None


def changed_inputs(old: object, new: str, limit: int = 4) -> list[str]:
    """The inputs two identities differ in, when both are JSON objects (``score``'s are):
    top-level keys, and one level down for objects (``rules.threshold``); at most ``limit``
    names, [] when either identity is a plain hash."""
    try:
        a, b = json.loads(old), json.loads(new)
    except (TypeError, ValueError):
        return []
    if not isinstance(a, dict) or not isinstance(b, dict):
        return []
    out = []
    for key in sorted(set(a) | set(b)):
        x, y = a.get(key), b.get(key)
        if x == y:
            continue
        if isinstance(x, dict) and isinstance(y, dict):
            out += [f"{key}.{k}" for k in sorted(set(x) | set(y)) if x.get(k) != y.get(k)]
        else:
            out.append(key)
    return out[:limit]


class ResultSet:
    """Write ``names`` into ``out`` as one set (see the module docstring).

    ``with ResultSet(out, names, identity, force) as rs:`` checks ``out``, locks it, finishes
    a commit a killed run left, and refuses (InputError) a folder that holds any of ``names``
    from other inputs unless ``force``, and always one holding a set of other names (another
    kind of result) or a file of ``names`` that its record does not list (the user's).
    ``rs.complete`` is True when ``out`` already holds this very set (same ``identity``,
    every file present): the caller may skip the work.
    Otherwise write each name to ``rs.path(name)``; a clean exit commits them all, an
    exception discards them and a full, read-only or forbidden folder becomes an InputError.
    ``force`` replaces the previous set as a whole (a file it listed that this set does not
    have is removed, so a rescore without GPS leaves no stale map); other files stay.
    """

    def __init__(self, out: Path, names: Iterable[str], identity: str, force: bool = False,
                 what: str = "--out", min_free_bytes: int = MIN_FREE_BYTES):
        self.out = Path(out)
        self.names = tuple(names)
        bad = [n for n in self.names if not n or n.startswith(".") or os.sep in n]
        if not self.names or bad or len(set(self.names)) != len(self.names):
            raise ValueError(f"result names must be distinct plain file names, got {self.names}")
        self.identity = str(identity)
        self.force = force
        self.what = what
        self.min_free_bytes = min_free_bytes
        self.complete = False
        self._fd: int | None = None
        self._staging: Path | None = None
        self._created: list[Path] = []

    def __enter__(self) -> ResultSet:
        self._created = _prepare(self.out, self.what, self.min_free_bytes)
        try:
            self._fd = _lock(self.out, self.what)
            _recover(self.out)
            remove_dead_temps(self.out)
            self.complete = self._holds_this_set()
        except BaseException as exc:
            self._close(failed=True)
            converted = _write_error(exc, self.out, "cannot prepare the result folder")
            if converted is not None:
                raise converted from None
            raise
        return self

    def path(self, name: str) -> Path:
        """Where to write ``name`` now (a staging folder inside ``out``)."""
        if name not in self.names:
            raise ValueError(f"{name}: not one of this result set's names {self.names}")
        if self._fd is None:
            raise RuntimeError("ResultSet.path is only valid inside its with block")
        if self._staging is None:
            staging = temp_path(self.out / "roadvib-set")
            staging.mkdir()
            self._staging = staging
        return self._staging / name

    def __exit__(self, exc_type, exc, tb) -> bool:
        err, logged = exc, False
        try:
            if exc is None and not (self.complete and self._staging is None):
                log = self._begin_commit()
                logged = True
                _roll_forward(self.out, log)
        except BaseException as commit_error:
            err = commit_error
        finally:
            self._close(failed=err is not None and not logged)
        if err is None:
            return False
        outcome = "the next run in this folder finishes the commit" if logged else "nothing was changed"
        converted = _write_error(err, self.out, "cannot write results", outcome)
        if converted is not None:
            raise converted from None
        if err is not exc:
            raise err  # the commit's own error
        return False  # the caller's error propagates unchanged

    def _holds_this_set(self) -> bool:
        """True if ``out`` holds this set complete; raises if it holds other results of our names."""
        record = _read_json(self.out / RECORD)
        ours = isinstance(record, dict) and record.get("identity") == self.identity
        if ours and not self.force and sorted(record.get("names") or []) == sorted(self.names):
            sizes = record.get("sizes") if isinstance(record.get("sizes"), dict) else {}
            if all(_size(self.out / n) == sizes.get(n) for n in self.names):
                return True
        found = [n for n in self.names if os.path.lexists(self.out / n)]
        listed = set(record.get("names") or []) if isinstance(record, dict) else set()
        if listed and not listed & set(self.names):  # a set of another kind (a model, say): its files stay
            raise InputError(f"{self.out} holds another kind of result ({', '.join(sorted(listed)[:3])}, ...); "
                             f"choose another {self.what}")
        foreign = [n for n in found if n not in listed]
        if foreign:  # files of our names that the folder's record does not list: never replaced
            raise InputError(f"{self.out} holds {', '.join(foreign)}, which its result record does not list "
                             f"(the user's, or from an older roadvib); move them or choose another {self.what}")
        if found and not (ours or self.force):
            changed = changed_inputs(record.get("identity") if isinstance(record, dict) else None, self.identity)
            why = f" from other inputs ({', '.join(changed)} changed)" if changed else ""
            raise InputError(f"{self.out} already holds {', '.join(found)}{why}; pass --force to replace them "
                             f"or choose another {self.what}")
        return False

    def _begin_commit(self) -> dict:
        """Steps 1-2: check and sync the staged files, then write the commit log. Afterwards
        the new set wins even if this process dies."""
        staging = self._staging
        missing = [n for n in self.names if staging is None or not (staging / n).is_file()]
        if missing:
            raise RuntimeError(f"{self.out}: the result set misses {', '.join(missing)}; nothing was changed")
        sizes = {}
        for n in self.names:
            _fsync(staging / n)
            sizes[n] = (staging / n).stat().st_size
        _fsync(staging)
        target = self.out / COMMITTING
        if os.path.lexists(target):
            shutil.rmtree(target)
        os.replace(staging, target)
        self._staging = None
        previous = _read_json(self.out / RECORD)
        old_names = previous.get("names") if isinstance(previous, dict) else None
        retired = [n for n in old_names or [] if isinstance(n, str) and n not in self.names
                   and n and not n.startswith(".") and os.sep not in n]
        log = {"roadvib_set": 1, "identity": self.identity, "names": list(self.names), "sizes": sizes,
               "retired": retired}
        try:
            _write_json(self.out / LOG, log)
        except BaseException:
            shutil.rmtree(target, ignore_errors=True)
            raise
        return log

    def _close(self, failed: bool) -> None:
        if self._staging is not None:
            shutil.rmtree(self._staging, ignore_errors=True)
            self._staging = None
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.unlink(self.out / LOCK)  # still held: see _lock for why this is safe
            os.close(self._fd)
            self._fd = None
        if failed:  # leave no empty folder behind for a run that did not get to write
            for d in reversed(self._created):
                with contextlib.suppress(OSError):
                    d.rmdir()
        self._created = []


def _prepare(out: Path, what: str, min_free_bytes: int) -> list[Path]:
    """check_out_dir; returns the folders it created, outermost first."""
    if os.path.lexists(out) and not out.is_dir():
        raise InputError(f"{what} {out}: exists and is not a folder")
    missing, base = [], out
    while not os.path.lexists(base) and base.parent != base:
        missing.append(base)
        base = base.parent
    if not base.is_dir():
        raise InputError(f"{what} {out}: {base} is not a folder")
    try:
        st = os.statvfs(base)
        free = st.f_bavail * st.f_frsize
    except OSError:
        free = None
    if free is not None and free < min_free_bytes:
        raise InputError(f"{what} {out}: only {_mb(free)} free on its filesystem, {_mb(min_free_bytes)} needed")
    created: list[Path] = []
    probe = None
    try:
        for d in reversed(missing):
            try:
                d.mkdir()
            except FileExistsError:
                if not d.is_dir():
                    raise
                continue  # another process made it since the scan (parallel drives share a parent)
            created.append(d)
        probe = temp_path(out / "roadvib-probe")
        with open(probe, "xb") as f:
            f.write(b"roadvib write probe\n")
            f.flush()
            os.fsync(f.fileno())
    except OSError as exc:
        for d in reversed(created):
            with contextlib.suppress(OSError):
                d.rmdir()
        raise InputError(f"{what} {out}: cannot write here ({_strerror(exc)})") from None
    finally:
        if probe is not None:
            with contextlib.suppress(OSError):
                probe.unlink()
    return created


@contextlib.contextmanager
def folder_lock(folder: Path, what: str = "--out") -> Iterator[None]:
    """Hold ``folder``'s run lock for the block: a second roadvib run that writes there is
    refused with one InputError line. The kernel frees the lock if the process dies."""
    folder = Path(folder)
    fd = _lock(folder, what)
    try:
        yield
    finally:
        with contextlib.suppress(OSError):
            os.unlink(folder / LOCK)  # still held: see _lock for why this is safe
        os.close(fd)


def _lock(out: Path, what: str = "--out") -> int:
    """An open descriptor holding an exclusive flock on ``out/.roadvib.lock``, with our pid in it.

    The holder unlinks the file before it lets go, so a waiter may lock an inode that is no
    longer at the path: the inode check sends it round again, so one run only holds the lock."""
    path = out / LOCK
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise InputError(f"{out}: another roadvib run (pid {holder}) is writing here; wait for it "
                             f"or choose another {what}") from None
        except OSError as exc:
            os.close(fd)
            raise InputError(f"{out}: cannot lock the folder ({_strerror(exc)})") from None
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
            return fd
        os.close(fd)


def _recover(out: Path) -> bool:
    """Finish a commit a killed run logged (True), or drop one it had not logged yet."""
    log = _read_json(out / LOG)
    if isinstance(log, dict) and isinstance(log.get("names"), list):
        _roll_forward(out, log)
        return True
    (out / LOG).unlink(missing_ok=True)  # atomic, so only a foreign file can be unreadable
    if os.path.lexists(out / COMMITTING):
        shutil.rmtree(out / COMMITTING)
    return False


def _roll_forward(out: Path, log: dict) -> None:
    """Step 3: move the logged files into place (again, if some already are), record the set."""
    src = out / COMMITTING
    for n in log["names"]:
        if os.path.lexists(src / n):
            os.replace(src / n, out / n)
    for n in log.get("retired") or []:  # the previous set's files this one does not have
        with contextlib.suppress(FileNotFoundError):
            os.unlink(out / n)
    _fsync(out)
    _write_json(out / RECORD, {k: log.get(k) for k in ("roadvib_set", "identity", "names", "sizes")})
    (out / LOG).unlink()
    shutil.rmtree(src, ignore_errors=True)
    _fsync(out)


def _write_error(exc: BaseException, out: Path, doing: str, outcome: str = "nothing was changed"):
    """An InputError for an OSError that says ``out`` is full, read-only or forbidden, else None.
    An error naming a file outside ``out`` (an input, say) is not ours to reword."""
    if not isinstance(exc, OSError) or exc.errno not in WRITE_ERRNOS:
        return None
    name = exc.filename
    if isinstance(name, str | os.PathLike):
        inside, top = os.path.realpath(name), os.path.realpath(out)
        if inside != top and not inside.startswith(top + os.sep):
            return None
    return InputError(f"{out}: {doing} ({_strerror(exc)}); {outcome}")


def _write_json(path: Path, data: dict) -> None:
    """Atomic and durable: a temporary name, fsync, rename."""
    with atomic_path(path) as tmp:
        with open(tmp, "w") as f:
            json.dump(data, f, indent=1)
            f.flush()
            os.fsync(f.fileno())


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _size(path: Path) -> int | None:
    try:
        return path.stat().st_size
    except OSError:
        return None


def _strerror(exc: OSError) -> str:
    return os.strerror(exc.errno) if exc.errno else str(exc)


def _mb(n: int) -> str:
    return f"{n / 1e6:.1f} MB"
