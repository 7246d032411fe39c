"""Cache of the pipeline's steps, keyed by the scenario and the code that computes them.

Each step's results are stored as ``doc.json`` (its document), one CSV per frame and
``meta.json`` (where and when it was computed) in ``<root>/<key>/<step>/``; every entry
appears whole or not at all. The key holds the scenario hash, the package version, the
number of seeds and a fingerprint of the package's source (every subpackage but the
command line), so results computed by other code are never reused.

Each entry proves what it holds: ``meta.json`` records its key, its step and the SHA-256
of each of its files (:func:`entry_proof`); an entry whose proof is missing or does not
match (copied from another key or step, edited, damaged) is computed again, with a note.
"""

import hashlib
import json
import subprocess
from pathlib import Path

import pandas as pd

from mcstudy import __version__
from mcstudy.io.atomic import atomic_directory
from mcstudy.io.checkpoint import PROOF_FORMAT, file_digest, note_on_stderr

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
        or None (not cached, or an entry that does not prove it: then with a note)."""
        d = self.dir / step
        if not (d / "meta.json").exists():
            return None
        try:
            meta = json.loads((d / "meta.json").read_text())
            why = proof_problem(d, meta, self.dir.name, step)
            if why is None:
                doc = json.loads((d / "doc.json").read_text())
                frames = {n: pd.read_csv(d / f"{n}.csv") for n in meta["frames"]}
        except (OSError, ValueError, KeyError, TypeError, UnicodeDecodeError) as e:
            why = f"damaged ({getattr(e, 'strerror', None) or type(e).__name__})"
        if why is not None:
            note_on_stderr(f"{d}: {why}; computing the step again")
            return None
        meta = {k: v for k, v in meta.items() if k != "proof"}
        return doc, frames, {**meta, "source": "cache"}

    def save(self, step, doc, frames, meta):
        """Store a step with its proof; its folder appears whole or not at all. A folder
        there holding anything but an entry's files (JSON and CSV) is left as it is, and
        the step is not stored."""
        d = self.dir / step
        if (d.exists() or d.is_symlink()) and not _replaceable(d):
            return
        with atomic_directory(d) as tmp:
            (tmp / "doc.json").write_text(json.dumps(doc))
            for name, df in frames.items():
                df.to_csv(tmp / f"{name}.csv", index=False)
            names = ["doc.json"] + [f"{n}.csv" for n in frames]
            (tmp / "meta.json").write_text(json.dumps(
                {**meta, "frames": list(frames),
                 "proof": entry_proof(tmp, names, self.dir.name, step)}))


def _replaceable(d):
    """True for a real folder holding only regular JSON and CSV files (an entry of ours,
    perhaps damaged)."""
    if d.is_symlink() or not d.is_dir():
        return False
    return all(e.is_file() and not e.is_symlink() and e.suffix in (".json", ".csv")
               for e in d.iterdir())


def entry_proof(folder, names, key, item):
    """The proof of a cache entry: its key, its item (step or figure spec) and the
    SHA-256 of each of its files ``names`` in ``folder``."""
    return {"format": PROOF_FORMAT, "key": key, "item": item,
            "sha256": {n: file_digest(Path(folder) / n) for n in names}}


def proof_problem(folder, doc, key, item):
    """Why the entry in ``folder`` with the metadata ``doc`` does not prove it is the
    entry ``key``/``item`` with intact files, or None when it does."""
    proof = doc.get("proof") if isinstance(doc, dict) else None
    if not isinstance(proof, dict) or proof.get("format") != PROOF_FORMAT:
        return "carries no proof of what it holds (written by an older mcstudy)"
    if proof.get("key") != key or proof.get("item") != item:
        return f"belongs to {proof.get('key')}/{proof.get('item')}, not {key}/{item}"
    digests = proof.get("sha256")
    if not isinstance(digests, dict):
        return "its proof is not one mcstudy writes"
    for name, want in sorted(digests.items()):
        f = Path(folder) / name
        if "/" in name or not f.is_file() or f.is_symlink() or file_digest(f) != want:
            return f"{name} does not match its checksum (edited or damaged)"
    return None


class NoCache:
    """A cache that holds nothing (``study(..., cache_dir=None)``)."""

    def load(self, step):
        return None

    def save(self, step, doc, frames, meta):
        pass
