"""Output folders that mcstudy owns, never takes over.

A command writes its results into a folder through :func:`claim` (before any work:
checks the path and every file the folder holds) and :meth:`OutputFolder.commit` (after
the work: moves each result file into place atomically). The folder's manifest,
``.mcstudy-manifest.json``, lists every file mcstudy wrote there by its path relative to
the folder (``figures/nees.png``), the folders it created, the command and the scenario
hash. The rules:

- a folder holding, anywhere inside it (sub-folders included, symbolic links not
  followed), a file the manifest does not list (the user's own files) is refused, with
  one line, unless ``force``; even with ``force`` those files are never moved, deleted
  or overwritten: a result whose path collides with one (the same path, a file where a
  result's folder goes, a folder where a result file goes) is refused, before the work
  for the paths known then and otherwise before anything is moved;
- a symbolic link is never mcstudy's, even when the manifest lists its path;
- a folder holding the results of another scenario hash, or of another command, is
  refused unless ``force`` (then those results, which mcstudy wrote, are replaced);
- when the folder holds only mcstudy's files (or does not exist yet), the new set of
  results is staged in a sibling folder and replaces the old set at once, the cache
  carried over; the working folder (``--out .``) and the folders above it are never
  renamed;
- otherwise a command replaces only the files it owns, each atomically (``os.replace``),
  removes its own files that the new results no longer have, and then only the folders
  that it created and that became empty; the manifest is rewritten atomically before the
  files move (listing the old and the new files, so that an interruption leaves no file
  of mcstudy's unlisted) and again at the end;
- a folder (or a sub-folder the results go into) that cannot be written is refused in
  :func:`claim`, before the work, with a plain message (never a temporary name).

A manifest written before the manifest became file-level lists whole folders
(``figures``, ``tables``, ``data``). Such a folder is taken to hold mcstudy's files only
where the name has the report's own form (``figures/*.png``, ``tables/*.csv``,
``data/*.json``, directly inside): these do not make the folder refused, are replaced
when the new results write the same path, and are never deleted (mcstudy cannot prove it
wrote them); everything else inside is the user's.

Everything that can be checked before the work is checked in :func:`claim`, so a refusal
costs nothing and writes nothing.
"""

import json
import os
import shutil
import stat
import tempfile
from dataclasses import dataclass, field
from fnmatch import fnmatchcase
from pathlib import Path

from mcstudy.config.scenario import ScenarioError

MANIFEST = ".mcstudy-manifest.json"
STAGING_PREFIX = ".mcstudy-tmp-"
#: Entries mcstudy keeps in result folders besides the listed files: its caches.
INTERNAL = (".cache",)
#: Folders an old, folder-level manifest may list, and the suffix of the files in them
#: (directly inside) that are taken as mcstudy's.
LEGACY_FOLDERS = {"figures": ".png", "tables": ".csv", "data": ".json"}


def _short_list(names, k=3):
    names = sorted(names)
    more = f" and {len(names) - k} more" if len(names) > k else ""
    return ", ".join(names[:k]) + more


def _str_list(value):
    return isinstance(value, list) and all(isinstance(n, str) for n in value)


def read_manifest(folder):
    """The manifest of ``folder`` as a dict, {} when absent, None when unreadable."""
    f = Path(folder) / MANIFEST
    if not f.exists():
        return {}
    try:
        doc = json.loads(f.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(doc, dict) or not _str_list(doc.get("files")) or not _str_list(
            doc.get("folders", [])):
        return None
    return doc


def _owned_elsewhere(entry, top):
    """True for an entry mcstudy owns without this manifest listing it: at the top level
    the manifest, a cache, a staging folder of ours, a checkpoint folder; at any level a
    sub-folder with its own manifest (another command's output folder)."""
    name = entry.name
    if top and (name == MANIFEST or name in INTERNAL or name.startswith(STAGING_PREFIX)):
        return True
    if entry.is_dir(follow_symlinks=False):
        return (top and name.endswith(".partial")) or (Path(entry.path) / MANIFEST).is_file()
    return False


def _walk(root, display):
    """``(files, folders)`` under ``root``: the relative POSIX paths of every entry that
    is not a folder (regular files, symbolic links, anything else) and of every real
    folder, not following symbolic links, leaving out what is owned elsewhere."""
    files, folders = set(), set()
    stack = [("", Path(root))]
    while stack:
        rel, d = stack.pop()
        try:
            with os.scandir(d) as it:
                entries = list(it)
        except OSError as e:
            raise ScenarioError(f"{display}: output folder {rel or '.'} cannot be listed "
                                f"({e.strerror})") from None
        for e in entries:
            if _owned_elsewhere(e, top=not rel):
                continue
            r = f"{rel}/{e.name}" if rel else e.name
            if e.is_dir(follow_symlinks=False):
                folders.add(r)
                stack.append((r, Path(e.path)))
            else:
                files.add(r)
    return files, folders


def _regular(path):
    """True when ``path`` is a regular file (a symbolic link is not)."""
    try:
        return stat.S_ISREG(os.lstat(path).st_mode)
    except OSError:
        return False


def _legacy_name(name, old_dirs):
    """True for a file that a folder-level manifest's folder holds and whose name has the
    report's own form (``figures/<x>.png`` directly inside ``figures``, ...)."""
    head, _, tail = name.partition("/")
    return (head in old_dirs and head in LEGACY_FOLDERS and tail != "" and "/" not in tail
            and tail.endswith(LEGACY_FOLDERS[head]))


def _real_parents(root, name):
    """True when every folder on the way from ``root`` to ``name`` is a real folder (no
    symbolic link, so nothing outside ``root`` is reached)."""
    for p in _parents(name):
        try:
            if not stat.S_ISDIR(os.lstat(Path(root) / p).st_mode):
                return False
        except OSError:
            return False
    return True


def _parents(name):
    parts = name.split("/")
    return ["/".join(parts[:i]) for i in range(1, len(parts))]


@dataclass
class OutputFolder:
    """A folder claimed by a command (see :func:`claim`)."""

    path: Path
    command: str
    scenario_hash: str
    owned: set = field(default_factory=set)      # files listed by the old manifest
    foreign: set = field(default_factory=set)    # files mcstudy did not write
    legacy: set = field(default_factory=set)     # maybe ours (an old manifest's folders)
    folders: set = field(default_factory=set)    # folders mcstudy created

    def clashes(self, names):
        """The paths of files mcstudy did not write that results named ``names``
        (relative paths; one ending in ``/`` is a folder the results go into) would
        overwrite or write through."""
        found = set()
        for n in names:
            is_dir = n.endswith("/")
            n = n.rstrip("/")
            for p in _parents(n) + [n]:
                if p in self.foreign:
                    found.add(p)
            if not is_dir:
                found.update(f for f in self.foreign if f.startswith(n + "/"))
        return found

    def check_names(self, names):
        """Refuse results whose paths collide with files mcstudy did not write."""
        clash = self.clashes(names)
        if clash:
            raise ScenarioError(
                f"{self.path}: would overwrite {_short_list(clash)}, which mcstudy did not "
                "write; choose another output folder")

    def _check_now(self, names):
        """Refuse, before anything moves, results that would replace what the folder
        holds now and mcstudy does not own (added while the command worked)."""
        bad = set()
        for n in names:
            for p in _parents(n):
                q = self.path / p
                if (q.exists() or q.is_symlink()) and (q.is_symlink() or not q.is_dir()):
                    bad.add(p)
            q = self.path / n
            if (q.exists() or q.is_symlink()) and not (
                    n in self.owned | self.legacy and _regular(q)):
                bad.add(n)
        if bad:
            raise ScenarioError(
                f"{self.path}: would overwrite {_short_list(bad)}, which mcstudy did not "
                "write; choose another output folder")

    def _manifest(self, files, folders):
        write_manifest(self.path, {"command": self.command,
                                   "scenario_hash": self.scenario_hash,
                                   "files": sorted(files), "folders": sorted(folders)})

    def _swappable(self):
        """True when the whole folder can be replaced at once: it holds only files
        mcstudy wrote (listed), folders it created, its manifest and its cache, and it
        is not the working folder or one above it (which cannot be renamed)."""
        p = self.path
        if not p.exists():
            return not p.is_symlink()
        if p.is_symlink() or self.foreign or self.legacy:
            return False
        try:
            here = Path.cwd().resolve()
            real = p.resolve()
            if real == here or real in here.parents or real.parent == real:
                return False
            files, dirs = _walk(p, p)
            top = {e.name for e in os.scandir(p)}
        except OSError:
            return False
        extra = top - {n.split("/")[0] for n in files | dirs} - {MANIFEST, *INTERNAL}
        return files <= self.owned and dirs <= self.folders and not extra

    def commit(self, build):
        """Call ``build(staging)`` to write the results into a staging folder, then put
        them in place and rewrite the manifest.

        When the folder holds only mcstudy's files (or does not exist), the results are
        staged in a sibling folder and the whole set replaces the old one at once (its
        cache is carried over); otherwise each result file is moved into place
        atomically, this command's old files the new results lack are removed (and the
        folders it created that are then empty), and files mcstudy did not write stay
        where they are.

        Returns
        -------
        list of str
            The relative paths written.

        Raises
        ------
        ScenarioError
            A result would replace a file mcstudy did not write, or the folder cannot
            be written (one plain line naming the folder).
        """
        try:
            if self._swappable():
                return self._commit_swap(build)
            return self._commit_files(build)
        except OSError as e:
            where = e.filename if e.filename and STAGING_PREFIX not in str(e.filename) \
                and ".mcstudy-" not in str(e.filename) else self.path
            raise ScenarioError(f"{self.path}: cannot write the results into {where} "
                                f"({e.strerror or e})") from None

    def _build(self, inner, build):
        inner.mkdir()
        build(inner)
        names, made = _walk(inner, inner) if inner.is_dir() else (set(), set())
        names.discard(MANIFEST)
        odd = [n for n in names if not _regular(inner / n)]
        if odd:
            raise RuntimeError(f"results are not regular files: {_short_list(odd)}")
        return names, made

    def _commit_swap(self, build):
        parent = self.path.absolute().parent
        parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f"{STAGING_PREFIX}{self.path.name}-",
                                        dir=parent))
        inner, old, moved = staging / "out", staging / "old", []
        try:
            names, made = self._build(inner, build)
            existed = self.path.is_dir()
            if existed and not self._swappable():       # the user added files meanwhile
                shutil.rmtree(staging, ignore_errors=True)
                return self._commit_files(build)
            os.chmod(inner, stat.S_IMODE(os.stat(self.path).st_mode) if existed
                     else 0o777 & ~_umask())
            write_manifest(inner, {"command": self.command,
                                   "scenario_hash": self.scenario_hash,
                                   "files": sorted(names), "folders": sorted(made)})
            if existed:
                for name in INTERNAL:                   # the cache stays with the folder
                    if (self.path / name).exists() or (self.path / name).is_symlink():
                        os.replace(self.path / name, inner / name)
                        moved.append(name)
                try:
                    os.replace(self.path, old)
                except OSError:              # cannot be renamed (a mount point, ...)
                    for name in moved:
                        os.replace(inner / name, self.path / name)
                    moved = []
                    shutil.rmtree(staging, ignore_errors=True)
                    return self._commit_files(build)
            os.replace(inner, self.path)
        except BaseException:
            if not self.path.exists() and old.exists():
                os.replace(old, self.path)              # the old results back in place
            for name in moved:
                if inner.is_dir() and not (self.path / name).exists():
                    os.replace(inner / name, self.path / name)
            raise
        finally:
            if self.path.exists() or not old.exists():   # (never the only old results)
                shutil.rmtree(staging, ignore_errors=True)
        return sorted(names)

    def _commit_files(self, build):
        self.path.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=self.path))
        try:
            names, _ = self._build(staging / "out", build)
            inner = staging / "out"
            self.check_names(names)
            self._check_now(names)
            new_dirs = {p for n in names for p in _parents(n)
                        if not (self.path / p).is_dir()}
            # ownership is written down before the files appear, so that an interruption
            # leaves every file of mcstudy's listed
            self._manifest(self.owned | names, self.folders | new_dirs)
            for n in sorted(names, key=lambda n: (n == "index.html", n)):
                dst = self.path / n
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(inner / n, dst)
            for n in sorted(self.owned - names):
                p = self.path / n
                if _real_parents(self.path, n) and _regular(p):
                    p.unlink()
            folders = self.folders | new_dirs
            for d in sorted(folders, key=lambda d: -d.count("/")):
                p = self.path / d
                if (_real_parents(self.path, d) and p.is_dir() and not p.is_symlink()
                        and not any(p.iterdir())):
                    p.rmdir()
            self._manifest(names, {d for d in folders if (self.path / d).is_dir()})
        finally:
            shutil.rmtree(staging, ignore_errors=True)
        return sorted(names)


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_manifest(folder, doc):
    """Write the manifest atomically."""
    fd, tmp = tempfile.mkstemp(prefix=".manifest.", dir=folder)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(doc, indent=1) + "\n")
        os.replace(tmp, Path(folder) / MANIFEST)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def check_writable(path, what="output folder"):
    """Refuse a path that cannot be created or written (by really creating and removing
    a temporary folder where it would go), before any work."""
    text = str(path)
    if text.strip() == "":
        raise ScenarioError(f"{what} {text!r}: empty path")
    if "\0" in text:
        raise ScenarioError(f"{what} {text!r}: the path contains a NUL character")
    try:
        p = Path(path).resolve()
    except (OSError, RuntimeError):
        raise ScenarioError(f"{path}: {what} path cannot be resolved (symbolic link "
                            "loop?)") from None
    probe = p
    while not probe.exists():
        if probe.is_symlink():
            raise ScenarioError(f"{path}: {what} path goes through a broken symbolic link")
        probe = probe.parent
    if not probe.is_dir():
        raise ScenarioError(f"{path}: {what} is inside a file, not a folder")
    try:
        Path(tempfile.mkdtemp(prefix=".mcstudy-probe-", dir=probe)).rmdir()
    except OSError as e:
        raise ScenarioError(f"{path}: {what} is not writable ({e.strerror})") from None


def claim(path, command, scenario_hash, force=False, names=()):
    """Check an output folder before a command works for it.

    Parameters
    ----------
    path : str or Path
        The folder (created at :meth:`OutputFolder.commit`; ``.`` is fine).
    command : str
        The command that writes (``"run"``, ``"sweep"``, ...).
    scenario_hash : str
    force : bool
        Write beside files mcstudy did not write, and replace results of another
        scenario or command. Files mcstudy did not write are still never touched.
    names : iterable of str
        Paths (relative to the folder, ``/``-separated; one ending in ``/`` is a folder
        the results go into) the command will write, when known now: collisions with
        files mcstudy did not write are then refused before the work.

    Returns
    -------
    OutputFolder

    Raises
    ------
    ScenarioError
        One line: what the folder holds and what to do.
    """
    check_writable(path)
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ScenarioError(f"{path}: output folder is a file, not a folder")
    folder = OutputFolder(p, command, scenario_hash)
    if not p.exists():
        return folder
    manifest = read_manifest(p)
    if manifest is None:
        raise ScenarioError(f"{path}: its {MANIFEST} is unreadable, so mcstudy cannot tell "
                            "its files from yours; remove it or choose another folder")
    files, dirs = _walk(p, path)
    listed = set(manifest.get("files", []))
    folder.owned = {n for n in listed & files if _regular(p / n)}
    old_dirs = listed & dirs                      # listed by a folder-level manifest
    folder.legacy = {n for n in files - folder.owned
                     if _legacy_name(n, old_dirs) and _regular(p / n)}
    folder.folders = (set(manifest.get("folders", [])) | old_dirs) & dirs
    folder.foreign = files - folder.owned - folder.legacy
    if folder.foreign and not force:
        raise ScenarioError(
            f"{path}: holds files mcstudy did not write ({_short_list(folder.foreign)}); "
            "choose an empty or new folder, or --force to write beside them (they are "
            "kept)")
    if (folder.owned or folder.legacy) and not force:
        if manifest.get("command") != command:
            raise ScenarioError(
                f"{path}: holds the results of `mcstudy {manifest.get('command')}`; choose "
                "another folder, or --force to replace them")
        if manifest.get("scenario_hash") != scenario_hash:
            raise ScenarioError(
                f"{path}: holds results of another scenario (hash "
                f"{str(manifest.get('scenario_hash'))[:12]}, now {scenario_hash[:12]}); "
                "choose another folder, or --force to replace them")
    folder.check_names(names)
    _check_writable_inside(p, names)
    return folder


def _check_writable_inside(root, names):
    """Refuse, before the work, an existing folder or sub-folder that results named
    ``names`` go into and that cannot be written."""
    dirs = {"."} | {q for n in names for q in _parents(n.rstrip("/"))} | {
        n.rstrip("/") for n in names if n.endswith("/")}
    for d in sorted(dirs):
        q = Path(root) / d
        if q.is_dir() and not q.is_symlink() and not os.access(q, os.W_OK | os.X_OK):
            raise ScenarioError(f"{root}: output folder {d} is not writable (permission "
                                "denied)")


#: Entries mcstudy writes in a checkpoint folder (``<out>.partial``): its manifest, the
#: chunk files and their temporary names while they are written.
CHECKPOINT_NAMES = ("manifest.json", "chunk-*.npz", ".chunk-*.npz.*", ".manifest.json.*")


def checkpoint_foreign(folder):
    """Names of the entries of the checkpoint folder ``folder`` that mcstudy did not
    write (anything but :data:`CHECKPOINT_NAMES` as regular files), sorted; [] when the
    folder does not exist."""
    p = Path(folder)
    if not p.exists() and not p.is_symlink():
        return []
    if p.is_symlink() or not p.is_dir():
        return [p.name]
    return sorted(e.name for e in os.scandir(p) if e.is_symlink() or not e.is_file()
                  or not any(fnmatchcase(e.name, pat) for pat in CHECKPOINT_NAMES))


def remove_checkpoint(folder):
    """Remove the files mcstudy wrote in a checkpoint folder, then the folder if that
    left it empty; anything else stays where it is."""
    p = Path(folder)
    if p.is_symlink() or not p.is_dir():
        return
    foreign = set(checkpoint_foreign(p))
    for e in os.scandir(p):
        if e.name not in foreign:
            Path(e.path).unlink(missing_ok=True)
    try:
        p.rmdir()
    except OSError:
        pass                                 # something of the user's is left there


def claim_file(path, marker, force=False):
    """Check a single output file before the work: its folder must be creatable and
    writable, and an existing file is replaced only if mcstudy wrote it (its text starts
    with ``marker``), or with ``force`` never (a file mcstudy did not write is kept).

    Raises
    ------
    ScenarioError
    """
    if str(path).strip() == "":
        raise ScenarioError(f"output file {str(path)!r}: empty path")
    p = Path(path)
    check_writable(p.parent, "output file's folder")
    if p.is_dir():
        raise ScenarioError(f"{path}: output file is a folder")
    if p.exists() or p.is_symlink():
        try:
            with open(p, "rb") as f:
                head = f.read(len(marker.encode()))
        except OSError:
            head = b""
        if p.is_symlink() or not p.is_file() or head != marker.encode():
            raise ScenarioError(f"{path}: exists and mcstudy did not write it; choose "
                                "another output file")
