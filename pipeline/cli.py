"""`pipeline VERB ...`: one module per verb, each adding its own subcommand.

Expected failures (bad config, bad input files) print one line and exit with status 2;
nothing is written before the inputs are validated. Only the chosen verb's module is
imported, so `pipeline score` does not load the simulator and `pipeline generate` does
not load torch.
"""

from __future__ import annotations

import argparse
import importlib
import sys

import sim  # (MUJOCO_GL is read once, before mujoco is imported)
from features.video import VideoError
from pipeline.config import ConfigError
from pipeline.executor import ExecutorError
from pipeline.io import InputError

VERBS = ("demo", "generate", "features", "train", "score", "inspect_drive", "validate")


def build_parser(verb: str | None = None) -> argparse.ArgumentParser:
    """The parser with every verb, or only ``verb``'s (its module alone is imported)."""
    parser = argparse.ArgumentParser(prog="pipeline", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="verb", required=True)
    for name in [verb] if verb else VERBS:
        importlib.import_module(f"pipeline.{name}").add_parser(sub)
    return parser


def _verb_module(argv: list[str]) -> str | None:
    first = argv[0] if argv else None
    name = "inspect_drive" if first == "inspect" else first
    return name if name in VERBS else None


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(_verb_module(argv)).parse_args(argv)
    try:
        return args.run(args)
    except (ConfigError, InputError, VideoError, ExecutorError, sim.OutputError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
