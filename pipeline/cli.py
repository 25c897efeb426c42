"""`pipeline VERB ...`: one module per verb, each adding its own subcommand.

Expected failures (bad config, bad input files, a file the OS refuses) print one line and
exit with status 2; nothing is written before the inputs are validated. Only the chosen
verb's module is imported, so `pipeline score` does not load the simulator and
`pipeline generate` does not load torch.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import os
import sys

import sim  # (MUJOCO_GL is read once, before mujoco is imported)
from features.video import VideoError
from pipeline.config import ConfigError
from pipeline.executor import ExecutorError
from pipeline.io import InputError
from pipeline.layout import package_version

VERBS = ("demo", "generate", "features", "train", "bundle", "export", "score", "evaluate", "inspect_drive", "validate")
QUIET_FLAGS = ("-q", "--quiet")

DESCRIPTION = "roadvib: simulated drives, camera-based road vibration, and a road-defect detector."

EPILOG = """\
examples:
  pipeline demo --out runs/demo                  # all four stages on a small default dataset
  pipeline generate --out data --drives 40 --seed 0 --config scenario.toml
  pipeline features --data data --workers 2 --report
  pipeline train --data data --out model
  pipeline bundle                                # build the default model from its recipe (~1.2 h on 2 cores)
  pipeline score drive.mp4 --out scored          # with the bundled model; --model model for your own
  pipeline evaluate data --model model --out eval # score every test drive, judged and sliced by factor
  pipeline validate data                         # files, schemas, manifest
  pipeline inspect data/drives/drive_00000       # one PNG of a drive
  pipeline -q features --data data               # no progress bars or tables

example configs, every field with its default, units and range (scenario, features, train):
  python -c "from pipeline.examples import example_config; print(example_config('scenario'))" > scenario.toml

`pipeline VERB --help` lists a verb's options and their defaults.
"""


class HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Descriptions and epilogs as written, and each option's default after its help,
    unless the default is None or the help already speaks of it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.default is None or "default" in text:
            return text
        return super()._get_help_string(action)


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line, ``error: <prog>: <why>``, exit 2."""

    def error(self, message: str):
        print(f"error: {self.prog}: {message} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


def build_parser(verb: str | None = None, verbs: tuple[str, ...] = VERBS) -> argparse.ArgumentParser:
    """The parser with every verb in ``verbs``, or only ``verb``'s (its module alone is imported).
    Every verb's parser shows its defaults (HelpFormatter) unless the verb picks its own."""
    parser = OneLineParser(prog="pipeline", description=DESCRIPTION, epilog=EPILOG,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"pipeline (roadvib) {package_version()}")
    parser.add_argument(*QUIET_FLAGS, dest="quiet", action="store_true",
                        help="no progress bars or tables; errors and warnings only (give it before the verb)")
    sub = parser.add_subparsers(dest="verb", required=True, metavar="VERB",
                                parser_class=functools.partial(OneLineParser, formatter_class=HelpFormatter))
    for name in [verb] if verb else verbs:
        importlib.import_module(f"pipeline.{name}").add_parser(sub)
    return parser


def _verb_index(argv: list[str]) -> int | None:
    """Where the verb is: the first word that is not an option (global options take no value)."""
    return next((i for i, a in enumerate(argv) if not a.startswith("-")), None)


def _verb_module(argv: list[str]) -> str | None:
    i = _verb_index(argv)
    first = argv[i] if i is not None else None
    name = "inspect_drive" if first == "inspect" else first
    return name if name in VERBS else None


def _quiet_requested(argv: list[str]) -> bool:
    i = _verb_index(argv)
    return any(a in QUIET_FLAGS for a in argv[:i])


def describe_os_error(exc: OSError) -> str:
    """``<filename>: <strerror>`` (both names for a failed rename or copy), or the message alone."""
    why = exc.strerror or str(exc) or type(exc).__name__
    names = [os.fsdecode(n) if isinstance(n, bytes) else str(n)
             for n in (exc.filename, exc.filename2) if n is not None]
    return f"{' -> '.join(names)}: {why}" if names else why


def run_verb(argv: list[str], quiet: bool) -> None:
    """Run one verb for a verb that chains others (demo, bundle); its error line is already
    printed, so stop the chain with its exit status."""
    rc = main((["--quiet"] if quiet else []) + argv)
    if rc != 0:
        raise SystemExit(rc)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if _quiet_requested(argv):
        # tqdm reads TQDM_DISABLE once, when it is imported: set it before any verb imports tqdm.
        os.environ["TQDM_DISABLE"] = "1"
    verb = _verb_module(argv)
    # `pipeline --version` needs no verb module (importing them all loads torch).
    verbs = () if "--version" in argv[:_verb_index(argv)] else VERBS
    args = build_parser(verb, verbs).parse_args(argv)
    try:
        return args.run(args)
    except (ConfigError, InputError, VideoError, ExecutorError, sim.OutputError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a user path the OS refuses: permissions, a folder, a full disk
        print(f"error: {describe_os_error(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
