"""GeoJSON (RFC 7946) features: positions are [lon, lat] in deg; properties are made JSON-safe
(numpy scalars and arrays converted, NaN and infinities to null)."""

from __future__ import annotations

import datetime as dt
import json
import math
from pathlib import Path

import numpy as np

from pipeline.io import InputError, atomic_write_text

#: Decimals of written coordinates: 1e-7 deg is about 1 cm.
COORD_DECIMALS = 7


def json_safe(value):
    """``value`` with numpy scalars/arrays as Python values, NaN/inf as None, paths and
    datetimes as strings, tuples as lists (recursively); TypeError for anything else."""
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, np.generic):
        return json_safe(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, str | bool | int):
        return value
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, dt.datetime | dt.date):
        return value.isoformat()
    raise TypeError(f"{type(value).__name__} is not JSON-serialisable: {value!r}")


def _position(lon, lat) -> list[float] | None:
    if lon is None or lat is None:
        return None
    lon, lat = float(lon), float(lat)
    return [lon, lat] if math.isfinite(lon) and math.isfinite(lat) else None


def _feature(geometry: dict, props: dict | None) -> dict:
    return {"type": "Feature", "geometry": geometry, "properties": json_safe(dict(props or {}))}


def point(lon, lat, props: dict | None = None) -> dict | None:
    """A Point feature at ``lon``, ``lat`` (deg), or None if the position is NaN/None (the
    caller counts what it skips)."""
    pos = _position(lon, lat)
    return None if pos is None else _feature({"type": "Point", "coordinates": pos}, props)


def line(lons, lats, props: dict | None = None) -> dict | None:
    """A LineString feature through the positions whose lon and lat are both known, or None
    if fewer than 2 are."""
    if len(lons) != len(lats):
        raise ValueError(f"{len(lons)} longitudes but {len(lats)} latitudes")
    coords = [p for p in map(_position, lons, lats) if p is not None]
    return None if len(coords) < 2 else _feature({"type": "LineString", "coordinates": coords}, props)


def feature_collection(features: list[dict | None]) -> dict:
    """A FeatureCollection of ``features``; None entries (skipped points and lines) are left out."""
    return {"type": "FeatureCollection", "features": [f for f in features if f is not None]}


def _round_coords(coords):
    if coords and isinstance(coords[0], list | tuple):
        return [_round_coords(c) for c in coords]
    return [round(float(c), COORD_DECIMALS) for c in coords]


def write_geojson(path: Path, collection: dict) -> Path:
    """Write ``collection`` atomically as compact JSON, coordinates rounded to 7 decimals."""
    out = dict(collection)
    out["features"] = []
    for feature in collection.get("features", []):
        geometry = feature.get("geometry")
        if geometry and "coordinates" in geometry:
            geometry = {**geometry, "coordinates": _round_coords(geometry["coordinates"])}
        out["features"].append({**feature, "geometry": geometry,
                                "properties": json_safe(feature.get("properties") or {})})
    text = json.dumps(json_safe(out), separators=(",", ":"), ensure_ascii=False, allow_nan=False)
    atomic_write_text(path, text + "\n")
    return Path(path)


def read_geojson(path: Path) -> dict:
    """A FeatureCollection read from ``path``; InputError if missing or not one."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: missing") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not readable JSON ({' '.join(str(exc).split())})") from None
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection" or not isinstance(
            data.get("features"), list):
        raise InputError(f"{path}: not a GeoJSON FeatureCollection")
    return data


def merge(paths: list[Path], extra_props: list[dict]) -> dict:
    """One FeatureCollection of the features of ``paths`` in order, each feature's properties
    updated with its file's ``extra_props`` entry (e.g. {"video": "a.mp4"})."""
    if len(paths) != len(extra_props):
        raise ValueError(f"{len(paths)} paths but {len(extra_props)} extra_props")
    features = []
    for path, extra in zip(paths, extra_props, strict=True):
        for feature in read_geojson(path)["features"]:
            features.append({**feature, "properties": {**(feature.get("properties") or {}), **json_safe(extra)}})
    return feature_collection(features)
