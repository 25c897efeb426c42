"""The README keeps its promises: every registry column, info.json and model-card field is
documented; every ```python block runs as written; every `pipeline ...` command in a
```bash block uses a real verb and real flags; the quick start is the one CI runs.

Conventions for README authors: a ```python block must be self-contained (it runs with
exec in a fresh namespace, in an empty temporary working directory); ```bash blocks are
not run, but their `pipeline` commands are checked against `pipeline VERB --help`.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
from pathlib import Path

import pytest

from pipeline import layout
from pipeline.card import ModelCard, TrainingData
from pipeline.cli import QUIET_FLAGS, build_parser
from pipeline.dataset import InfoJson

ROOT = Path(__file__).resolve().parents[1]
TEXT = (ROOT / "README.md").read_text(encoding="utf-8")
FENCE = re.compile(r"^```(\w*)[ \t]*\n(.*?)^```[ \t]*$", re.S | re.M)
ARTIFACTS = [v for v in vars(layout).values() if isinstance(v, layout.Artifact)]
INSTALL = ("python3 -m venv .venv && . .venv/bin/activate && pip install -e '.[dev,onnx]' && "
           "pipeline demo --out runs/demo")
CPU_TORCH = "--index-url https://download.pytorch.org/whl/cpu"


def blocks(lang: str) -> list[str]:
    return [body for tag, body in FENCE.findall(TEXT) if tag == lang]


def inline_code() -> list[str]:
    """The `...` spans of the README outside fenced blocks."""
    return re.findall(r"`([^`\n]+)`", FENCE.sub("", TEXT))


def documented_names() -> set[str]:
    return {word for span in inline_code() for word in re.findall(r"[A-Za-z_][A-Za-z0-9_]*", span)}


def test_fences_are_balanced():
    assert TEXT.count("```") % 2 == 0
    assert len(FENCE.findall(TEXT)) * 2 == len(re.findall(r"^```", TEXT, re.M))


def test_the_registry_is_found():
    # Guard the iteration itself: a rename in layout must not make the column test vacuous.
    names = {a.name for a in ARTIFACTS}
    assert {"drives", "imu", "truth", "events", "segments", "road", "motion", "accel", "windows",
            "score_accel", "score_steps", "score_events"} <= names


def test_every_registry_column_is_documented():
    names = documented_names()
    missing = {a.name: [c for c, _ in a.columns if c not in names] for a in ARTIFACTS}
    missing = {k: v for k, v in missing.items() if v}
    assert not missing, f"columns without a `name` in README.md: {missing}"


def test_every_schema_version_is_documented():
    spans = set(inline_code())
    missing = sorted({a.schema for a in ARTIFACTS if a.schema and a.schema not in spans})
    assert not missing, f"schema strings not in README.md: {missing}"
    assert layout.DATASET_FORMAT in spans


@pytest.mark.parametrize("cls", [InfoJson, ModelCard, TrainingData], ids=lambda c: c.__name__)
def test_every_info_and_card_field_is_documented(cls):
    names = documented_names()
    missing = [f.name for f in dataclasses.fields(cls) if f.name not in names]
    assert not missing, f"{cls.__name__} fields not in README.md: {missing}"


PYTHON = blocks("python")


def test_required_examples_are_there():
    code = "\n".join(PYTHON)
    for needle in ('video_motion("', "acceleration(", "Dataset.open(", 'example_config("scenario")'):
        assert needle in code, needle


@pytest.mark.parametrize("code", PYTHON, ids=[f"python{i}" for i in range(len(PYTHON))])
def test_python_example_runs_as_written(code, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md", "exec"), {"__name__": "__readme__"})


def commands() -> list[str]:
    """Every `pipeline ...` command of the ```bash blocks (continuations joined, comments
    dropped, split at && and ;)."""
    found = []
    for body in blocks("bash"):
        for line in body.replace("\\\n", " ").splitlines():
            line = re.sub(r"\s#.*$", "", line)
            for part in re.split(r"&&|;", line):
                part = part.strip()
                if part.startswith("pipeline ") or part == "pipeline":
                    found.append(part)
    return found


def subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


FLAG = re.compile(r"(?<![\w/.-])(--?[A-Za-z][\w-]*)")


def _has_option(help_text: str, flag: str) -> bool:
    return re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", help_text) is not None


def command_problems(cmd: str, parser: argparse.ArgumentParser) -> tuple[str | None, list[str]]:
    """(verb, problems) of one `pipeline ...` command: global options must be `pipeline`'s
    and come before the verb; the verb must exist; every flag after it must be in its help."""
    verbs = subparsers(parser)
    words = cmd.split()[1:]
    i = next((k for k, w in enumerate(words) if not w.startswith("-")), len(words))
    problems = [f"{cmd}: {flag} is not an option of `pipeline`"
                for flag in words[:i] if not _has_option(parser.format_help(), flag)]
    if i == len(words):
        return None, problems
    verb = words[i]
    if verb not in verbs:
        return None, [*problems, f"{cmd}: no verb {verb!r}"]
    for flag in FLAG.findall(" ".join(words[i + 1:])):
        if flag in QUIET_FLAGS:
            problems.append(f"{cmd}: {flag} must come before the verb")
        elif not _has_option(verbs[verb].format_help(), flag):
            problems.append(f"{cmd}: {flag} is not in `pipeline {verb} --help`")
    return verb, problems


@pytest.fixture(scope="module")
def parser():
    return build_parser()


def test_every_shell_command_uses_real_verbs_and_flags(parser):
    seen, problems = set(), []
    for cmd in commands():
        verb, found = command_problems(cmd, parser)
        seen |= {verb} - {None}
        problems += found
    assert not problems, "\n".join(problems)
    missing = set(subparsers(parser)) - seen
    assert not missing, f"verbs with no example command: {sorted(missing)}"


@pytest.mark.parametrize("cmd, needle", [
    ("pipeline score v.mp4 --model m --out o --frame-rate 30", "--frame-rate is not in `pipeline score --help`"),
    ("pipeline features -q --data d", "-q must come before the verb"),
    ("pipeline --loud features --data d", "--loud is not an option of `pipeline`"),
    ("pipeline judge --data d", "no verb 'judge'"),
    ("pipeline train --data d --out m --met dis", "--met is not in"),  # no prefix matching
])
def test_the_command_check_catches_wrong_commands(parser, cmd, needle):
    _, problems = command_problems(cmd, parser)
    assert any(needle in p for p in problems), problems


def test_the_column_check_sees_only_inline_code():
    names = documented_names()
    assert "cam_acc_z" in names and "no_such_column_xyz" not in names
    assert "warpAffine" in TEXT and "warpAffine" not in names  # a word in a fenced block only does not count


def test_quick_start_is_the_one_ci_runs():
    bash = blocks("bash")
    assert bash[0].strip() == INSTALL
    assert bash[1].strip() == "python -m pytest -q"
    cpu = next(b for b in bash if CPU_TORCH in b)
    assert cpu.index(CPU_TORCH) < cpu.index("pip install -e '.[dev]'")  # torch first, then roadvib
    ci = (ROOT / ".ci" / "run").read_text()
    assert "pip install -q -e '.[dev,onnx]'" in ci and "python -m pytest -q" in ci
    assert "`.ci/run`" in TEXT


def test_version_and_defaults_quoted_are_current():
    assert f"pipeline (roadvib) {layout.package_version()}" in TEXT
    from sim.video import DEFAULT_CODEC

    assert f"| `{DEFAULT_CODEC}` (default)" in TEXT
