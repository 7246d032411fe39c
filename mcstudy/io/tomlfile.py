"""Reading one TOML file safely: a regular file only (no FIFO, device or folder), at
most :data:`mcstudy.config.limits.FILE_MAX_BYTES`, UTF-8 without byte-order mark, tables
and arrays nested at most :data:`mcstudy.config.limits.MAX_NESTING` deep. Every refusal
is one :class:`~mcstudy.config.scenario.ScenarioError` line naming the file."""

import errno
import os
import stat
import tomllib
import unicodedata

from mcstudy.config import limits
from mcstudy.config.scenario import ScenarioError
from mcstudy.config.validate import path_arg


def one_line(text):
    """Escape line breaks and control characters (quoted TOML keys may contain them)."""
    return "".join(repr(c)[1:-1] if unicodedata.category(c) in ("Cc", "Zl", "Zp") else c
                   for c in text)


def short(value, limit=60):
    """``repr`` of a value, cut to ``limit`` characters (a value may be huge)."""
    if isinstance(value, (list, dict)):
        return f"a {type(value).__name__}"
    try:
        text = repr(value)
    except ValueError:                  # an int too long to print
        return "a very large number"
    return text if len(text) <= limit else text[:limit] + "..."


def open_regular(path):
    """Open ``path`` for reading only if it is a regular file; refuse anything else
    (FIFO, device, folder, socket) before reading from it, with a message that says
    what it is."""
    path_arg("scenario", path)
    shown = one_line(str(path))
    if str(path) == "":
        raise ScenarioError("(empty path): no scenario file given")
    if "\0" in str(path):
        raise ScenarioError(f"{shown}: the path contains a NUL character")
    try:
        st = os.stat(path)
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise ScenarioError(f"{shown}: symbolic link loop") from None
        if e.errno == errno.ENOENT:
            if os.path.islink(path):
                raise ScenarioError(f"{shown}: broken symbolic link (its target "
                                    "does not exist)") from None
            raise ScenarioError(f"{shown}: no such file") from None
        if e.errno == errno.ENOTDIR:
            raise ScenarioError(f"{shown}: no such file (a part of the path is not a "
                                "folder)") from None
        if e.errno == errno.ENAMETOOLONG:
            raise ScenarioError(f"{short(shown)}: file name too long") from None
        raise ScenarioError(f"{shown}: cannot read ({e.strerror})") from None
    kind = file_kind(st.st_mode)
    if kind:
        raise ScenarioError(f"{shown}: is {kind}, not a scenario file")
    try:                                # O_NONBLOCK: a FIFO swapped in meanwhile won't block
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as e:
        raise ScenarioError(f"{shown}: cannot read ({e.strerror})") from None
    kind = file_kind(os.fstat(fd).st_mode)
    if kind:
        os.close(fd)
        raise ScenarioError(f"{shown}: is {kind}, not a scenario file")
    return fd


def file_kind(mode):
    """'' for a regular file, else what it is (``st_mode`` of :func:`os.stat`)."""
    if stat.S_ISREG(mode):
        return ""
    return ("a directory" if stat.S_ISDIR(mode) else "a FIFO (named pipe)"
            if stat.S_ISFIFO(mode) else "a character device" if stat.S_ISCHR(mode)
            else "a block device" if stat.S_ISBLK(mode) else "a socket"
            if stat.S_ISSOCK(mode) else "not a regular file")


def nesting(doc):
    """Deepest nesting of tables and arrays in a parsed document (iteratively)."""
    deepest, todo = 0, [(doc, 1)]
    while todo:
        value, depth = todo.pop()
        deepest = max(deepest, depth)
        if depth > limits.MAX_NESTING:
            return depth
        items = value.values() if isinstance(value, dict) else value
        todo.extend((v, depth + 1) for v in items if isinstance(v, (dict, list)))
    return deepest


def read_toml(path):
    """The parsed TOML document of the file ``path`` (see the module docstring)."""
    shown = one_line(str(path))
    fd = open_regular(path)
    with os.fdopen(fd, "rb") as f:
        try:
            data = f.read(limits.FILE_MAX_BYTES + 1)
        except OSError as e:
            raise ScenarioError(f"{shown}: cannot read ({e.strerror})") from None
    if len(data) > limits.FILE_MAX_BYTES:
        raise ScenarioError(f"{shown}: larger than {limits.FILE_MAX_BYTES} bytes, "
                            "not a scenario file")
    if data.startswith(b"\xef\xbb\xbf"):
        raise ScenarioError(f"{shown}: starts with a UTF-8 byte-order mark (BOM); save it "
                            "as UTF-8 without BOM")
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise ScenarioError(f"{shown}: is UTF-16 text (byte-order mark); save it as UTF-8")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ScenarioError(f"{shown}: not UTF-8 text (byte {e.start})") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        msg = str(e).splitlines()[0]
        raise ScenarioError(one_line(f"{shown}: invalid TOML: {msg}")) from None
    except RecursionError:
        raise ScenarioError(f"{shown}: arrays or tables nested too deeply (at most "
                            f"{limits.MAX_NESTING} levels)") from None
    if nesting(doc) > limits.MAX_NESTING:
        raise ScenarioError(f"{shown}: arrays or tables nested too deeply (at most "
                            f"{limits.MAX_NESTING} levels)")
    return doc
