"""Calibration records on disk: CSV (always) or Parquet (with pyarrow), and a JSON sidecar.

A record is one table, one row a sample, with columns ``time_s`` and either
``accel_1_m_per_s2, accel_2_m_per_s2`` (specific-force samples, the accelerometer output
at the row's time) or ``dv_1_m_per_s, dv_2_m_per_s`` (velocity increments over the
interval that ends at the row's time). Beside it, ``run1.csv`` has ``run1.json``: the
scenario's name and hash, the sample interval, the start time (the ``time_s`` of the
program's start), the units, and for simulated records the true parameters.

Every problem with a record raises :class:`RecordError`, whose message is one line
naming the file and the row or column. Writers refuse to overwrite unless told to, and
write each file atomically (temporary file in the same folder, then rename).
"""

import errno
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mcstudy.config.scenario import ScenarioError
from mcstudy.config.validate import path_arg
from mcstudy.io.tomlfile import file_kind
from mcstudy.model.errormodel import LAYOUT

FORMAT = "mcstudy-record"
FORMAT_VERSION = 1
KINDS = {
    "samples": ("accel_1_m_per_s2", "accel_2_m_per_s2"),
    "increments": ("dv_1_m_per_s", "dv_2_m_per_s"),
}
UNITS = {"time_s": "s", "accel_1_m_per_s2": "m/s^2", "accel_2_m_per_s2": "m/s^2",
         "dv_1_m_per_s": "m/s", "dv_2_m_per_s": "m/s"}
SIDECAR_KEYS = ("format", "format_version", "scenario", "scenario_hash", "kind",
                "sample_interval_s", "start_time_s", "units")
SUFFIXES = {".csv": "csv", ".parquet": "parquet", ".pq": "parquet"}
#: largest specific force a record may hold, m/s^2 (100 g); beyond it the column is in
#: another unit (mGal, g) or not a specific force
MAX_SPECIFIC_FORCE_M_PER_S2 = 1000.0


class RecordError(ValueError):
    """A record or its sidecar is invalid; the message is one line naming file and row or
    column."""


@dataclass(frozen=True)
class Record:
    """A record in memory.

    Attributes
    ----------
    times_s : ndarray, shape (M,)
        Row times, s, as in the file (the program starts at ``meta['start_time_s']``).
    values : ndarray, shape (M, 2)
        Samples, m/s^2, or increments, m/s (NaN where a cell is empty or NaN).
    kind : str
        ``"samples"`` or ``"increments"``.
    meta : dict
        The sidecar.
    path : str
        The data file ('' for a record built in memory).
    """

    times_s: np.ndarray
    values: np.ndarray
    kind: str
    meta: dict = field(default_factory=dict)
    path: str = ""

    @property
    def sample_interval_s(self):
        return float(self.meta["sample_interval_s"])

    @property
    def start_time_s(self):
        return float(self.meta.get("start_time_s", 0.0))

    @property
    def columns(self):
        return ("time_s",) + KINDS[self.kind]

    def true_state(self):
        """True final state from the sidecar (SI, shape (23,)), or None."""
        truth = self.meta.get("truth")
        if not truth or "final_state" not in truth:
            return None
        return _state_from_labels(truth["final_state"], self.path or "record") * LAYOUT.to_si


def sidecar_path(path):
    """``run1.csv`` -> ``run1.json``."""
    p = Path(path)
    return p.with_suffix(".json")


def record_format(path):
    """``"csv"`` or ``"parquet"`` from the file name."""
    fmt = SUFFIXES.get(Path(path).suffix.lower())
    if fmt is None:
        raise RecordError(f"{path}: unknown record format (use .csv or .parquet)")
    if fmt == "parquet" and not parquet_available():
        raise RecordError(f"{path}: Parquet records need pyarrow (pip install pyarrow)")
    return fmt


def parquet_available():
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        return False
    return True


def _state_from_labels(d, where):
    if not isinstance(d, dict) or set(d) != set(LAYOUT.labels):
        raise RecordError(f"{where}: truth must give all 23 labels {LAYOUT.labels[0]}.."
                          f"{LAYOUT.labels[-1]}")
    bad = [k for k in LAYOUT.labels if isinstance(d[k], bool) or not isinstance(
        d[k], (int, float)) or not math.isfinite(d[k])]
    if bad:
        raise RecordError(f"{where}: {bad[0]} must be a finite number, got "
                          f"{_shown(d[bad[0]])}")
    return np.array([float(d[k]) for k in LAYOUT.labels])


def _num(x):
    """A number as a message shows it: ``600.5``, never ``np.float64(600.5)``."""
    return repr(float(x))


def _shown(value, limit=60):
    text = json.dumps(value) if isinstance(value, (str, int, float)) else type(value).__name__
    return text if len(text) <= limit else text[:limit] + "..."


def state_to_labels(x_si):
    """SI state -> {label: value in scenario-file units}."""
    return {lab: float(x_si[i] / LAYOUT.to_si[i]) for i, lab in enumerate(LAYOUT.labels)}


# --- writing -----------------------------------------------------------------------------

def _atomic_write(path, write):
    """Call ``write(file_object)`` on a temporary file beside ``path``, then rename."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        os.chmod(tmp, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def check_writable(path, force=False):
    """Refuse (RecordError), before any work, a record that cannot be written: its
    folder missing or not writable, or a record or sidecar there already (unless
    ``force``; even then a file mcstudy did not write is never replaced:
    :func:`written_by_mcstudy`)."""
    from mcstudy.io.outdir import check_writable as check_folder
    record_format(path)
    path = Path(path)
    if not path.parent.is_dir():
        raise RecordError(f"{path}: folder {path.parent} does not exist")
    try:
        check_folder(path.parent, "record's folder")
    except ScenarioError as e:
        raise RecordError(str(e)) from None
    for p in (path, sidecar_path(path)):
        if p.exists() or p.is_symlink():
            if not force:
                raise RecordError(f"{p}: exists; refusing to overwrite (use --force)")
            if p.is_dir() or not written_by_mcstudy(path):
                raise RecordError(f"{p}: exists and mcstudy did not write it (or it was "
                                  "changed since); --force replaces only a record mcstudy "
                                  "wrote: choose another file")


def written_by_mcstudy(path):
    """True when the record at ``path`` and its sidecar are as mcstudy wrote them: both
    regular files (or the data file absent), the sidecar naming this data file and
    holding its SHA-256."""
    from mcstudy.io.checkpoint import file_digest
    path, side = Path(path), sidecar_path(path)
    if side.is_symlink() or not side.is_file() or path.is_symlink():
        return False
    try:
        meta = json.loads(side.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return False
    if not isinstance(meta, dict) or meta.get("format") != FORMAT or meta.get(
            "data_file") != path.name or not isinstance(meta.get("data_sha256"), str):
        return False
    if not path.exists():
        return True
    try:
        return path.is_file() and file_digest(path) == meta["data_sha256"]
    except OSError:
        return False


def write_record(path, record, force=False):
    """Write ``record`` (data file, then its sidecar), each atomically.

    Raises
    ------
    RecordError
        When a file exists and ``force`` is false, or the format is unknown.
    """
    check_writable(path, force)
    fmt = record_format(path)
    cols = record.columns
    t = np.asarray(record.times_s, dtype=float)
    v = np.asarray(record.values, dtype=float)
    if fmt == "csv":
        def write(f):
            f.write((",".join(cols) + "\n").encode())
            lines = [f"{a!r},{b!r},{c!r}\n" for a, b, c in zip(t.tolist(), v[:, 0].tolist(),
                                                                 v[:, 1].tolist())]
            f.write("".join(lines).replace("nan", "").encode())
    else:
        import pyarrow as pa
        import pyarrow.parquet as pq
        table = pa.table({cols[0]: t, cols[1]: v[:, 0], cols[2]: v[:, 1]})

        def write(f):
            pq.write_table(table, f)
    meta = dict(record.meta)
    meta.update({"format": FORMAT, "format_version": FORMAT_VERSION, "kind": record.kind,
                 "units": {c: UNITS[c] for c in cols}, "data_file": Path(path).name})
    _atomic_write(path, write)
    from mcstudy.io.checkpoint import file_digest
    meta["data_sha256"] = file_digest(path)          # proves the data file is ours
    _atomic_write(sidecar_path(path),
                  lambda f: f.write((json.dumps(meta, indent=1) + "\n").encode()))


# --- reading -----------------------------------------------------------------------------

def read_sidecar(path):
    """The sidecar of the record at ``path`` as a dict (validated keys and types)."""
    sc = sidecar_path(path)
    if not sc.is_file():
        raise RecordError(f"{sc}: sidecar missing (every record needs one; see docs/guide/"
                          "records.md)")
    try:
        meta = json.loads(sc.read_text())
    except (ValueError, UnicodeDecodeError) as e:
        raise RecordError(f"{sc}: not valid JSON ({e})") from None
    if not isinstance(meta, dict):
        raise RecordError(f"{sc}: must hold one JSON object")
    for key in SIDECAR_KEYS:
        if key not in meta:
            raise RecordError(f"{sc}: key '{key}' missing")
    if meta["format"] != FORMAT:
        raise RecordError(f"{sc}: key 'format' must be {FORMAT!r}, got "
                          f"{_shown(meta['format'])}")
    version = meta["format_version"]
    if type(version) is not int or version != FORMAT_VERSION:
        raise RecordError(f"{sc}: key 'format_version': this mcstudy reads version "
                          f"{FORMAT_VERSION} (a whole number), got {_shown(version)}")
    # a record renamed with its sidecar keeps its old data_file; a sidecar copied from a
    # record still beside it is that record's
    data_file = meta.get("data_file", Path(path).name)
    if not isinstance(data_file, str) or data_file != Path(path).name and (
            "/" in data_file or (Path(path).parent / data_file).exists()):
        raise RecordError(f"{sc}: key 'data_file' names {_shown(data_file)}, another record "
                          f"than {Path(path).name}, which it sits beside (copied from that "
                          "record's sidecar?)")
    if not isinstance(meta["kind"], str) or meta["kind"] not in KINDS:
        raise RecordError(f"{sc}: key 'kind' must be one of {', '.join(KINDS)}, got "
                          f"{_shown(meta['kind'])}")
    for key in ("sample_interval_s", "start_time_s"):
        v = meta[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise RecordError(f"{sc}: key '{key}' must be a finite number, got {_shown(v)}")
    if meta["sample_interval_s"] <= 0:
        raise RecordError(f"{sc}: key 'sample_interval_s' must be > 0")
    want = {c: UNITS[c] for c in ("time_s",) + KINDS[meta["kind"]]}
    if meta["units"] != want:
        raise RecordError(f"{sc}: key 'units' must be {json.dumps(want)}")
    if "truth" in meta:
        t = meta["truth"]
        if not isinstance(t, dict):
            raise RecordError(f"{sc}: key 'truth' must be an object")
        for k in ("parameters", "final_state"):
            if k in t:
                _state_from_labels(t[k], f"{sc}: truth.{k}")
    return meta


def _read_table(path, fmt):
    """Header and columns of a data file as (list of names, list of raw columns)."""
    if fmt == "csv":
        import pandas as pd
        try:                            # (lines starting with '#' are comments)
            df = pd.read_csv(path, dtype=str, comment="#",
                             keep_default_na=False, skip_blank_lines=True)
        except pd.errors.EmptyDataError:
            raise RecordError(f"{path}: empty file") from None
        except (pd.errors.ParserError, UnicodeDecodeError) as e:
            msg = str(e).strip().splitlines()[-1]
            raise RecordError(f"{path}: not a CSV table ({msg})") from None
        df.columns = [str(c).strip() for c in df.columns]
        return list(df.columns), df
    import pyarrow as pa
    import pyarrow.parquet as pq
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as e:
        raise RecordError(f"{path}: not a Parquet table ({e})") from None
    return list(table.column_names), table


_NA = {"", "nan", "NaN", "NAN", "NA", "N/A"}


def _numeric_csv(path, df, name, pos):
    """One CSV column to float (round-trip exact), NaN for empty/NaN cells."""
    s = df[name].str.strip()
    na = s.isin(_NA).to_numpy()
    out = np.full(len(s), np.nan)
    text = s.to_numpy()[~na]
    try:
        out[~na] = np.array(text, dtype=float)
    except ValueError:
        for i, cell in zip(np.flatnonzero(~na), text):
            try:
                float(cell)
            except ValueError:
                raise RecordError(f"{path}: row {i + 1} (line {i + 2}), column '{name}': "
                                  f"non-numeric value {cell!r}") from None
    return out


def _numeric_parquet(path, table, name):
    import pyarrow as pa
    col = table.column(name)
    if not (pa.types.is_floating(col.type) or pa.types.is_integer(col.type)):
        raise RecordError(f"{path}: column '{name}': non-numeric type {col.type}")
    return np.asarray(col.to_numpy(zero_copy_only=False), dtype=float)


def read_record(path):
    """Read and validate a record and its sidecar (structure, numbers, times).

    The checks against a scenario (hash, time grid) are :func:`check_against`.

    Raises
    ------
    RecordError
        Missing or extra columns, non-numeric cells, empty file, NaN or non-increasing
        (unsorted or duplicate) times, a bad sidecar.
    """
    path = Path(path_arg("record", path))
    fmt = record_format(path)
    try:
        st = os.stat(path)
    except OSError as e:
        raise RecordError(f"{path}: no such file" if e.errno == errno.ENOENT
                          else f"{path}: cannot read ({e.strerror})") from None
    kind = file_kind(st.st_mode)
    if kind:
        raise RecordError(f"{path}: is {kind}, not a record file")
    if path.stat().st_size == 0:
        raise RecordError(f"{path}: empty file")
    meta = read_sidecar(path)
    names, table = _read_table(path, fmt)
    kinds = [k for k, cols in KINDS.items() if any(c in names for c in cols)]
    kind = meta["kind"]
    want = ("time_s",) + KINDS[kind]
    for c in want:
        if c not in names:
            raise RecordError(f"{path}: missing column '{c}' (a {kind} record has columns "
                              f"{', '.join(want)})")
    for c in names:
        if c not in want:
            extra = (f" (the sidecar says {kind}; the columns mix kinds)" if len(kinds) > 1
                     or (kinds and kinds[0] != kind) else "")
            raise RecordError(f"{path}: unexpected column '{c}'{extra}")
    if len(set(names)) != len(names):
        raise RecordError(f"{path}: a column appears twice")
    n_rows = len(table) if fmt == "csv" else table.num_rows
    if n_rows == 0:
        raise RecordError(f"{path}: empty file (a header and no data rows)")
    if fmt == "csv":
        cols = [_numeric_csv(path, table, c, i) for i, c in enumerate(want)]
    else:
        cols = [_numeric_parquet(path, table, c) for c in want]
    t = cols[0]
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise RecordError(f"{path}: row {bad[0] + 1}, column 'time_s': empty or non-finite "
                          "time")
    d = np.diff(t)
    if np.any(d <= 0):
        i = int(np.flatnonzero(d <= 0)[0]) + 1
        what = "duplicate time" if d[i - 1] == 0 else "time goes backwards (unsorted)"
        raise RecordError(f"{path}: row {i + 1}, column 'time_s': {what}: {_num(t[i])} s "
                          f"after {_num(t[i - 1])} s")
    values = np.stack(cols[1:], axis=1)
    bad = ~np.isfinite(values) & ~np.isnan(values)
    if np.any(bad):
        i, j = np.argwhere(bad)[0]
        raise RecordError(f"{path}: row {i + 1}, column '{want[j + 1]}': infinite value")
    limit = MAX_SPECIFIC_FORCE_M_PER_S2 * (meta["sample_interval_s"] if kind == "increments"
                                           else 1.0)
    big = np.abs(np.nan_to_num(values)) > limit
    if np.any(big):
        i, j = np.argwhere(big)[0]
        raise RecordError(f"{path}: row {i + 1}, column '{want[j + 1]}': {_num(values[i, j])} "
                          f"{UNITS[want[j + 1]]} is beyond {limit:g} {UNITS[want[j + 1]]} (100 "
                          f"g{' over the interval' if kind == 'increments' else ''}); is the "
                          f"column in another unit than {UNITS[want[j + 1]]}?")
    return Record(times_s=t, values=values, kind=kind, meta=meta, path=str(path))


def check_against(record, scenario_name, scenario_hash, duration_s, step_s, force=False):
    """Check a record against the scenario it is processed with.

    Returns
    -------
    grid_index : ndarray of int, shape (M,)
        Index ``j`` (1..duration / interval) of each row on the sample grid ``j * dt``.

    Raises
    ------
    RecordError
        Scenario hash differs (unless ``force``), the sample interval does not divide the
        filter step, or the times are not on the grid ``start + j * dt`` ending at the
        program's duration.
    """
    where = record.path or "record"
    sc = sidecar_path(where) if record.path else "record sidecar"
    if record.meta.get("scenario_hash") != scenario_hash and not force:
        raise RecordError(
            f"{sc}: key 'scenario_hash' {str(record.meta.get('scenario_hash'))[:12]} is not "
            f"the hash of scenario {scenario_name!r} ({scenario_hash[:12]}); the record was "
            "made for another scenario (use --force to process it anyway)")
    dt = record.sample_interval_s
    m = step_s / dt
    if abs(m - round(m)) > 1e-9 * m or round(m) < 1:
        raise RecordError(f"{sc}: key 'sample_interval_s' {_num(dt)} s does not divide the "
                          f"filter step {_num(step_s)} s")
    total = int(round(duration_s / dt))
    j = (record.times_s - record.start_time_s) / dt
    ji = np.rint(j)
    off = np.abs(j - ji) > 1e-6
    if np.any(off):
        i = int(np.flatnonzero(off)[0])
        raise RecordError(f"{where}: row {i + 1}, column 'time_s': {_num(record.times_s[i])} s "
                          f"is not on the sample grid start + k * {_num(dt)} s")
    ji = ji.astype(np.int64)
    if ji[0] < 1:
        raise RecordError(f"{where}: row 1, column 'time_s': {_num(record.times_s[0])} s is "
                          f"before the end of the first sample interval (start "
                          f"{_num(record.start_time_s)} s + {_num(dt)} s)")
    if ji[-1] != total:
        raise RecordError(
            f"{where}: row {len(ji)}, column 'time_s': the record ends at "
            f"{_num(record.times_s[-1] - record.start_time_s)} s after the start, the program "
            f"lasts {_num(duration_s)} s (time grid does not match the program's duration)")
    return ji
