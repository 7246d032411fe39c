"""Shared pieces of the command modules: argument types, exit codes, output checks.

A command lives in its own module of :mod:`mcstudy.cli` and exposes
``register(subparsers)``; :data:`mcstudy.cli.main.COMMANDS` lists them.
"""

import argparse

EXIT_INPUT = 2
EXIT_FAILED = 1


class _OnFirstUse:
    """A module imported when one of its attributes is first used, so that building the
    parser (``mcstudy --help``) loads no engine, numba or scipy."""

    def __init__(self, name):
        self._name = name

    def __getattr__(self, attr):
        import importlib
        return getattr(importlib.import_module(self._name), attr)


#: :mod:`mcstudy.studies.api`, imported on first use
api = _OnFirstUse("mcstudy.studies.api")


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


def source_list(text):
    """argparse type: ``KEY,KEY,...`` of ``[truth]`` source keys (at least one)."""
    from mcstudy.config.mismatch import SOURCES
    keys = [k.strip() for k in text.split(",") if k.strip()]
    bad = [k for k in keys if k not in SOURCES]
    if not keys or bad:
        raise argparse.ArgumentTypeError(
            f"unknown source {bad[0]!r}; choose from {', '.join(SOURCES)}" if bad
            else f"expected KEY,KEY,... (at least one source), got {text!r}")
    return keys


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
    (:func:`mcstudy.io.outdir.check_writable`)."""
    from mcstudy.io.outdir import check_writable
    check_writable(path, "output folder")


def add_scenario(p):
    """The positional scenario argument every command takes."""
    p.add_argument("scenario", help="scenario TOML file")


def add_json(p):
    """``--json``: one JSON object on stdout."""
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")


def add_jobs(p):
    """``--jobs``: parallel workers."""
    p.add_argument("--jobs", type=positive_int, default=1,
                   help="parallel workers (at most the cores)")
