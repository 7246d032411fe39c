"""The report's cache: the study's steps (:class:`mcstudy.studies.cache.StepCache`) and
each figure as PNG beside them, in ``<out>/.cache/report/<key>/``.

The step key (:func:`cache_key`) holds the scenario hash, the package version, the number
of seeds and the fingerprint of the package's source (every subpackage but the command
line); the figures sit in ``figures-<figure key>/``, the key fingerprinting the plotting
code, the report's figure specs and the plotting libraries. Every entry proves what it
holds (:func:`mcstudy.studies.cache.entry_proof`), and :meth:`ReportCache.prune` removes
only folders made entirely of such entries.
"""

import hashlib
import json
import shutil

import matplotlib
import seaborn as sns

from mcstudy.io.atomic import write_atomic
from mcstudy.io.checkpoint import note_on_stderr
from mcstudy.studies.cache import (
    PACKAGE_DIR,
    StepCache,
    cache_key,
    entry_proof,
    proof_problem,
    source_fingerprint,
)

#: figure folders already reported as not proven (each is noted once per process)
_NOTED = set()

__all__ = ["ReportCache", "cache_key", "figure_key", "source_fingerprint"]


def figure_key():
    """Fingerprint of what draws the figures: the plotting subpackage, the report's figure
    specs and the plotting libraries' versions."""
    names = [p.relative_to(PACKAGE_DIR).as_posix()
             for p in sorted((PACKAGE_DIR / "plotting").glob("*.py"))] + ["report/figures.py"]
    text = source_fingerprint(names=names) + matplotlib.__version__ + sns.__version__
    return hashlib.sha256(text.encode()).hexdigest()[:12]


class ReportCache(StepCache):
    """Step results and figures under ``root / key``; every entry is written atomically.

    Parameters
    ----------
    root : path
        ``<out>/.cache/report``.
    key : str
        :func:`cache_key`.
    """

    def __init__(self, root, key):
        super().__init__(root, key)
        self.figures = self.dir / f"figures-{figure_key()}"

    def load_figures(self, spec):
        """PNG bytes of a figure spec's files, or None (not cached, or not proven: then
        with one note)."""
        d = self.figures / spec
        if not (d / "manifest.json").exists():
            return None
        try:
            doc = json.loads((d / "manifest.json").read_text())
            why = proof_problem(d, doc, self.figures.name, spec)
            if why is None:
                return {n: (d / f"{n}.png").read_bytes() for n in doc["names"]}
        except (OSError, ValueError, KeyError, TypeError, UnicodeDecodeError) as e:
            why = f"damaged ({getattr(e, 'strerror', None) or type(e).__name__})"
        if str(d) not in _NOTED:
            _NOTED.add(str(d))
            note_on_stderr(f"{d}: {why}; drawing the figure again")
        return None

    def save_figures(self, spec, pngs):
        """Store a spec's PNG bytes (``{name: bytes}``), its manifest (with the proof)
        last."""
        d = self.figures / spec
        d.mkdir(parents=True, exist_ok=True)
        for name, data in pngs.items():
            write_atomic(d / f"{name}.png", data)
        doc = {"names": list(pngs),
               "proof": entry_proof(d, [f"{n}.png" for n in pngs], self.figures.name, spec)}
        write_atomic(d / "manifest.json", json.dumps(doc).encode())
        _NOTED.discard(str(d))

    def prune(self, keep=3):
        """Remove all but the ``keep`` most recent keys (and stale figure folders), each
        only when every file in it is a cache entry mcstudy wrote (anything else there
        is left where it is, with the folders holding it)."""
        if not self.root.is_dir():
            return
        others = sorted((p for p in self.root.iterdir() if _real_dir(p) and p != self.dir
                         and not p.name.startswith(".")),
                        key=lambda p: p.stat().st_mtime, reverse=True)
        for p in others[keep - 1:]:
            if _key_folder_is_ours(p):
                shutil.rmtree(p)
        if _real_dir(self.dir):
            for p in self.dir.glob("figures-*"):
                if p != self.figures and _figure_folder_is_ours(p):
                    shutil.rmtree(p)


def _real_dir(p):
    return p.is_dir() and not p.is_symlink()


def _entry_is_ours(d, manifest, extra, key):
    """True when the folder ``d`` holds exactly a proven entry: ``manifest`` and the
    files its proof lists (plus ``extra``), all regular files."""
    try:
        doc = json.loads((d / manifest).read_text())
        entries = list(d.iterdir())
    except (OSError, ValueError, UnicodeDecodeError):
        return False
    if proof_problem(d, doc, key, d.name) is not None:
        return False
    listed = set(doc["proof"]["sha256"]) | {manifest} | set(extra)
    return all(e.is_file() and not e.is_symlink() and e.name in listed for e in entries)


def _figure_folder_is_ours(f):
    return _real_dir(f) and all(
        _real_dir(s) and _entry_is_ours(s, "manifest.json", (), f.name) for s in f.iterdir())


def _key_folder_is_ours(k):
    for e in k.iterdir():
        if not _real_dir(e):
            return False
        if e.name.startswith("figures-"):
            if not _figure_folder_is_ours(e):
                return False
        elif not _entry_is_ours(e, "meta.json", (), k.name):
            return False
    return True
