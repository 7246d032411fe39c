"""Output folders that mcstudy owns, never takes over.

A command writes its results into a folder through :func:`claim` (before any work:
checks the path and what the folder holds) and :meth:`OutputFolder.commit` (after the
work: moves each file into place atomically). The folder's manifest,
``.mcstudy-manifest.json``, lists the files mcstudy wrote there, the command and the
scenario hash. The rules:

- a folder holding files the manifest does not list (the user's own files) is refused,
  with one line, unless ``force``; even with ``force`` those files are never deleted or
  overwritten (a result whose name collides with one is refused);
- a folder holding the results of another scenario hash, or of another command, is
  refused unless ``force`` (then those results, which mcstudy wrote, are replaced);
- a command replaces only the files it owns, each atomically (``os.replace``), and
  removes its own files that the new results no longer have; the manifest is rewritten
  atomically last.

Everything that can be checked before the work is checked in :func:`claim`, so a refusal
costs nothing and writes nothing.
"""

import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from mcstudy.config.scenario import ScenarioError

MANIFEST = ".mcstudy-manifest.json"
STAGING_PREFIX = ".mcstudy-tmp-"
#: Entries mcstudy keeps in result folders besides the listed files: its caches.
INTERNAL = (".cache",)


def _short_list(names, k=3):
    names = sorted(names)
    more = f" and {len(names) - k} more" if len(names) > k else ""
    return ", ".join(names[:k]) + more


def read_manifest(folder):
    """The manifest of ``folder`` as a dict, {} when absent, None when unreadable."""
    f = Path(folder) / MANIFEST
    if not f.exists():
        return {}
    try:
        doc = json.loads(f.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(doc, dict) or not isinstance(doc.get("files"), list) or not all(
            isinstance(n, str) for n in doc["files"]):
        return None
    return doc


def _owned_elsewhere(entry):
    """True for an entry mcstudy owns without this manifest listing it: a sub-folder
    with its own manifest, a checkpoint folder, a cache, a staging folder of ours."""
    name = entry.name
    if name == MANIFEST or name in INTERNAL or name.startswith(STAGING_PREFIX):
        return True
    if entry.is_dir() and not entry.is_symlink():
        return name.endswith(".partial") or (entry / MANIFEST).is_file()
    return False


@dataclass
class OutputFolder:
    """A folder claimed by a command (see :func:`claim`)."""

    path: Path
    command: str
    scenario_hash: str
    owned: set = field(default_factory=set)      # names listed by the old manifest
    foreign: set = field(default_factory=set)    # names mcstudy did not write

    def check_names(self, names):
        """Refuse results whose names collide with files mcstudy did not write."""
        clash = self.foreign & set(names)
        if clash:
            raise ScenarioError(
                f"{self.path}: would overwrite {_short_list(clash)}, which mcstudy did not "
                "write; choose another output folder")

    def commit(self, build):
        """Call ``build(staging)`` to write the results into a staging folder inside the
        output folder, then move each of them into place atomically, remove this
        command's old files the new results lack, and rewrite the manifest.

        Returns
        -------
        list of str
            The names written.
        """
        self.path.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=self.path))
        try:
            inner = staging / "out"
            build(inner)
            names = sorted(e.name for e in inner.iterdir()) if inner.is_dir() else []
            names = [n for n in names if n != MANIFEST]
            self.check_names(names)
            # which names changed hands: the manifest goes last, so until it is written
            # the old one still lists the old names (a crash leaves no file unowned)
            for n in names:
                src, dst = inner / n, self.path / n
                if src.is_dir() and dst.is_dir() and not dst.is_symlink():
                    old = staging / f"old-{n}"
                    os.replace(dst, old)
                os.replace(src, dst)
            for n in sorted(self.owned - set(names)):
                p = self.path / n
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p, ignore_errors=True)
                elif p.exists() or p.is_symlink():
                    p.unlink()
            write_manifest(self.path, {"command": self.command,
                                       "scenario_hash": self.scenario_hash, "files": names})
        finally:
            shutil.rmtree(staging, ignore_errors=True)
        return names


    def record(self):
        """After a command that wrote its folder itself (``mcstudy report``): list as
        this command's every entry that is not the user's nor owned elsewhere."""
        names = sorted(e.name for e in self.path.iterdir() if e.name not in self.foreign
                       and not _owned_elsewhere(e))
        write_manifest(self.path, {"command": self.command,
                                   "scenario_hash": self.scenario_hash, "files": names})
        return names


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
        File names the command will write, when known now (collisions with files mcstudy
        did not write are then refused before the work).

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
    try:
        entries = list(p.iterdir())
    except OSError as e:
        raise ScenarioError(f"{path}: output folder cannot be listed ({e.strerror})") from None
    manifest = read_manifest(p)
    if manifest is None:
        raise ScenarioError(f"{path}: its {MANIFEST} is unreadable, so mcstudy cannot tell "
                            "its files from yours; remove it or choose another folder")
    listed = set(manifest.get("files", []))
    present = {e.name for e in entries}
    folder.owned = listed & present
    folder.foreign = {e.name for e in entries if e.name not in listed
                      and not _owned_elsewhere(e)}
    if folder.foreign and not force:
        raise ScenarioError(
            f"{path}: holds files mcstudy did not write ({_short_list(folder.foreign)}); "
            "choose an empty or new folder, or --force to write beside them (they are "
            "kept)")
    if folder.owned and not force:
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
    return folder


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
        if not p.is_file() or head != marker.encode():
            raise ScenarioError(f"{path}: exists and mcstudy did not write it; choose "
                                "another output file")
