"""Checkpoints: a folder of array files written atomically as work finishes, with a
manifest that says which run they belong to, and files that prove what they hold.

Generic: the manifest is any JSON-ready dict (the Monte Carlo engine puts the scenario
hash, the package version and its settings in it, :mod:`mcstudy.studies.montecarlo`), and
a saved unit is a flat mapping of names to arrays.

Every unit written with an ``identity`` (a JSON-ready dict saying what it holds: its
seed indices, the scenario hash, the settings that decide its values, the random
streams) carries a *proof*: that identity and a SHA-256 checksum over its arrays' names,
dtypes, shapes and bytes (:func:`checksum`). A unit is used again only when its proof
matches what is wanted and its arrays still hash to the checksum
(:func:`load_proven`); otherwise :class:`Unproven` says why in words, and the caller
recomputes it. The same proof guards the JSON documents of the caches
(:func:`write_proven_json`, :func:`read_proven_json`, :func:`file_digest`).
"""

import hashlib
import json
import os
import sys
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from mcstudy.io.atomic import atomic_path, write_atomic

__all__ = ["CheckpointMismatch", "PROOF_KEY", "Unproven", "checksum", "file_digest",
           "load_arrays", "load_proven", "note_on_stderr", "open_checkpoint", "read_proof",
           "read_proven_json", "save_arrays", "write_proven_json"]

#: Name of the member of a unit's ``.npz`` file that holds its proof (JSON as bytes).
PROOF_KEY = "__proof__"
#: Form of the proof (a proof of another form proves nothing).
PROOF_FORMAT = "mcstudy-proof-1"


class CheckpointMismatch(ValueError):
    """A checkpoint folder belongs to another scenario, settings or package version."""


class Unproven(ValueError):
    """A saved unit that does not prove it holds what is wanted; the message says why
    (one clause, e.g. ``"holds seeds 30-39, not 20-29"``)."""


def note_on_stderr(text: str) -> None:
    """The default way a saved unit that is recomputed is reported: one line
    ``mcstudy: note: <text>`` on stderr."""
    print(f"mcstudy: note: {text}", file=sys.stderr)


def checksum(arrays: Mapping[str, np.ndarray]) -> str:
    """SHA-256 (hex) over the arrays' names, dtypes, shapes and bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(json.dumps([name, a.dtype.str, list(a.shape)]).encode() + b"\0")
        h.update(a.tobytes())
    return h.hexdigest()


def _proof(identity, arrays):
    doc = {"format": PROOF_FORMAT, "identity": identity, "sha256": checksum(arrays)}
    return np.frombuffer(json.dumps(doc, sort_keys=True).encode(), dtype=np.uint8)


def save_arrays(path: str | os.PathLike, arrays: Mapping[str, np.ndarray],
                identity: dict | None = None) -> Path:
    """Write named arrays to one ``.npz`` file atomically, with the proof of ``identity``
    (what the arrays are) when given.

    Examples
    --------
    >>> save_arrays(folder / "chunk-0000000-0000019.npz", {"x": x},
    ...             identity={"seeds": [0, 19, 20]})                 # doctest: +SKIP
    """
    arrays = dict(arrays)
    if identity is not None:
        arrays[PROOF_KEY] = _proof(json.loads(json.dumps(identity)), arrays)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:   # a file: no ".npz" added
        np.savez(f, **arrays)
    return Path(path)


def load_arrays(path: str | os.PathLike) -> dict:
    """Read a file written by :func:`save_arrays` (name -> array, in memory; the proof,
    if any, left out)."""
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files if k != PROOF_KEY}


def _damaged(e):
    text = getattr(e, "strerror", None) or str(e) or type(e).__name__
    return Unproven(f"damaged (unreadable or truncated: {text})")


def _parse_proof(raw):
    try:
        doc = json.loads(bytes(np.asarray(raw, dtype=np.uint8)).decode())
    except (ValueError, TypeError, UnicodeDecodeError):
        raise Unproven("its proof is unreadable") from None
    if not isinstance(doc, dict) or doc.get("format") != PROOF_FORMAT or not isinstance(
            doc.get("identity"), dict) or not isinstance(doc.get("sha256"), str):
        raise Unproven("its proof is not one mcstudy writes")
    return doc


def _span(seeds):
    try:
        first, last, count = seeds
        return f"{first}-{last}" if count != 1 else f"{first}"
    except (TypeError, ValueError):
        return repr(seeds)


def _compare(have, want):
    """Raise :class:`Unproven` naming the first part of ``want`` that ``have`` lacks."""
    for key, value in want.items():
        got = have.get(key)
        if got == value:
            continue
        if key == "seeds":
            raise Unproven(f"holds seeds {_span(got)}, not {_span(value)}")
        if key == "scenario_hash":
            raise Unproven(f"belongs to another scenario (hash {str(got)[:12]}, now "
                           f"{str(value)[:12]})")
        if key == "settings":
            raise Unproven("was computed with other settings")
        if key == "stream":
            raise Unproven(f"was drawn from other random streams ({got}, now {value})")
        if key == "version":
            raise Unproven(f"was written by mcstudy {got}, now {value}")
        raise Unproven(f"its {key} is {got!r}, not {value!r}")


def read_proof(path: str | os.PathLike, identity: dict) -> dict:
    """Read only the proof of a unit and check it against ``identity`` (cheap: the
    arrays are not read). Returns the proof.

    Raises
    ------
    Unproven
        Unreadable or truncated, written without a proof (an older mcstudy), or for
        another identity.
    """
    try:
        with np.load(path, allow_pickle=False) as z:
            if PROOF_KEY not in z.files:
                raise Unproven("carries no proof of what it holds (written by an older "
                               "mcstudy)")
            doc = _parse_proof(z[PROOF_KEY])
    except Unproven:
        raise
    except Exception as e:                    # noqa: BLE001 - any damage: recompute
        raise _damaged(e) from None
    _compare(doc["identity"], json.loads(json.dumps(identity)))
    return doc


def load_proven(path: str | os.PathLike, identity: dict) -> dict:
    """The arrays of a unit whose proof matches ``identity`` and whose arrays hash to
    its checksum (name -> array, the proof left out).

    Raises
    ------
    Unproven
        See :func:`read_proof`; also when the arrays no longer match the checksum.
    """
    doc = read_proof(path, identity)
    try:
        arrays = load_arrays(path)
    except Exception as e:                    # noqa: BLE001 - any damage: recompute
        raise _damaged(e) from None
    if checksum(arrays) != doc["sha256"]:
        raise Unproven("its arrays do not match its checksum (edited or damaged)")
    return arrays


def _text_digest(doc):
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def write_proven_json(path: str | os.PathLike, doc, identity: dict) -> Path:
    """Write a JSON document atomically with the proof of ``identity`` and a checksum of
    its content (read back by :func:`read_proven_json`)."""
    identity = json.loads(json.dumps(identity))
    doc = json.loads(json.dumps(doc))         # hashed in the form it is read back in
    wrapped = {"proof": {"format": PROOF_FORMAT, "identity": identity,
                         "sha256": _text_digest(doc)}, "doc": doc}
    return write_atomic(path, json.dumps(wrapped))


def read_proven_json(path: str | os.PathLike, identity: dict):
    """The document written by :func:`write_proven_json` for ``identity``.

    Raises
    ------
    Unproven
        Unreadable, without a proof, for another identity, or edited.
    """
    try:
        wrapped = json.loads(Path(path).read_text())
    except (OSError, ValueError, UnicodeDecodeError) as e:
        raise _damaged(e) from None
    if not isinstance(wrapped, dict) or "proof" not in wrapped or "doc" not in wrapped:
        raise Unproven("carries no proof of what it holds (written by an older mcstudy)")
    proof = wrapped["proof"]
    if not isinstance(proof, dict) or proof.get("format") != PROOF_FORMAT or not isinstance(
            proof.get("identity"), dict):
        raise Unproven("its proof is not one mcstudy writes")
    _compare(proof["identity"], json.loads(json.dumps(identity)))
    if proof.get("sha256") != _text_digest(wrapped["doc"]):
        raise Unproven("its content does not match its checksum (edited or damaged)")
    return wrapped["doc"]


def file_digest(path: str | os.PathLike) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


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
