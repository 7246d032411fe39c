"""Checkpoints: a folder of array files written atomically as work finishes, with a
manifest that says which run they belong to.

Generic: the manifest is any JSON-ready dict (the Monte Carlo engine puts the scenario
hash, the package version and its settings in it, :mod:`mcstudy.studies.montecarlo`), and
a saved unit is a flat mapping of names to arrays.
"""

import json
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from mcstudy.io.atomic import atomic_path, write_atomic

__all__ = ["CheckpointMismatch", "load_arrays", "open_checkpoint", "save_arrays"]


class CheckpointMismatch(ValueError):
    """A checkpoint folder belongs to another scenario, settings or package version."""


def save_arrays(path: str | os.PathLike, arrays: Mapping[str, np.ndarray]) -> Path:
    """Write named arrays to one ``.npz`` file atomically.

    Examples
    --------
    >>> save_arrays(folder / "chunk-0000000-0000019.npz", {"x": x})   # doctest: +SKIP
    """
    with atomic_path(path) as tmp, open(tmp, "wb") as f:   # a file: no ".npz" added
        np.savez(f, **arrays)
    return Path(path)


def load_arrays(path: str | os.PathLike) -> dict:
    """Read a file written by :func:`save_arrays` (name -> array, in memory)."""
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def _difference(have, want):
    if have is None:
        return "unreadable manifest"
    if have.get("scenario_hash") != want.get("scenario_hash"):
        return (f"scenario hash {str(have.get('scenario_hash'))[:12]}, "
                f"now {str(want.get('scenario_hash'))[:12]}")
    if have.get("version") != want.get("version"):
        return f"mcstudy {have.get('version')}, now {want.get('version')}"
    return "the Monte Carlo settings differ"


def open_checkpoint(folder: str | os.PathLike, manifest: dict) -> Path:
    """Create a checkpoint folder with ``manifest``, or check that an existing one has
    the same manifest.

    Returns
    -------
    pathlib.Path
        The folder.

    Raises
    ------
    CheckpointMismatch
        When the folder's manifest differs (another scenario, settings or version).

    Examples
    --------
    >>> open_checkpoint("reports/paper/montecarlo.partial", {"scenario_hash": h})  # doctest: +SKIP
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    want = json.loads(json.dumps(manifest))
    f = folder / "manifest.json"
    if f.is_file():
        try:
            have = json.loads(f.read_text())
        except ValueError:
            have = None
        if have != want:
            raise CheckpointMismatch(
                f"{folder}: holds a partial run of another scenario or settings "
                f"({_difference(have, want)}); remove it or run with --fresh")
    else:
        write_atomic(f, json.dumps(want, indent=1))
    return folder
