"""Where a report's numbers came from: code version and revision, scenario file and
hash, seeds, worker processes, cache key, platform and library versions, and the wall
time of each step."""

import hashlib
import platform
from datetime import datetime, timezone
from pathlib import Path

import pandas as pd

from mcstudy import __version__
from mcstudy.studies.cache import git_revision

__all__ = ["dependency_versions", "file_sha256", "git_revision", "provenance_frames",
           "provenance_parts"]


def dependency_versions():
    """Versions of Python and of the libraries the results depend on."""
    from importlib import metadata
    out = {"python": platform.python_version()}
    for pkg in ("numpy", "scipy", "pandas", "matplotlib", "seaborn", "numba", "joblib",
                "control", "tqdm", "tomli-w"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def file_sha256(path):
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return "-"


def provenance_frames(scenario, timing, key, jobs):
    """Provenance (item, value) and the wall time of each step."""
    mc = scenario.montecarlo
    rows = [("mcstudy version", __version__), ("git revision", git_revision()),
            ("scenario file", scenario.source or "-"),
            ("scenario file SHA-256", file_sha256(scenario.source) if scenario.source else "-"),
            ("scenario hash (physical content)", scenario.hash),
            ("master seed", mc.master_seed), ("seeds", mc.seeds),
            ("estimators", ", ".join(mc.estimators)), ("truth", mc.truth),
            ("worker processes", jobs), ("cache key", key),
            ("written at (UTC)", datetime.now(timezone.utc).isoformat(timespec="seconds")),
            ("platform", platform.platform())]
    rows += [(f"version of {k}", v) for k, v in dependency_versions().items()]
    prov = pd.DataFrame([(k, str(v)) for k, v in rows], columns=["item", "value"])
    return prov, pd.DataFrame(timing)


def provenance_parts(ctx):
    """The provenance table and the wall time of each step (``ctx.provenance``,
    ``ctx.step_times``: :func:`provenance_frames`)."""
    return [ctx.page.table("provenance", ctx.provenance, "Provenance"),
            ctx.page.table("step_times", ctx.step_times,
                           "Wall time of each step: 'compute_wall_s' is the time the result "
                           "took to compute (in this run or when it was cached), "
                           "'this_run_s' the time in this run", digits=3)]


