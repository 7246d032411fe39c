"""The one error path of the command line.

Every exception a command raises ends here and becomes one line on stderr:

- bad input (:class:`ScenarioError`, and what argparse rejects): exit 2;
- a numerical failure (:class:`NumericalHealthError`, overflow, a singular matrix):
  exit 1, with the step and the quantity the message names;
- Ctrl-C: exit 130, with where the finished work is kept (see :func:`interrupted`);
- anything else (a bug, a full disk, memory): exit 1 with the exception's kind.

No traceback reaches the user unless ``--debug`` is given (anywhere on the command
line) or ``MCSTUDY_DEBUG=1``. Warnings of the libraries (numpy, scipy, statsmodels,
pandas) become one plain line each, once per message, and their deprecation notices,
which are not the user's concern, are not shown (:func:`plain_warnings`); worker
processes do the same and leave Ctrl-C to the main process (:func:`worker_init`).
"""

import contextlib
import os
import sys
import warnings

from mcstudy.config.scenario import ScenarioError

EXIT_INPUT = 2
EXIT_FAILED = 1
EXIT_INTERRUPTED = 130
#: the Ctrl-C of the running command, once it has been turned into KeyboardInterrupt
#: (by :func:`mcstudy.cli.main._on_interrupt`): what fails after it is its consequence
INTERRUPTS = []


class Interrupted(Exception):
    """Ctrl-C, with a note on where the finished work is kept."""

    def __init__(self, where=""):
        super().__init__(where)
        self.where = where


def one_line(text, limit=2000):
    """``text`` on one line (line breaks shown as ``\\n``), cut to ``limit`` characters."""
    text = str(text).replace("\r", "\\r").replace("\n", "\\n")
    return text if len(text) <= limit else text[:limit] + "..."


def debug_requested(argv):
    """True (and ``--debug`` removed from ``argv``, in place) when asked for tracebacks."""
    found = "--debug" in argv
    while "--debug" in argv:
        argv.remove("--debug")
    return found or os.environ.get("MCSTUDY_DEBUG", "") not in ("", "0")


def say(text):
    try:
        print(f"mcstudy: {one_line(text)}", file=sys.stderr)
    except (OSError, ValueError):       # stderr closed
        pass


#: warnings about the libraries' own future, not about the user's input
_NOT_SHOWN = (DeprecationWarning, PendingDeprecationWarning, FutureWarning)


def _show_warning(seen):
    def show(message, category, filename, lineno, file=None, line=None):
        text = one_line(message, 300)
        if (category, text) in seen:
            return
        seen.add((category, text))
        module = os.path.basename(os.path.dirname(filename)) if "site-packages" in str(
            filename) else ""
        origin = f" (from {module})" if module and module != "mcstudy" else ""
        say(f"warning: {text}{origin}")
    return show


def _route_warnings():
    """Install the plain warning line and the filters of :func:`plain_warnings` (the
    caller saves and restores the previous state)."""
    for category in _NOT_SHOWN:
        warnings.filterwarnings("ignore", category=category)
    warnings.showwarning = _show_warning(set())


@contextlib.contextmanager
def plain_warnings():
    """Within: each warning is one line ``mcstudy: warning: MESSAGE (from LIBRARY)`` on
    stderr, once per message; deprecation and future notices are not shown. Filters
    that turn a warning into an error (a test's) stay in force."""
    with warnings.catch_warnings():
        _route_warnings()
        yield


def worker_init(parent=None):
    """Initializer of worker processes: Ctrl-C is the main process's (the terminal sends
    SIGINT to the whole process group; the worker ignores it and the main process shuts
    the pool down), warnings are plain lines (:func:`plain_warnings`), and the worker
    ends with its parent (:func:`mcstudy.config.limits.die_with_parent`)."""
    import signal

    from mcstudy.config.limits import die_with_parent
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _route_warnings()
    die_with_parent(parent)


def guarded(func, args, debug=False):
    """Run ``func(args)`` and turn every exception into one line and an exit status.
    (Nothing is imported before the ``try``: a Ctrl-C while the engines load is caught
    too.)"""
    try:
        from mcstudy.config import budget
        budget.forget()
        if debug:
            return func(args)
        with plain_warnings():
            return func(args)
    except SystemExit:
        raise
    except ScenarioError as e:
        if debug:
            raise
        say(f"error: {e}")
        return EXIT_INPUT
    except BrokenPipeError:               # output piped into `head` and the like
        try:
            sys.stdout = open(os.devnull, "w")
            sys.stderr.close()
        except OSError:
            pass
        return 0
    except KeyboardInterrupt:
        if debug:
            raise
        say("interrupted")
        return EXIT_INTERRUPTED
    except Interrupted as e:
        if debug:
            raise
        say(f"interrupted{'; ' + e.where if e.where else ''}")
        return EXIT_INTERRUPTED
    except (ArithmeticError, _linalg_error()) as e:
        if debug:
            raise
        # mcstudy.estimation.kalman.NumericalHealthError (an ArithmeticError) names the
        # step and the quantity itself; matched by name so that numba is not imported here
        named = type(e).__name__ == "NumericalHealthError"
        say(f"error: numerical failure: {e}" if named else
            f"error: numerical failure: {type(e).__name__}: {e}")
        return EXIT_FAILED
    except MemoryError:
        if debug:
            raise
        from mcstudy.config.budget import CHECKED
        say(out_of_memory(CHECKED))
        return EXIT_FAILED
    except RecursionError:
        if debug:
            raise
        say("error: input nested too deeply")
        return EXIT_INPUT
    except OSError as e:
        if debug:
            raise
        where = f" {e.filename}" if getattr(e, "filename", None) else ""
        say(f"error: cannot complete:{where} {e.strerror or e}")
        return EXIT_FAILED
    except Exception as e:                # noqa: BLE001 - the last line of defence
        if debug:
            raise
        if INTERRUPTS:                    # (a thread pool stopped halfway by the Ctrl-C)
            say("interrupted")
            return EXIT_INTERRUPTED
        say(f"error: internal error: {type(e).__name__}: {e} (rerun with --debug for the "
            "traceback and please report it)")
        return EXIT_FAILED


def out_of_memory(checked):
    """The out-of-memory message: it names the memory budget only when one was checked
    before this command's work (``checked``: :data:`mcstudy.config.budget.CHECKED`)."""
    if not checked:
        return "error: out of memory; use a smaller input"
    est = max(checked, key=lambda e: e.memory_bytes)
    top = max(est.parts, key=lambda p: p.memory, default=None)
    key = f" (mostly {top.key})" if top is not None and top.memory > 0 else ""
    return (f"error: out of memory, though the work was estimated at "
            f"{est.memory_bytes / 2**30:.2g} GiB{key}; lower that size or --jobs, or "
            "lower MCSTUDY_MAX_MEMORY_GB (the budget checked before the work) to what this "
            "machine has free")


def _linalg_error():
    import numpy as np
    return np.linalg.LinAlgError


# --- argument types and checks the commands share (input: exit 2, one line) -----------

def bounded_float(low, high, *, low_open=False, what="a number"):
    """argparse type: a finite float in ``low..high`` (``low`` excluded if ``low_open``)."""
    import argparse
    import math

    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        ok = math.isfinite(value) and (value > low if low_open else value >= low) and (
            value <= high)
        if not ok:
            bound = f"{'above' if low_open else 'at least'} {low:g} and at most {high:g}"
            raise argparse.ArgumentTypeError(f"expected {what} {bound}, got {text!r}")
        return value
    return parse


def bounded_int(low, high, what="a whole number"):
    """argparse type: a whole number in ``low..high``."""
    import argparse

    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"expected {what} in {low}..{high}, got {text!r}")
        return value
    return parse


def bounded_list(low, high, kind=float, *, low_open=False, what="values"):
    """argparse type: comma-separated finite numbers in ``low..high``."""
    import argparse
    import math

    def parse(text):
        try:
            values = [kind(v) for v in text.split(",") if v.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected comma-separated numbers, got {text!r}") from None
        if not values:
            raise argparse.ArgumentTypeError("expected at least one value")
        for v in values:
            if not (math.isfinite(v) and (v > low if low_open else v >= low) and v <= high):
                raise argparse.ArgumentTypeError(
                    f"expected {what} {'above' if low_open else 'from'} {low:g} "
                    f"{'and at most' if low_open else 'to'} {high:g}, got {v!r}")
        if len(values) > 1000:
            raise argparse.ArgumentTypeError("at most 1000 values")
        return values
    return parse


def cap_jobs(args, seeds=0, chunk_size=1, points=None):
    """Cap ``args.jobs`` at the chunks (or ``points``) and the cores, in place."""
    from mcstudy.config.budget import workers
    from mcstudy.config.limits import capped_jobs
    if not hasattr(args, "jobs"):
        return 1
    if points is not None:
        args.jobs = workers(args.jobs, max(1, points))
    else:
        args.jobs = capped_jobs(args.jobs, seeds, chunk_size)
    return args.jobs


def check_scheduler(address, timeout_s=10.0):
    """Refuse, within ``timeout_s``, a Dask scheduler address that does not answer (asks
    the scheduler for its identity over one connection, under a hard deadline)."""
    import asyncio
    try:
        from distributed.core import rpc
    except ImportError:
        raise ScenarioError("--backend dask needs the `distributed` package "
                            "(pip install 'mcstudy[cluster]')") from None

    async def identity():
        r = rpc(address, timeout=timeout_s)
        try:
            return await r.identity()
        finally:
            await r.close_rpc()

    try:
        asyncio.run(asyncio.wait_for(identity(), timeout_s))
    except (asyncio.TimeoutError, TimeoutError):
        raise ScenarioError(f"--scheduler {address}: no Dask scheduler answered within "
                            f"{timeout_s:g} s") from None
    except Exception as e:                # noqa: BLE001 - refused, bad address, protocol
        raise ScenarioError(f"--scheduler {address}: no Dask scheduler answers there "
                            f"({type(e).__name__}: {one_line(e, 200)})") from None


def out_path(text, default, flag="--out"):
    """The output path a flag gives (refusing an empty one), or ``default``."""
    from pathlib import Path
    if text is None:
        return Path(default)
    if not text.strip():
        raise ScenarioError(f"{flag} {text!r}: empty path (give a folder; `.` is the current "
                            "one)" if flag == "--out" else f"{flag} {text!r}: empty path")
    if "\0" in text:
        raise ScenarioError(f"{flag} {text!r}: the path contains a NUL character")
    return Path(text)
