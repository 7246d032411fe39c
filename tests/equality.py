"""The equality contract of the tests, in one place (``docs/theory/equality.md``).

- Two results made by the same test on the same machine (``--jobs``, chunk sizes,
  backends, threads or processes, resume) are compared exactly, with ``==`` or
  ``np.testing.assert_array_equal``: nothing here.
- A figure computed here against one stored in ``tests/golden/`` or pinned in a test (made
  on another machine, with other library releases, by an older commit) is compared with
  :func:`differences` / :func:`assert_close` and a :class:`Tolerance` that follows from the
  computation. Integers, booleans, text, keys, counts and shapes stay exact; only floating
  point numbers get a tolerance.

Text files (CSV cells, Markdown and HTML) are compared token by token: a number printed
with a fixed number of digits may differ by one unit in its last printed digit, since a
round-off change can carry it across a rounding boundary; every other character is exact.
"""

import math
import re
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Tolerance:
    """How far a stored floating-point number may be from today's.

    ``|new - old| <= atol + rtol * |old|``; NaN equals NaN, an infinity only itself.

    Parameters
    ----------
    rtol : float
        Relative tolerance.
    atol : float
        Absolute tolerance, in the number's own unit (for figures that are zero up to
        round-off, such as the unobservable directions' entries).
    why : str
        One line: why this size (which computation, which amplification).
    """

    rtol: float
    atol: float = 0.0
    why: str = ""

    def holds(self, new, old):
        new, old = float(new), float(old)
        if math.isnan(old) or math.isnan(new):
            return math.isnan(old) and math.isnan(new)
        if math.isinf(old) or math.isinf(new):
            return new == old
        return abs(new - old) <= self.atol + self.rtol * abs(old)


#: Deterministic linear-algebra figures (covariances, ratios, flight RMS): a few hundred
#: ulps of round-off through the Joseph passes and matrix functions.
DETERMINISTIC = Tolerance(1e-12, 0.0, "covariance propagation in float64: ~1e2 ulps")


def _is_int(x):
    return isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_))


def _is_float(x):
    return isinstance(x, (float, np.floating))


def differences(new, old, tol, where="$", limit=20):
    """Every difference between a document ``new`` and a stored ``old``, as text.

    ``new`` may hold keys that ``old`` lacks (the public contract is extended, never
    reshaped); everything in ``old`` must be in ``new``: dicts by key, lists by position
    and length, floats within ``tol`` (a :class:`Tolerance`, or a function of the path
    that returns one), every other value exactly.

    Returns
    -------
    list of str
        At most ``limit`` lines, ``path: what``; empty when the documents agree.
    """
    out = []
    _walk(new, old, tol, where, out, limit)
    return out


def _tol_at(tol, where):
    return tol(where) if callable(tol) else tol


def _walk(new, old, tol, where, out, limit):
    if len(out) >= limit:
        return
    if isinstance(old, dict):
        if not isinstance(new, dict):
            out.append(f"{where}: {type(new).__name__} instead of an object")
            return
        for k, v in old.items():
            if k not in new:
                out.append(f"{where}.{k}: missing")
            else:
                _walk(new[k], v, tol, f"{where}.{k}", out, limit)
        return
    if isinstance(old, (list, tuple)):
        if not isinstance(new, (list, tuple)) or len(new) != len(old):
            out.append(f"{where}: list of another length")
            return
        for i, (a, b) in enumerate(zip(new, old)):
            _walk(a, b, tol, f"{where}[{i}]", out, limit)
        return
    if _is_float(old) and _is_float(new):
        t = _tol_at(tol, where)
        if not t.holds(new, old):
            out.append(f"{where}: {new!r} instead of {old!r} "
                       f"({_relative(new, old):.2g} relative, tolerance {t.rtol:g})")
        return
    same_kind = type(new) is type(old) or (_is_int(new) and _is_int(old))
    if not same_kind or new != old:
        out.append(f"{where}: {new!r} instead of {old!r}")


def _relative(new, old):
    new, old = float(new), float(old)
    if new == old or (math.isnan(new) and math.isnan(old)):
        return 0.0
    return abs(new - old) / abs(old) if old else math.inf


def assert_close(new, old, tol, what="value"):
    """Assert :func:`differences` finds none (arrays are compared as lists)."""
    new = np.asarray(new).tolist() if isinstance(new, np.ndarray) else new
    old = np.asarray(old).tolist() if isinstance(old, np.ndarray) else old
    why = differences(new, old, tol, what)
    assert not why, "\n".join(why)


#: A number as the report prints one: sign, digits, an optional fraction and exponent.
NUMBER = re.compile(r"(?<![\w.])[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?(?![\w.])")


def _last_digit(token):
    """One unit of the last printed digit of a decimal ``token`` (0 for an integer)."""
    mant, _, exp = token.lower().partition("e")
    if "." not in mant:
        return 0.0
    decimals = len(mant.split(".")[1])
    return 10.0 ** (int(exp or 0) - decimals)


def text_differences(new, old, tol, where, limit=20):
    """Differences of two texts, token by token (see the module docstring).

    A token that is an integer must be equal; a decimal number within ``tol`` (a
    :class:`Tolerance`) or one unit
    of its last printed digit; all text between numbers exactly. Returns ``where line N:
    ...`` lines.
    """
    out = []
    a, b = old.splitlines(), new.splitlines()
    if len(a) != len(b):
        return [f"{where}: {len(b)} lines instead of {len(a)}"]
    for i, (x, y) in enumerate(zip(a, b)):
        if x == y:
            continue
        why = _line_difference(y, x, tol)
        if why:
            out.append(f"{where} line {i + 1}: {why}\n  stored {x[:300]}\n  now    {y[:300]}")
            if len(out) >= limit:
                break
    return out


def _line_difference(new, old, tol):
    na, oa = NUMBER.split(new), NUMBER.split(old)
    if na != oa:
        return "text differs"
    for n, o in zip(NUMBER.findall(new), NUMBER.findall(old)):
        if n == o:
            continue
        if "." not in o and "e" not in o.lower():
            return f"{n} instead of {o}"
        unit = max(_last_digit(o), _last_digit(n))
        if not (tol.holds(float(n), float(o)) or abs(float(n) - float(o)) <= unit * (1 + 1e-9)):
            return f"{n} instead of {o} ({_relative(float(n), float(o)):.2g} relative)"
    return ""


def csv_differences(new, old, tol, where, limit=20):
    """Differences of two CSV texts cell by cell: the header and every text or integer
    cell exactly, float cells (any cell with a point or an exponent) within ``tol``
    (a :class:`Tolerance`, or a function of the column name that returns one)."""
    import csv
    import io
    a = list(csv.reader(io.StringIO(old)))
    b = list(csv.reader(io.StringIO(new)))
    if not a or not b or a[0] != b[0]:
        return [f"{where}: header {b[:1]} instead of {a[:1]}"]
    if len(a) != len(b):
        return [f"{where}: {len(b) - 1} rows instead of {len(a) - 1}"]
    head = a[0]
    out = []
    for i, (x, y) in enumerate(zip(a[1:], b[1:])):
        if len(x) != len(y):
            out.append(f"{where} row {i + 1}: {len(y)} cells instead of {len(x)}")
            continue
        for col, o, n in zip(head, x, y):
            if o == n:
                continue
            t = tol(col) if callable(tol) else tol
            if _float_cell(o) and _float_cell(n):
                if t.holds(float(n), float(o)):
                    continue
                out.append(f"{where} row {i + 1} {col}: {n} instead of {o} "
                           f"({_relative(float(n), float(o)):.2g} relative, tolerance "
                           f"{t.rtol:g})")
            else:
                out.append(f"{where} row {i + 1} {col}: {n!r} instead of {o!r}")
            if len(out) >= limit:
                return out
    return out


def _float_cell(text):
    try:
        float(text)
    except ValueError:
        return False
    return any(c in text for c in ".eEn") and text.strip().lower() not in ("", "true",
                                                                          "false")


def max_relative(new, old):
    """The largest relative difference between two documents' floats (for the
    regeneration command's summary): ``(relative, path)``."""
    best = [0.0, ""]

    def walk(a, b, where):
        if isinstance(b, dict) and isinstance(a, dict):
            for k in b:
                if k in a:
                    walk(a[k], b[k], f"{where}.{k}")
        elif isinstance(b, list) and isinstance(a, list) and len(a) == len(b):
            for i, (x, y) in enumerate(zip(a, b)):
                walk(x, y, f"{where}[{i}]")
        elif _is_float(a) and _is_float(b):
            r = _relative(a, b)
            if r > best[0]:
                best[:] = [r, where]
    walk(new, old, "$")
    return tuple(best)


def csv_max_relative(new, old):
    """The largest relative difference between two CSV texts' numeric cells, as
    ``(relative, "row N column")``; ``(0.0, "")`` when the row counts differ."""
    import csv
    import io
    a = list(csv.reader(io.StringIO(new)))
    b = list(csv.reader(io.StringIO(old)))
    best = (0.0, "")
    if len(a) != len(b) or not b:
        return best
    for i, (x, y) in enumerate(zip(a[1:], b[1:])):
        for col, p, q in zip(b[0], x, y):
            try:
                r = _relative(float(p), float(q))
            except ValueError:
                continue
            if r > best[0]:
                best = (r, f"row {i + 1} {col}")
    return best
