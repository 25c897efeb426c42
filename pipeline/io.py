"""Atomic writes and checked reads. Every artifact goes to a temporary name in the same
folder and is ``os.replace``d into place, so a killed run never leaves a half file.

Temporary names say who writes them, ``.<name>~<host>.<tag>~<pid>~<random>.tmp`` (the
tag tells machines and containers of one hostname apart), so a rerun can delete what a
killed process left behind and leave a live writer's files alone.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import secrets
import shutil
import socket
from collections.abc import Iterator
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

SCHEMA_KEY = b"roadvib_schema"


class InputError(ValueError):
    """An input file is missing, unreadable, corrupt or of the wrong schema."""


@functools.cache
def owner_token() -> str:
    """``<hostname>.<tag>``: the tag hashes the boot id and the pid namespace, so two
    machines of the same name, or a container sharing the host's name, never pass for
    each other when deciding whether a pid is alive."""
    parts = []
    for source in ("/proc/sys/kernel/random/boot_id", "/proc/self/ns/pid"):
        try:
            parts.append(Path(source).read_text().strip() if "boot" in source else str(os.stat(source).st_ino))
        except OSError:
            parts.append("?")
    tag = hashlib.sha256("|".join(parts).encode()).hexdigest()[:8]
    return f"{socket.gethostname().replace('~', '-') or 'localhost'}.{tag}"


def temp_path(path: Path) -> Path:
    """A fresh, unused temporary name beside ``path`` that names this machine and process."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path.parent / f".{path.name}~{owner_token()}~{os.getpid()}~{secrets.token_hex(4)}.tmp"


def is_temp(path: Path) -> bool:
    name = Path(path).name
    return name.startswith(".") and name.endswith(".tmp") and name.count("~") >= 3


def _owner_is_dead(path: Path) -> bool:
    """True if ``path`` is a temporary of a process of this machine that no longer runs."""
    try:
        _, owner, pid, _ = Path(path).name.rsplit("~", 3)
        pid = int(pid)
    except ValueError:
        return False
    if owner != owner_token():
        return False  # another machine's (or container's) writer: we cannot tell, so leave it
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False  # alive, another user's
    return False


def remove_dead_temps(folder: Path) -> list[Path]:
    """Delete the temporary files and folders in ``folder`` whose writer was killed."""
    folder = Path(folder)
    removed = []
    for p in sorted(folder.iterdir()) if folder.is_dir() else []:
        if is_temp(p) and _owner_is_dead(p):
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
            removed.append(p)
    return removed


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """The one atomic-write helper: yields a temporary name beside ``path`` to write to,
    renamed onto ``path`` when the block succeeds and deleted when it fails."""
    path = Path(path)
    tmp = temp_path(path)
    try:
        yield tmp
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def write_records_json(path: Path, meta: dict, **tables: pd.DataFrame) -> None:
    """``meta`` and each of ``tables`` as a list of row records (NaN as null) in one JSON file,
    written atomically: a bench's results."""
    records = {name: json.loads(table.to_json(orient="records")) for name, table in tables.items()}
    atomic_write_text(path, json.dumps({**meta, **records}, indent=1))


def write_parquet(df: pd.DataFrame, path: Path, schema: str, extra: dict[str, str] | None = None) -> None:
    """Write ``df`` atomically with ``schema`` (e.g. "imu/1") and any ``extra`` key/value
    strings in the file metadata."""
    table = pa.Table.from_pandas(df, preserve_index=False)
    meta = {**(table.schema.metadata or {}), SCHEMA_KEY: schema.encode()}
    meta.update({k.encode(): v.encode() for k, v in (extra or {}).items()})
    with atomic_path(path) as tmp:
        pq.write_table(table.replace_schema_metadata(meta), tmp)


def read_parquet(path: Path, schema: str | None = None, columns: list[str] | None = None) -> pd.DataFrame:
    """Read a Parquet file, refusing a corrupt file or another schema version."""
    path = Path(path)
    try:
        table = pq.read_table(path, columns=columns)
    except FileNotFoundError:
        raise InputError(f"{path}: missing") from None
    except (pa.ArrowException, OSError) as exc:
        raise InputError(f"{path}: not a readable Parquet file ({exc})") from None
    if schema is not None:
        found = (table.schema.metadata or {}).get(SCHEMA_KEY, b"").decode()
        if found != schema:
            raise InputError(f"{path}: schema {found or 'unknown'!s}, expected {schema}")
    return table.to_pandas()


def parquet_metadata(path: Path) -> dict[str, str]:
    """The key/value metadata of a Parquet file, or {} if it cannot be read."""
    try:
        meta = pq.read_schema(path).metadata or {}
    except (FileNotFoundError, pa.ArrowException, OSError):
        return {}
    return {k.decode(errors="replace"): v.decode(errors="replace") for k, v in meta.items()}


def file_sha256(path: Path, chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's bytes (read in 1 MiB chunks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def save_png(fig, path: Path, dpi: int = 100) -> Path:
    """Save a matplotlib figure as PNG atomically."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    return Path(path)
