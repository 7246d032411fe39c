"""The report's cache: the study's steps (:class:`mcstudy.studies.cache.StepCache`) and
each figure as PNG beside them, in ``<out>/.cache/report/<key>/``.

The step key (:func:`cache_key`) holds the scenario hash, the package version, the number
of seeds and the fingerprint of the package's source (every subpackage but the command
line); the figures sit in ``figures-<figure key>/``, the key fingerprinting the plotting
code, the report's figure specs and the plotting libraries.
"""

import hashlib
import json
import shutil

import matplotlib
import seaborn as sns

from mcstudy.io.folders import write_bytes_atomic
from mcstudy.studies.cache import PACKAGE_DIR, StepCache, cache_key, source_fingerprint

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
        """PNG bytes of a figure spec's files, or None."""
        d = self.figures / spec
        try:
            names = json.loads((d / "manifest.json").read_text())
            return {n: (d / f"{n}.png").read_bytes() for n in names}
        except (OSError, ValueError):
            return None

    def save_figures(self, spec, pngs):
        """Store a spec's PNG bytes (``{name: bytes}``), its manifest last."""
        d = self.figures / spec
        d.mkdir(parents=True, exist_ok=True)
        for name, data in pngs.items():
            write_bytes_atomic(d / f"{name}.png", data)
        write_bytes_atomic(d / "manifest.json", json.dumps(list(pngs)).encode())

    def prune(self, keep=3):
        """Remove all but the ``keep`` most recent keys (and stale figure folders)."""
        if not self.root.is_dir():
            return
        others = sorted((p for p in self.root.iterdir() if p.is_dir() and p != self.dir
                         and not p.name.startswith(".")),
                        key=lambda p: p.stat().st_mtime, reverse=True)
        for p in others[keep - 1:]:
            shutil.rmtree(p, ignore_errors=True)
        if self.dir.is_dir():
            for p in self.dir.glob("figures-*"):
                if p != self.figures:
                    shutil.rmtree(p, ignore_errors=True)
