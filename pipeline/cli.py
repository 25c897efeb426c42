"""`pipeline VERB ...`: one module per verb, each adding its own subcommand.

Expected failures (bad config, bad input files) print one line and exit with status 2;
nothing is written before the inputs are validated.
"""

from __future__ import annotations

import argparse
import sys

import sim  # (MUJOCO_GL is read once, before mujoco is imported)
from features.video import VideoError
from pipeline import demo, features, generate, inspect_drive, score, train, validate
from pipeline.config import ConfigError
from pipeline.io import InputError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pipeline", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="verb", required=True)
    for module in (demo, generate, features, train, score, inspect_drive, validate):
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except (ConfigError, InputError, VideoError, sim.OutputError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
