"""The example configs shipped in the package: loadable, equal to the defaults, and complete.

A new config field without a documented line in its example fails here.
"""

import dataclasses
import fnmatch
import re
import tomllib
import typing
from importlib import resources
from pathlib import Path

import pytest

from pipeline.bundle import Recipe, load_recipe
from pipeline.config import GenerateConfig, load_generate_config, to_dict
from pipeline.examples import EXAMPLES, example_config
from pipeline.features import FeaturesConfig, load_features_config

ROOT = Path(__file__).resolve().parents[1]
# name -> (the real loader, the default config, the table the fields sit under)
CASES = {
    "scenario": (load_generate_config, GenerateConfig(), ()),
    "features": (load_features_config, FeaturesConfig(), ()),
    "train": (load_recipe, Recipe(), ()),
}
RANGE = re.compile(r"\[\s*([-+0-9.eE]+)\s*,\s*([-+0-9.eE]+)\s*\]")


def leaves(cls: type, prefix: tuple[str, ...] = ()):
    """(path, field) of every non-dataclass field, walking nested config dataclasses."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        path = (*prefix, f.name)
        if dataclasses.is_dataclass(hints[f.name]):
            yield from leaves(hints[f.name], path)
        else:
            yield path, f


def field_lines(text: str) -> dict[tuple[str, ...], str]:
    """(table, ..., key) -> the comment on that key's line, for one-line `key = value  # ...`."""
    out, table = {}, ()
    for line in text.splitlines():
        if m := re.match(r"^\[([\w.]+)\]\s*$", line):
            table = tuple(m.group(1).split("."))
        elif m := re.match(r"^(\w+)\s*=", line):
            out[(*table, m.group(1))] = line.split("#", 1)[1] if "#" in line else ""
    return out


def test_the_examples_are_the_ones_tested():
    assert set(EXAMPLES) == set(CASES)


@pytest.mark.parametrize("name", EXAMPLES)
def test_example_loads_through_its_loader_and_equals_the_defaults(name, tmp_path):
    loader, default, _ = CASES[name]
    path = tmp_path / f"{name}.toml"
    path.write_text(example_config(name), encoding="utf-8")
    assert to_dict(loader(path)) == to_dict(default)


@pytest.mark.parametrize("name", EXAMPLES)
def test_every_field_is_set_and_commented_with_its_range(name):
    _, default, table = CASES[name]
    text = example_config(name)
    data = tomllib.loads(text)
    comments = field_lines(text)
    for path, f in leaves(type(default)):
        where = ".".join(path)
        node = data
        for key in (*table, *path):
            assert key in node, f"{name}.toml does not set {where}"
            node = node[key]
        comment = comments.get((*table, *path), "")
        assert comment.strip(), f"{name}.toml: {where} has no comment (units, allowed range)"
        if "range" in f.metadata:
            lo, hi = f.metadata["range"]
            found = [(float(a), float(b)) for a, b in RANGE.findall(comment)]
            assert (float(lo), float(hi)) in found, f"{name}.toml: {where} comment lacks its range [{lo}, {hi}]"
        for choice in f.metadata.get("choices", ()) + f.metadata.get("keys", ()):
            assert re.search(rf"\b{re.escape(choice)}\b", comment), f"{name}.toml: {where} comment lacks {choice}"


def test_leaf_walk_sees_nested_fields():
    paths = {p for p, _ in leaves(GenerateConfig)}
    assert ("sim", "lateral_stiffness") in paths and ("road", "defect_mix") in paths
    assert ("drive",) not in paths and ("drive", "speed_mps") in paths


@pytest.mark.parametrize("name", EXAMPLES)
def test_examples_are_package_data(name):
    res = resources.files("pipeline") / "configs" / f"{name}.toml"
    assert res.is_file()
    patterns = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["pipeline"]
    assert any(fnmatch.fnmatch(f"configs/{name}.toml", p) for p in patterns), "not in the wheel's package-data"


def test_no_stale_top_level_configs_folder():
    assert not (ROOT / "configs").exists()


def test_unknown_example_is_refused():
    with pytest.raises(ValueError, match="allowed: scenario, features, train"):
        example_config("nope")
