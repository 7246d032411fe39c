"""Apply the one-line mutants of the compiled kernels (:mod:`tests.mutants.kernels`) one
at a time to a copy of the tree, run each mutant's tests there and tabulate the verdicts.

``python -m tests.mutants.kernels`` (``--check`` only verifies the list; ``--only TEXT``
runs the mutants whose id contains TEXT). The copy is a temporary folder holding
``mcstudy/``, ``tests/``, ``scenarios/`` and ``pyproject.toml``; the tests run there with
``PYTHONPATH`` at the copy and ``NUMBA_CACHE_DIR`` at a folder of the copy, so the
checkout's sources and its cached kernels are never written.

numba's cache is keyed by a source file's modification time and size, and a cached
kernel holds the code of the kernels it calls from other modules without recording
them. So each mutant runs on its own copy of a cache warmed on the unmutated tree, with
the entries of the mutated module and of every module importing it (at module level,
transitively) removed; after the run the file gets its text and its modification time
back, which keeps the warm cache valid for the next mutant.
"""

import argparse
import ast
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
COPIED = ("mcstudy", "tests", "scenarios", "pyproject.toml")
IGNORED = shutil.ignore_patterns("__pycache__", "*.pyc", ".pytest_cache", ".hypothesis")
COMPILED_MARKS = ("numba.njit", "numba.jit", "@njit", "@jit", "guvectorize", "vectorize")


class MutantError(Exception):
    """A mutant of the list does not apply to the tree (its line is gone or ambiguous)."""


def _function_span(lines, name):
    """(first, last) line indices of the top-level function ``name`` and whether a
    compiling decorator sits on it."""
    tree = ast.parse("".join(lines))
    for node in tree.body:
        if isinstance(node, ast.FunctionDef) and node.name == name:
            first = min([node.lineno] + [d.lineno for d in node.decorator_list]) - 1
            decorators = "".join(lines[first:node.lineno - 1])
            compiled = any(mark in decorators for mark in COMPILED_MARKS)
            return first, node.end_lineno - 1, compiled
    raise MutantError(f"no top-level function {name!r}")


def locate(mutant, text):
    """Index of the one line of ``mutant.function`` whose stripped text is
    ``mutant.original``; raises :class:`MutantError` unless there is exactly one, or if
    the function is not compiled, or if the replacement is the same text."""
    lines = text.splitlines(keepends=True)
    first, last, compiled = _function_span(lines, mutant.function)
    if not compiled:
        raise MutantError(f"{mutant.id}: {mutant.function} is not a compiled kernel")
    if mutant.replacement.strip() == mutant.original.strip():
        raise MutantError(f"{mutant.id}: the replacement is the original")
    hits = [i for i in range(first, last + 1) if lines[i].strip() == mutant.original.strip()]
    if len(hits) != 1:
        raise MutantError(f"{mutant.id}: {len(hits)} lines of {mutant.file}:{mutant.function} "
                          f"read {mutant.original.strip()!r} (expected exactly one)")
    return hits[0]


def mutated_text(mutant, text):
    """``text`` with the mutant's line replaced (its indentation kept)."""
    lines = text.splitlines(keepends=True)
    i = locate(mutant, text)
    line = lines[i]
    indent = line[:len(line) - len(line.lstrip())]
    ending = "\n" if line.endswith("\n") else ""
    lines[i] = indent + mutant.replacement.strip() + ending
    return "".join(lines)


def check_all(mutants, root=ROOT):
    """Every mutant applies to the tree at ``root`` and the ids are distinct; returns the
    list of problems (empty when all is well)."""
    problems, seen = [], set()
    for m in mutants:
        if m.id in seen:
            problems.append(f"{m.id}: duplicate id")
        seen.add(m.id)
        try:
            compile(mutated_text(m, (root / m.file).read_text()), m.file, "exec")
        except (MutantError, SyntaxError, OSError) as exc:
            problems.append(f"{m.id}: {exc}")
        if not m.tests:
            problems.append(f"{m.id}: no tests")
    return problems


def _module_name(path):
    return ".".join(path.with_suffix("").parts)


def importers(root, module):
    """``module`` and every module of the package importing it at module level,
    transitively (their compiled kernels may hold its code)."""
    edges = defaultdict(set)          # imported -> importers
    for path in (root / "mcstudy").rglob("*.py"):
        rel = path.relative_to(root)
        name = _module_name(rel)
        for node in ast.parse(path.read_text()).body:
            targets = []
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            for t in targets:
                if t.startswith("mcstudy"):
                    edges[t].add(name)
    out, todo = {module}, [module]
    while todo:
        for imp in edges[todo.pop()]:
            if imp not in out:
                out.add(imp)
                todo.append(imp)
    return out


def _drop_cache_entries(cache, modules):
    """Remove the cache files of ``modules``: numba names them ``<file stem>.<function>-
    <line>.<python>.nb[ic]`` in a folder ``<source folder name>_<hash of its path>``."""
    keys = {(m.split(".")[-2], m.split(".")[-1]) for m in modules if m.count(".") >= 1}
    for f in cache.rglob("*.nb[ic]"):
        folder = f.parent.name.rsplit("_", 1)[0]
        if (folder, f.name.split(".", 1)[0]) in keys:
            f.unlink()


def _run(cmd, cwd, env, timeout):
    """(return code or 'timeout', seconds, output tail)."""
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout)
        code = proc.returncode
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        code = "timeout"
    return code, time.monotonic() - t0, (out or "")[-2000:]


def _pytest(tests):
    # the project's addopts start two xdist workers: replaced, one process per mutant
    return [sys.executable, "-m", "pytest", "-o", "addopts=", "-m", "not slow", "-p", "no:xdist",
            "-p", "no:cacheprovider", "-x", "-q", "--no-header", *tests]


def run(mutants, workdir, log=print, timeout_factor=4.0, min_timeout=180.0, save=None):
    """Run every mutant; returns a list of result dicts (also given to ``save`` after
    each mutant)."""
    work = Path(workdir)
    tree = work / "tree"
    for name in COPIED:       # copy2 keeps the modification times: a warm cache stays valid
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, tree / name, ignore=IGNORED, dirs_exist_ok=True)
        else:
            tree.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, tree / name)
    warm = work / "cache-warm"
    env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_DIR=str(warm),
               PYTHONDONTWRITEBYTECODE="1")
    env.pop("PYTEST_ADDOPTS", None)
    where = subprocess.run([sys.executable, "-c", "import mcstudy; print(mcstudy.__file__)"],
                           cwd=tree, env=env, capture_output=True, text=True).stdout.strip()
    if not Path(where).is_relative_to(tree):
        raise MutantError(f"the tests would import mcstudy from {where}, not the copy")
    # the unmutated tree: every mutant's tests must pass (or nothing is measured), and
    # the kernels they compile are cached once
    groups = sorted({m.tests for m in mutants})
    baseline = {}
    for tests in groups:
        code, secs, out = _run(_pytest(tests), tree, env, timeout=3600)
        log(f"baseline {' '.join(tests)}: exit {code}, {secs:.0f} s")
        if code != 0:
            raise MutantError(f"the unmutated tree fails {tests}:\n{out}")
        baseline[tests] = secs
    results = []
    for n, m in enumerate(mutants, 1):
        path = tree / m.file
        text = path.read_text()
        st = os.stat(path)
        cache = work / "cache-mutant"
        shutil.rmtree(cache, ignore_errors=True)
        shutil.copytree(warm, cache)
        _drop_cache_entries(cache, importers(tree, _module_name(Path(m.file))))
        try:
            path.write_text(mutated_text(m, text))
            timeout = max(min_timeout, timeout_factor * baseline[m.tests])
            code, secs, out = _run(_pytest(m.tests), tree, dict(env, NUMBA_CACHE_DIR=str(cache)),
                                   timeout)
        finally:
            path.write_text(text)
            os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
        if code == "timeout":
            verdict = "timeout"
        elif code == 1:
            verdict = "killed"
        elif code == 0:
            verdict = "equivalent" if m.equivalent else "survived"
        else:                                   # a crash, an error in collection
            verdict = f"error {code}"
        results.append(dict(id=m.id, file=m.file, function=m.function, verdict=verdict,
                            seconds=round(secs, 1), tests=list(m.tests),
                            equivalent=m.equivalent, tail=out[-600:] if verdict not in (
                                "killed", "timeout") else ""))
        log(f"[{n}/{len(mutants)}] {m.id}: {verdict} ({secs:.0f} s)")
        if save is not None:
            save(results)
    shutil.rmtree(work / "cache-mutant", ignore_errors=True)
    return results


def table(results):
    """Per-module counts: killed (a failing test, or a timeout) / total and the score."""
    rows = defaultdict(lambda: defaultdict(int))
    for r in results:
        rows[r["file"]][r["verdict"].split()[0]] += 1
    lines = ["| module | mutants | killed | timeout | survived | equivalent | error | killed / all "
             "| killed / non-equivalent |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    tot = defaultdict(int)
    for f in sorted(rows):
        c = rows[f]
        for k, v in c.items():
            tot[k] += v
        lines.append(_row(f, c))
    lines.append(_row("all", tot))
    return "\n".join(lines)


def _row(name, c):
    n = sum(c.values())
    killed = c["killed"] + c["timeout"]
    live = n - c["equivalent"]
    score = f"{killed}/{live} = {killed / live:.1%}" if live else "-"
    return (f"| {name} | {n} | {c['killed']} | {c['timeout']} | {c['survived']} | "
            f"{c['equivalent']} | {c['error']} | {killed}/{n} = {killed / max(n, 1):.1%} | "
            f"{score} |")


def main(mutants, argv=None):
    p = argparse.ArgumentParser(prog="python -m tests.mutants.kernels", description=__doc__)
    p.add_argument("--check", action="store_true", help="only check that every mutant applies")
    p.add_argument("--only", action="append", default=[],
                   help="run the mutants whose id contains this text (repeatable)")
    p.add_argument("--json", type=Path, help="write the results here")
    p.add_argument("--timeout", type=float, default=180.0,
                   help="least seconds a mutant's tests may take (else 4 x the unmutated "
                   "run's time) before the mutant counts as killed by a timeout")
    p.add_argument("--workdir", type=Path,
                   help="work in this folder and keep it (its copy and warm cache are reused "
                   "by the next run with the same folder); default: a temporary folder")
    args = p.parse_args(argv)
    # a terminated run still puts the mutated line back (the finally clauses run)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    problems = check_all(mutants)
    if problems:
        print("\n".join(problems), file=sys.stderr)
        return 2
    print(f"{len(mutants)} mutants apply to the tree")
    if args.check:
        return 0
    chosen = [m for m in mutants if not args.only or any(o in m.id for o in args.only)]
    work = args.workdir or tempfile.mkdtemp(prefix="kernel-mutants-")
    try:
        save = None if args.json is None else (
            lambda res: args.json.write_text(json.dumps(res, indent=1) + "\n"))
        results = run(chosen, work, log=lambda s: print(s, flush=True), save=save,
                      min_timeout=args.timeout)
    finally:
        if args.workdir is None:
            shutil.rmtree(work, ignore_errors=True)
    print(table(results))
    for r in results:
        if r["verdict"] not in ("killed", "timeout", "equivalent"):
            print(f"{r['verdict']}: {r['id']} ({r['file']}:{r['function']})\n{r['tail']}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1) + "\n")
    return 1 if any(r["verdict"] in ("survived",) or r["verdict"].startswith("error")
                    for r in results) else 0
