"""Output folders written whole or not at all.

A folder is assembled in a temporary folder beside its destination and moved into place
at the end, so an interrupted run never leaves a half-written result; single files are
replaced the same way.
"""

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_directory(dest, carry_over=False):
    """Yield a temporary folder that replaces ``dest`` only if the block succeeds.

    Parameters
    ----------
    dest : path
        The folder to write.
    carry_over : bool
        Move the entries of the old ``dest`` that the new content does not have (caches,
        the outputs of other commands) into the new folder first.

    Examples
    --------
    >>> with atomic_directory("reports/x/montecarlo") as tmp:   # doctest: +SKIP
    ...     (tmp / "summary.json").write_text("{}")
    """
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)          # mkdtemp's 0700 would hide the folder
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


def write_bytes_atomic(path, data):
    """Write ``data`` (bytes) to ``path`` through a temporary file beside it."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
