"""Command-line interface: ``mcstudy COMMAND SCENARIO [options]``.

Errors in input (scenario files, arguments) print one line on stderr and exit with
status 2; nothing is written.

Each command is a module of :mod:`mcstudy.cli` with ``register(subparsers)``; adding a
command is a new module and one entry in :data:`COMMANDS`.
"""

import argparse
import os
import signal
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
from mcstudy.cli.errors import (
    EXIT_INTERRUPTED,
    INTERRUPTS,
    debug_requested,
    guarded,
    worker_init,
)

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


#: where a KeyboardInterrupt is not raised but the signal delivered again a moment later:
#: inside numba's and llvmlite's compiling and cache loading (their ctypes callbacks and
#: finalizers print an exception and lose it) and inside any import (a C extension's
#: initialization turns it into an ImportError, and prints it)
_FRAGILE_FILES = ("<frozen importlib", "/numba/", "/llvmlite/")
_REDELIVER_S = 0.05
_PENDING = []                             # the timer of a signal delivered again
_RELAYING = []                            # SIGINT is blocked and relayed (console only)


def _fragile(frame):
    while frame is not None:
        name = frame.f_code.co_filename
        if frame.f_code.co_name == "__del__" or any(
                name.startswith(f) if f.startswith("<") else f in name for f in _FRAGILE_FILES):
            return True
        frame = frame.f_back
    return False


def _on_interrupt(signum, frame):
    """SIGINT: KeyboardInterrupt, unless it came inside an import or the engines' loading
    (:data:`_FRAGILE_FILES`); then the signal is sent again ``_REDELIVER_S`` later, so
    that a Ctrl-C while the engines load is the same one line and exit 130 as any other.
    A Ctrl-C after the first is ignored: the command is already ending on the first, and
    a second KeyboardInterrupt inside its clean-up (a thread pool's shutdown) would be a
    traceback."""
    if INTERRUPTS:
        return
    if _fragile(frame):
        import threading
        timer = threading.Timer(_REDELIVER_S, os.kill, (os.getpid(), signum))
        timer.daemon = True
        _PENDING[:] = [timer]
        timer.start()
        return
    INTERRUPTS.append(signum)
    raise KeyboardInterrupt


def main(argv=None, *, compile_first=False):
    """Run one command; every error is one line and an exit status (see
    :mod:`mcstudy.cli.errors`); ``--debug`` anywhere shows tracebacks instead.
    ``compile_first``: before the command, compile the numerical kernels if their cache
    is cold, saying so in one line (:func:`mcstudy.cli.warmup.ensure_compiled`)."""
    INTERRUPTS.clear()
    try:
        previous = signal.signal(signal.SIGINT, _on_interrupt)
    except ValueError:                    # not the main thread: as it is
        previous = None
    try:
        return _main(argv, compile_first)
    finally:
        if previous is not None:
            for timer in _PENDING:        # the command ended first: nothing to interrupt
                timer.cancel()
            signal.signal(signal.SIGINT, previous)


def console():
    """The ``mcstudy`` console script and ``python -m mcstudy``: :func:`main` on the
    process's arguments, whose exit status it returns to end the process.

    Before the command, a cold kernel cache is compiled, with one line on stderr
    (:func:`_compile_first`). A Ctrl-C that comes while this process sets up or ends,
    outside :func:`main`, is the same one line and exit 130.
    """
    from mcstudy.cli.errors import EXIT_INTERRUPTED, debug_requested, say
    try:
        _relay_interrupts()
        code = main(compile_first=_compile_first())
    except KeyboardInterrupt:     # a Ctrl-C before main's own handling, or after it
        if debug_requested(sys.argv[1:]):
            raise
        say("interrupted")
        return EXIT_INTERRUPTED
    return code


#: the signal that carries a Ctrl-C to the main thread (see :func:`_relay_interrupts`)
_RELAY_SIGNAL = getattr(signal, "SIGUSR2", None)


def _relay_interrupts():
    """Keep Ctrl-C away from every worker process, from its first instruction on.

    The terminal sends SIGINT to the whole process group, workers included; a worker
    still importing its modules would print a KeyboardInterrupt traceback before any
    initializer of its own could ignore the signal. So SIGINT is blocked in this
    process's main thread before any other thread or process exists: the block is
    inherited by every thread and by every process started from here (through fork
    and exec), and one thread of this process takes SIGINT with :func:`signal.sigwait`
    and sends :data:`_RELAY_SIGNAL` to the main thread, whose handler is
    :func:`_on_interrupt` (the signal interrupts a blocking wait there, as SIGINT
    would). Only in the command-line process (POSIX); :func:`main` called in another
    program leaves its signals alone."""
    import threading
    if _RELAY_SIGNAL is None or not hasattr(signal, "pthread_sigmask") or (
            threading.current_thread() is not threading.main_thread()):
        return
    main_thread = threading.get_ident()
    signal.signal(_RELAY_SIGNAL, lambda signum, frame: _on_interrupt(signal.SIGINT, frame))
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})

    def relay():
        while True:
            signal.sigwait({signal.SIGINT})
            signal.pthread_kill(main_thread, _RELAY_SIGNAL)
    threading.Thread(target=relay, daemon=True, name="mcstudy-ctrl-c").start()
    _RELAYING.append(True)


def _keep_interrupts_relayed():
    """Before the first worker process: start the standard library's resource tracker
    (which unblocks SIGINT in the thread that starts it, once) and block SIGINT again, so
    that the workers inherit the block of :func:`_relay_interrupts`."""
    if not _RELAYING:
        return
    from multiprocessing import resource_tracker
    resource_tracker.ensure_running()
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})


def _compile_first():
    """Whether :func:`console` compiles a cold kernel cache before the command: yes,
    unless ``MCSTUDY_COMPILE_FIRST=0`` or a test started the command (pytest's
    ``PYTEST_CURRENT_TEST``, which its subprocesses inherit): such a command compiles
    what it uses as it goes and prints nothing more, as the tests check its stderr."""
    return (os.environ.get("MCSTUDY_COMPILE_FIRST", "1") != "0"
            and "PYTEST_CURRENT_TEST" not in os.environ)


def _main(argv, compile_first=False):
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = debug_requested(argv)
    try:                                  # a Ctrl-C while the parser or joblib loads
        args = build_parser().parse_args(argv)
        _single_threaded_blas()
        if compile_first:
            _compile_if_cold(debug)
        threads_only = _threads_only(args)
        if not threads_only:
            from joblib import parallel_config
            _keep_interrupts_relayed()

    except KeyboardInterrupt:
        print("mcstudy: interrupted; nothing was written", file=sys.stderr)
        return EXIT_INTERRUPTED
    if threads_only:                        # no joblib worker process to configure
        return guarded(args.func, args, debug)
    with parallel_config(backend="loky", initializer=worker_init,    # no orphan workers
                         initargs=(os.getpid(),)):
        return guarded(args.func, args, debug)


def _compile_if_cold(debug):
    """The warm-up of a cold kernel cache (:mod:`mcstudy.cli.warmup`), before the command
    (its worker processes then load the kernels too). Should the warm-up itself fail,
    one line says so and the command compiles what it uses as it goes."""
    from mcstudy.cli.warmup import ensure_compiled
    try:
        ensure_compiled()
    except Exception as e:
        if debug:
            raise
        print(f"mcstudy: warning: compiling the kernels beforehand failed ({e}); the "
              "command compiles what it uses", file=sys.stderr)


#: commands that start no joblib worker process (the Monte Carlo of ``run`` and ``check``
#: runs on threads of this process with the local backend): they skip importing joblib
_THREADS_ONLY = ("run", "check", "analyze")


def _threads_only(args):
    return (getattr(args, "command", None) in _THREADS_ONLY
            and getattr(args, "backend", "local") == "local")


if __name__ == "__main__":
    sys.exit(console())
