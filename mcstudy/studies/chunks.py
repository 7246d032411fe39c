"""Saved chunks of a Monte Carlo run: each file carries what it holds and proves it.

A chunk of seeds is saved (:func:`save_chunk`) with its identity (:func:`chunk_identity`:
the seed indices, the scenario hash, the settings that decide its values, the random
streams' version, the package version) and a SHA-256 checksum of its arrays
(:mod:`mcstudy.io.checkpoint`). On resume a saved chunk is used only when it proves it is
the chunk wanted (:func:`load_chunk`); any other (another chunk's seeds, another scenario
or settings, edited, truncated, unreadable, or written without a proof) is recomputed,
with one note naming the file and why.
"""

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mcstudy import __version__
from mcstudy.io.checkpoint import (  # noqa: F401 (note_on_stderr: the engine's default)
    Unproven,
    load_arrays,
    load_proven,
    note_on_stderr,
    read_proof,
    save_arrays,
)
from mcstudy.sim.rng import STREAM


@dataclass(frozen=True)
class ChunkResult:
    """Per-seed results of one chunk (normalized: divided by the prior sigma)."""

    indices: np.ndarray
    true_final: np.ndarray       # (S, 23), SI
    per_estimator: dict          # name -> dict of arrays


def chunk_file(folder, indices):
    return Path(folder) / f"chunk-{int(indices[0]):07d}-{int(indices[-1]):07d}.npz"


#: settings of :class:`MonteCarloConfig` that do not change a seed's values (a chunk
#: computed under other values of these is the same bits)
_NEUTRAL_SETTINGS = ("seeds", "chunk_size", "expect_consistent")


def chunk_identity(scenario, config, indices):
    """What a saved chunk of the seeds ``indices`` must prove it holds: the seed
    indices (first, last, count), the scenario hash, the settings that decide its values,
    the random streams' version and the package version."""
    settings = {k: v for k, v in dataclasses.asdict(config).items()
                if k not in _NEUTRAL_SETTINGS}
    idx = np.asarray(indices)
    return {"kind": "montecarlo-chunk",
            "seeds": [int(idx[0]), int(idx[-1]), int(len(idx))],
            "scenario_hash": scenario.hash, "settings": json.loads(json.dumps(settings)),
            "stream": STREAM, "version": __version__}


def save_chunk(path, chunk, identity=None):
    """Write a chunk result atomically (:func:`mcstudy.io.checkpoint.save_arrays`), with
    the proof of ``identity`` (:func:`chunk_identity`) when given."""
    arrays = {"indices": chunk.indices, "true_final": chunk.true_final}
    for name, d in chunk.per_estimator.items():
        for k, v in d.items():
            arrays[f"{name}/{k}"] = v
    save_arrays(path, arrays, identity)


def _chunk_of(z):
    per = {}
    for key in z:
        if "/" in key:
            name, k = key.split("/", 1)
            per.setdefault(name, {})[k] = z[key]
    return ChunkResult(z["indices"], z["true_final"], per)


def load_chunk(path, identity=None, estimators=None):
    """Read a chunk written by :func:`save_chunk`.

    With ``identity`` (:func:`chunk_identity`) the chunk must prove it: its proof matches,
    its arrays hash to its checksum, its ``indices`` are the seeds of the identity and
    every array (of each of ``estimators``, when given) has one row per seed.

    Raises
    ------
    mcstudy.io.checkpoint.Unproven
        With ``identity``: the reason the chunk is not the one wanted.
    """
    if identity is None:
        return _chunk_of(load_arrays(path))
    z = load_proven(path, identity)
    first, last, count = identity["seeds"]
    try:
        chunk = _chunk_of(z)
        rows = {len(chunk.true_final)} | {len(v) for d in chunk.per_estimator.values()
                                          for v in d.values()}
        same_seeds = np.array_equal(chunk.indices, np.arange(first, last + 1))
    except (KeyError, TypeError, ValueError):
        raise Unproven("its arrays are not those of a chunk") from None
    if not same_seeds or count != last - first + 1 or rows != {count}:
        raise Unproven("its arrays do not match its seeds")
    if estimators is not None and sorted(chunk.per_estimator) != sorted(estimators):
        raise Unproven("holds other estimators")
    return chunk


def proven_chunks(folder, work, ids, note):
    """Indices of the chunks of ``work`` whose saved files prove what they hold (their
    proofs are read, not yet their arrays); one note for each other file found."""
    done = set()
    for i, idx in enumerate(work):
        f = chunk_file(folder, idx)
        if not (f.exists() or f.is_symlink()):
            continue
        try:
            read_proof(f, ids[i])
        except Unproven as e:
            note(f"{f}: {e}; recomputing it")
            continue
        done.add(i)
    return done
