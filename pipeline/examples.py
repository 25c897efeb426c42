"""The example configs shipped in the package: every field, its default, units and range.

``scenario`` is for `pipeline generate`, ``features`` for `pipeline features` and ``train``
for `pipeline train`; each is a valid ``--config`` as it stands.
"""

from __future__ import annotations

from importlib import resources

EXAMPLES = ("scenario", "features", "train")


def example_config(name: str) -> str:
    """The TOML text of the example config ``name`` (one of EXAMPLES)."""
    if name not in EXAMPLES:
        raise ValueError(f"unknown example config {name!r}; allowed: {', '.join(EXAMPLES)}")
    return (resources.files("pipeline") / "configs" / f"{name}.toml").read_text(encoding="utf-8")
