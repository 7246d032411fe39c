"""One atomic writer: a file, or a whole folder, appears complete or not at all.

Everything mcstudy writes goes through here: scenario files
(:func:`mcstudy.io.scenario.write_variant`), the sweep cache, Monte Carlo checkpoints
(:mod:`mcstudy.io.checkpoint`) and the command line's output folders. The content is
written to a temporary name in the destination's own folder (same file system) and moved
into place with :func:`os.replace`, which is atomic on POSIX and Windows; a failure
removes the temporary and leaves the destination as it was.

Functions
---------
atomic_path(path)
    Context manager yielding a temporary path that replaces ``path`` on success.
write_atomic(path, data)
    Write text or bytes to ``path`` atomically.
atomic_directory(dest, carry_over=False)
    Context manager yielding a temporary folder that replaces ``dest`` on success.
write_files_atomic(folder, files, carry_over=False)
    Write a set of files (name -> text or bytes) as the folder ``folder``, atomically.
"""

import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_directory", "atomic_path", "write_atomic", "write_files_atomic"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` that replaces ``path`` if the block succeeds.

    The temporary file exists (empty) when the block starts and gets the permissions a
    newly created file would (``0o666`` less the umask). When the block raises, it is
    removed and ``path`` is untouched.

    Examples
    --------
    >>> with atomic_path(tmp / "a.npz") as t:           # doctest: +SKIP
    ...     with open(t, "wb") as f:
    ...         np.savez(f, x=x)
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        os.chmod(tmp, 0o666 & ~_umask())
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_atomic(path: str | os.PathLike, data: str | bytes) -> Path:
    """Write ``data`` (text as UTF-8, or bytes) to ``path`` atomically.

    Returns
    -------
    pathlib.Path
        ``path``.

    Examples
    --------
    >>> write_atomic(tmp / "summary.json", json.dumps(doc))   # doctest: +SKIP
    """
    raw = data.encode() if isinstance(data, str) else bytes(data)
    with atomic_path(path) as tmp:
        tmp.write_bytes(raw)
    return Path(path)


@contextmanager
def atomic_directory(dest: str | os.PathLike, carry_over: bool = False) -> Iterator[Path]:
    """Yield a temporary folder that replaces ``dest`` only if the block succeeds.

    With ``carry_over``, entries of the old ``dest`` that the new content does not have
    (caches, the outputs of other commands) are moved into the new folder first. The
    folder gets the permissions of a newly created one (``0o777`` less the umask).

    Examples
    --------
    >>> with atomic_directory("reports/paper/montecarlo") as tmp:   # doctest: +SKIP
    ...     (tmp / "summary.json").write_text(text)
    """
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
    os.chmod(tmp, 0o777 & ~_umask())          # mkdtemp's 0700 would hide the output
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if dest.exists():
        if carry_over:
            for entry in dest.iterdir():
                if not (tmp / entry.name).exists():
                    os.replace(entry, tmp / entry.name)
        old = dest.parent / f".{dest.name}.old.{os.getpid()}"
        os.replace(dest, old)
    os.replace(tmp, dest)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_files_atomic(folder: str | os.PathLike, files: Mapping[str, str | bytes],
                       carry_over: bool = False) -> Path:
    """Write ``files`` (relative name -> text or bytes) as the folder ``folder``, atomically.

    Sub-folders in the names (``"tables/nees.csv"``) are created. See
    :func:`atomic_directory` for ``carry_over``.

    Examples
    --------
    >>> write_files_atomic(out, {"summary.json": text, "tables/a.csv": csv})  # doctest: +SKIP
    """
    with atomic_directory(folder, carry_over=carry_over) as tmp:
        for name, data in files.items():
            f = tmp / name
            f.parent.mkdir(parents=True, exist_ok=True)
            f.write_bytes(data.encode() if isinstance(data, str) else bytes(data))
    return Path(folder)
