"""Command-line interface: ``mcstudy COMMAND SCENARIO [options]``.

Errors in input (scenario files, arguments) print one line on stderr and exit with
status 2; nothing is written.

Each command is a module of :mod:`mcstudy.cli` with ``register(subparsers)``; adding a
command is a new module and one entry in :data:`COMMANDS`.
"""

import argparse
import os
import sys

from mcstudy import __version__
from mcstudy.cli import (
    analyze,
    design,
    flight,
    observability,
    records,
    report,
    run,
    schemes,
    sweep,
    tolerance,
)
from mcstudy.cli.common import EXIT_FAILED, EXIT_INPUT
from mcstudy.cli.errors import EXIT_INTERRUPTED, debug_requested, guarded

__all__ = ["COMMANDS", "EXIT_FAILED", "EXIT_INPUT", "build_parser", "main"]

#: The command modules, in the order ``mcstudy --help`` lists them.
COMMANDS = [analyze, report, schemes, sweep, design, flight, observability, run, tolerance,
            records]


class _Parser(argparse.ArgumentParser):
    """Argument parser whose errors are one line on stderr and exit status 2."""

    def error(self, message):
        self.exit(EXIT_INPUT, f"{self.prog}: error: {message}\n")


def build_parser():
    parser = _Parser(prog="mcstudy", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"mcstudy {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for command in COMMANDS:
        command.register(sub)
    return parser


def _single_threaded_blas():
    """--jobs is the parallelism: unless OPENBLAS_NUM_THREADS says otherwise, BLAS runs
    on one thread (its threads on the small matrices here only contend, ten times slower
    on a loaded machine, and change no result). The variable covers the BLAS libraries
    loaded from now on (scipy's), threadpoolctl the ones loaded already (numpy's)."""
    import os
    if "OPENBLAS_NUM_THREADS" in os.environ:
        return
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    from threadpoolctl import threadpool_limits
    threadpool_limits(limits=1, user_api="blas")


def main(argv=None):
    """Run one command; every error is one line and an exit status (see
    :mod:`mcstudy.cli.errors`); ``--debug`` anywhere shows tracebacks instead."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = debug_requested(argv)
    try:                                  # a Ctrl-C while the parser or joblib loads
        args = build_parser().parse_args(argv)
        _single_threaded_blas()
        from joblib import parallel_config

        from mcstudy.config.limits import die_with_parent
    except KeyboardInterrupt:
        print("mcstudy: interrupted; nothing was written", file=sys.stderr)
        return EXIT_INTERRUPTED
    with parallel_config(backend="loky", initializer=die_with_parent,    # no orphan workers
                         initargs=(os.getpid(),)):
        return guarded(args.func, args, debug)


if __name__ == "__main__":
    sys.exit(main())
