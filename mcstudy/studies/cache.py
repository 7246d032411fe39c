"""Cache of the pipeline's steps, keyed by the scenario and the code that computes them.

Each step's results are stored as ``doc.json`` (its document), one CSV per frame and
``meta.json`` (where and when it was computed) in ``<root>/<key>/<step>/``; every entry
appears whole or not at all. The key holds the scenario hash, the package version, the
number of seeds and a fingerprint of the package's source (every subpackage but the
command line), so results computed by other code are never reused.
"""

import hashlib
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import pandas as pd

from mcstudy import __version__

PACKAGE_DIR = Path(__file__).resolve().parents[1]  #: the mcstudy package folder


def source_fingerprint(names=None, exclude=("cli", "bench.py", "__main__.py")):
    """SHA-256 of the package's source files, every subpackage walked.

    Parameters
    ----------
    names : iterable of str, optional
        Paths relative to the package (``"plotting/sweep.py"``) to hash, or all files
        but those whose first path component is in ``exclude``.
    """
    h = hashlib.sha256()
    for p in sorted(PACKAGE_DIR.rglob("*.py")):
        rel = p.relative_to(PACKAGE_DIR).as_posix()
        top = rel.split("/")[0]
        if (names is not None and rel not in names) or (names is None and top in exclude):
            continue
        h.update(rel.encode() + b"\0" + p.read_bytes())
    return h.hexdigest()


def cache_key(scenario):
    """Key of a scenario's cached results: scenario hash, package version, seeds and the
    fingerprint of the package's source (the pipeline included)."""
    return (f"{scenario.hash[:24]}-v{__version__}-seeds{scenario.montecarlo.seeds}"
            f"-src{source_fingerprint()[:12]}")


def git_revision():
    """Commit of the source tree mcstudy runs from (read-only git calls), or a note."""
    root = str(PACKAGE_DIR.parent)
    try:
        rev = subprocess.run(["git", "-C", root, "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=10)
        if rev.returncode != 0:
            return "unknown (not a git checkout)"
        dirty = subprocess.run(["git", "--no-optional-locks", "-C", root, "status",
                                "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown (git not available)"
    return rev.stdout.strip()[:12] + (" with uncommitted changes" if dirty.stdout.strip() else "")


class StepCache:
    """Step results under ``root / key``; every entry is written atomically.

    Parameters
    ----------
    root : path
        ``<cache_dir>/report``.
    key : str
        :func:`cache_key`.
    """

    def __init__(self, root, key):
        self.root = Path(root)
        self.dir = self.root / key

    def load(self, step):
        """``(doc, frames, meta)`` of a cached step (``meta["source"]`` is ``"cache"``),
        or None."""
        d = self.dir / step
        try:
            meta = json.loads((d / "meta.json").read_text())
            doc = json.loads((d / "doc.json").read_text())
            frames = {n: pd.read_csv(d / f"{n}.csv") for n in meta["frames"]}
        except (OSError, ValueError, KeyError):
            return None
        return doc, frames, {**meta, "source": "cache"}

    def save(self, step, doc, frames, meta):
        """Store a step; its folder appears whole or not at all."""
        self.dir.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{step}.", dir=self.dir))
        try:
            (tmp / "doc.json").write_text(json.dumps(doc))
            for name, df in frames.items():
                df.to_csv(tmp / f"{name}.csv", index=False)
            (tmp / "meta.json").write_text(json.dumps({**meta, "frames": list(frames)}))
            final = self.dir / step
            if final.exists():
                shutil.rmtree(final)
            os.replace(tmp, final)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise


class NoCache:
    """A cache that holds nothing (``study(..., cache_dir=None)``)."""

    def load(self, step):
        return None

    def save(self, step, doc, frames, meta):
        pass
