"""GeoJSON features: [lon, lat] order, JSON-safe properties, atomic writes, merging."""

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.geojson import feature_collection, json_safe, line, merge, point, read_geojson, write_geojson
from pipeline.io import InputError


def test_point_is_lon_lat_and_properties_are_json_safe():
    f = point(np.float64(13.4), np.float32(52.5), {"severity_cm": np.float32(2.5), "n": np.int64(3),
                                                   "nan": float("nan"), "ok": np.bool_(True),
                                                   "arr": np.array([1.0, np.nan]), "video": Path("a.mp4")})
    assert f["type"] == "Feature" and f["geometry"]["type"] == "Point"
    assert f["geometry"]["coordinates"] == [13.4, pytest.approx(52.5)]
    props = f["properties"]
    assert props == {"severity_cm": 2.5, "n": 3, "nan": None, "ok": True, "arr": [1.0, None], "video": "a.mp4"}
    assert type(props["n"]) is int and type(props["ok"]) is bool
    json.dumps(f, allow_nan=False)  # would raise on NaN or numpy types


def test_nan_points_are_skipped_and_lines_drop_unknown_positions():
    assert point(float("nan"), 1.0, {}) is None and point(1.0, None, {}) is None
    f = line([1.0, np.nan, 2.0, 3.0, None], [10.0, 11.0, 12.0, np.nan, 14.0], {"kind": "track"})
    assert f["geometry"] == {"type": "LineString", "coordinates": [[1.0, 10.0], [2.0, 12.0]]}
    assert line([1.0, np.nan], [1.0, 2.0], {}) is None  # one position is not a line
    fc = feature_collection([point(1.0, 2.0, {}), None, f])
    assert fc["type"] == "FeatureCollection" and len(fc["features"]) == 2
    with pytest.raises(ValueError):
        line([1.0], [1.0, 2.0], {})
    with pytest.raises(TypeError):
        json_safe({"x": object()})


def test_write_round_trips_with_7_decimals(tmp_path):
    fc = feature_collection([point(7.123456789, -45.987654321, {"t_s": np.float64(1.25), "label": "bump"}),
                             line(np.array([0.1, 0.2]), np.array([0.3, 0.4]), {})])
    path = write_geojson(tmp_path / "events.geojson", fc)
    text = path.read_text()
    assert "\n" not in text.rstrip("\n") and " " not in text  # compact
    back = json.loads(text)
    assert back["features"][0]["geometry"]["coordinates"] == [7.1234568, -45.9876543]
    assert back["features"][0]["properties"] == {"t_s": 1.25, "label": "bump"}
    assert back["features"][1]["geometry"]["coordinates"] == [[0.1, 0.3], [0.2, 0.4]]
    assert read_geojson(path) == back
    assert [p.name for p in tmp_path.iterdir()] == ["events.geojson"]  # no temporaries left


def test_merge_adds_each_files_props(tmp_path):
    a = write_geojson(tmp_path / "a.geojson", feature_collection([point(1, 2, {"label": "bump"}),
                                                                    point(3, 4, {"label": "pothole"})]))
    b = write_geojson(tmp_path / "b.geojson", feature_collection([point(5, 6, {"label": "rough", "video": "x"})]))
    merged = merge([a, b], [{"video": "a.mp4"}, {"video": "b.mp4", "car": np.int32(2)}])
    assert [f["properties"] for f in merged["features"]] == [
        {"label": "bump", "video": "a.mp4"}, {"label": "pothole", "video": "a.mp4"},
        {"label": "rough", "video": "b.mp4", "car": 2}]
    assert [f["geometry"]["coordinates"] for f in merged["features"]] == [[1, 2], [3, 4], [5, 6]]
    assert json.loads(json.dumps(merged)) == merged
    with pytest.raises(ValueError):
        merge([a, b], [{}])


@pytest.mark.parametrize("content", [None, "{not json", '{"type": "Feature"}'])
def test_merge_refuses_bad_files(tmp_path, content):
    path = tmp_path / "bad.geojson"
    if content is not None:
        path.write_text(content)
    with pytest.raises(InputError) as info:
        merge([path], [{}])
    assert str(info.value).startswith(f"{path}: ") and "\n" not in str(info.value)
