"""Shared pieces of the command modules: argument types, exit codes, output checks.

A command lives in its own module of :mod:`mcstudy.cli` and exposes
``register(subparsers)``; :data:`mcstudy.cli.main.COMMANDS` lists them.
"""

import argparse
from pathlib import Path

from mcstudy.config.scenario import ScenarioError

EXIT_INPUT = 2
EXIT_FAILED = 1


def positive_int(text):
    """argparse type: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive whole number, got {text!r}")
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive whole number, got {text!r}")
    return value


def number_list(text, kind=float):
    """argparse type: comma-separated numbers (at least one)."""
    try:
        values = [kind(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}")
    if not values:
        raise argparse.ArgumentTypeError("expected at least one value")
    return values


def set_arg(text):
    """argparse type: ``KEY=V1,V2,...`` (numbers: int where they parse as int)."""
    key, sep, vals = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=V1,V2,..., got {text!r}")

    def num(v):
        try:
            return int(v)
        except ValueError:
            return float(v)
    return key.strip(), number_list(vals, num)


def writable_parent(path):
    """Refuse an output folder that cannot be created or written, before computing
    (by really creating and removing a temporary folder where it would go)."""
    import tempfile
    p = Path(path).resolve()
    probe = p
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise ScenarioError(f"{path}: output path is inside a file, not a folder")
    try:
        Path(tempfile.mkdtemp(prefix=".mcstudy-probe-", dir=probe)).rmdir()
    except OSError as e:
        raise ScenarioError(f"{path}: output folder is not writable ({e.strerror})") from None


def add_scenario(p):
    """The positional scenario argument every command takes."""
    p.add_argument("scenario", help="scenario TOML file")


def add_json(p):
    """``--json``: one JSON object on stdout."""
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")


def add_jobs(p):
    """``--jobs``: worker processes."""
    p.add_argument("--jobs", type=positive_int, default=1, help="worker processes")
