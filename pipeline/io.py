"""Atomic writes and checked reads. Every artifact goes to a temporary name in the same
folder and is ``os.replace``d into place, so a killed run never leaves a half file."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

SCHEMA_KEY = b"roadvib_schema"


class InputError(ValueError):
    """An input file is missing, unreadable, corrupt or of the wrong schema."""


def _tmp_near(path: Path, suffix: str = "") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix + ".tmp", dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o644)  # mkstemp makes 0600; artifacts are meant to be shared
    return Path(tmp)


def atomic_write_text(path: Path, text: str) -> None:
    path = Path(path)
    tmp = _tmp_near(path)
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_parquet(df: pd.DataFrame, path: Path, schema: str, extra: dict[str, str] | None = None) -> None:
    """Write ``df`` atomically with ``schema`` (e.g. "imu/1") and any ``extra`` key/value
    strings in the file metadata."""
    path = Path(path)
    table = pa.Table.from_pandas(df, preserve_index=False)
    meta = {**(table.schema.metadata or {}), SCHEMA_KEY: schema.encode()}
    meta.update({k.encode(): v.encode() for k, v in (extra or {}).items()})
    table = table.replace_schema_metadata(meta)
    tmp = _tmp_near(path)
    try:
        pq.write_table(table, tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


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
