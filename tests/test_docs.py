"""The manual builds, the README stays short and points into it, and the architecture
page lists the package as it is.

mkdocs, mkdocs-material and mkdocstrings are in the ``test`` extra, so the build runs
(and must pass) wherever the suite runs; it is not skipped when they are missing.
"""

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
README_LIMIT = 12_000

# [text](target) outside code; images too. Autolinks and reference links are not used.
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^```.*?^```", re.S | re.M)


def _mkdocs():
    exe = Path(sys.executable).with_name("mkdocs")
    assert exe.exists(), f"{exe} missing: install the test extra (pip install -e '.[test]')"
    return exe


def test_manual_builds_strict(tmp_path):
    """``mkdocs build --strict``: every page in the nav, every link and anchor, every
    ``:::`` API directive resolves, and no docstring fails to render."""
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1", "PYTHONPATH": str(ROOT)}
    out = subprocess.run([str(_mkdocs()), "build", "--strict", "--site-dir",
                          str(tmp_path / "site")], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    site = tmp_path / "site"
    assert (site / "index.html").is_file()
    api = (site / "api.html").read_text(encoding="utf-8")
    # The API page documents every public name (a directive that renders nothing is no
    # reference): each function and result class of ``mcstudy.__all__`` has its entry.
    import mcstudy
    public = [n for n in mcstudy.__all__ if n not in ("__version__", "Scenario", "ScenarioError")]
    missing = [n for n in public if not re.search(rf'id="mcstudy(\.\w+)*\.{n}"', api)]
    assert not missing, f"docs/api.md documents no {missing}: add a ::: directive for each"
    assert 'id="mcstudy.config.scenario.Scenario"' in api


def _links(markdown):
    return LINK.findall(FENCE.sub("", markdown))


def test_readme_is_short():
    size = len((ROOT / "README.md").read_text(encoding="utf-8"))
    assert size <= README_LIMIT, f"README.md has {size} characters (limit {README_LIMIT})"


def test_readme_links_into_docs_resolve():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    links = [t for t in _links(text) if not re.match(r"[a-z]+:", t)]
    into_docs = [t for t in links if t.split("#")[0].startswith("docs/")]
    assert len(into_docs) >= 10, "the README should link into the manual"
    for target in links:
        path, _, anchor = target.partition("#")
        f = ROOT / path
        assert f.exists(), f"README.md links to {target}, which does not exist"
        if anchor:
            assert f.suffix == ".md", target
            assert anchor in _anchors(f.read_text(encoding="utf-8")), \
                f"README.md links to {target}: no such heading in {path}"


def _anchors(markdown):
    """Heading anchors the way mkdocs' toc extension makes them (default slugify)."""
    out = set()
    for line in FENCE.sub("", markdown).splitlines():
        m = re.match(r"#+\s+(.*)", line)
        if m:
            s = re.sub(r"[^\w\s-]", "", m.group(1).replace("`", "")).strip().lower()
            out.add(re.sub(r"[-\s]+", "-", s))
    return out


def test_strict_build_checks_nav_and_links():
    """The strict build fails on a page left out of the nav, a broken link or anchor
    only because mkdocs.yml turns those validations into warnings; keep them on."""
    import yaml
    cfg = yaml.safe_load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"))
    assert cfg["strict"] is True
    v = cfg["validation"]
    assert v["nav"]["omitted_files"] == v["nav"]["not_found"] == "warn"
    assert v["links"]["not_found"] == v["links"]["anchors"] == "warn"


def _tree_block():
    text = (DOCS / "developer.md").read_text(encoding="utf-8")
    m = re.search(r"<!-- package-tree -->\s*```text\n(.*?)```", text, re.S)
    assert m, "docs/developer.md has no package tree block"
    return m.group(1)


def _tree_files(block):
    """Paths of the ``.py`` files a two-space-indented tree lists."""
    stack, files = [], set()
    for line in block.splitlines():
        if not line.strip():
            continue
        indent = (len(line) - len(line.lstrip(" "))) // 2
        name = line.split()[0]
        stack = stack[:indent] + [name.rstrip("/")]
        if name.endswith(".py"):
            files.add("/".join(stack))
    return files


def test_tree_parser_reads_nesting():
    block = "mcstudy/\n  a.py   x\n  sub/\n    b.py  y\n  c.py\n"
    assert _tree_files(block) == {"mcstudy/a.py", "mcstudy/sub/b.py", "mcstudy/c.py"}


def test_architecture_page_matches_the_package():
    listed = _tree_files(_tree_block())
    actual = {p.relative_to(ROOT).as_posix() for p in (ROOT / "mcstudy").rglob("*.py")}
    missing, extra = sorted(actual - listed), sorted(listed - actual)
    assert not missing and not extra, (
        "docs/developer.md's package tree is out of date: "
        f"not listed {missing}, listed but absent {extra}")


def _resolve(dotted):
    """Import the longest module prefix of ``dotted`` and look the rest up on it."""
    import importlib
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ModuleNotFoundError:
            continue
        for name in parts[i:]:
            obj = getattr(obj, name)
        return obj
    raise ModuleNotFoundError(dotted)


def test_names_the_manual_cites_exist():
    """Every ``mcstudy.x.y`` the manual or the README names in code (inline, or in a
    Python block) is a real module or attribute, so a rename cannot leave the manual
    pointing at nothing."""
    cited = {}
    for f in [ROOT / "README.md", *DOCS.rglob("*.md")]:
        text = f.read_text(encoding="utf-8")
        python = "\n".join(re.findall(r"^```python\n(.*?)^```", text, re.S | re.M))
        names = re.findall(r"`(mcstudy(?:\.[A-Za-z_]\w*)+)", text) + \
            re.findall(r"\b(mcstudy(?:\.[A-Za-z_]\w*)+)", python)
        for name in names:
            cited.setdefault(name, f.relative_to(ROOT).as_posix())
    assert len(cited) > 20
    broken = []
    for name, where in sorted(cited.items()):
        try:
            _resolve(name)
        except (ImportError, AttributeError):
            broken.append(f"{name} ({where})")
    assert not broken, "the manual cites names that do not exist: " + ", ".join(broken)


def _python_blocks():
    """The Python blocks of the README and the manual that are whole programs (they
    start with ``import mcstudy``), with where each first appears (a block repeated
    word for word, like the README's on the manual's first page, runs once)."""
    blocks = []
    for f in [ROOT / "README.md", *sorted(DOCS.rglob("*.md"))]:
        text = f.read_text(encoding="utf-8")
        for code in re.findall(r"^```python\n(.*?)^```", text, re.S | re.M):
            if code.startswith("import mcstudy\n") and code not in {c for _, c in blocks}:
                blocks.append((f.relative_to(ROOT).as_posix(), code))
    return blocks


def test_python_blocks_of_the_manual_run(tmp_path):
    """Each block runs, as written, from a folder where ``scenarios/`` is the
    repository's (the way a user runs them from a checkout); all in one interpreter."""
    blocks = _python_blocks()
    assert blocks and blocks[0][0] == "README.md"
    (tmp_path / "scenarios").symlink_to(ROOT / "scenarios")
    script = "\n".join(f"print('--- block from {where}', flush=True)\n"
                       f"exec(compile({code!r}, {where!r}, 'exec'), {{}})"
                       for where, code in blocks)
    env = {**os.environ, "MPLBACKEND": "Agg", "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert out.stdout.count("--- block from") == len(blocks)


def test_command_line_page_covers_every_command_and_flag():
    """Every command of ``mcstudy`` has a section on docs/cli.md, and every flag of it
    is named there, so a new command or flag cannot go undocumented."""
    import argparse

    from mcstudy.cli.main import build_parser
    page = (DOCS / "cli.md").read_text(encoding="utf-8")
    headings = " ".join(re.findall(r"^##+ (.*)$", page, re.M))
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    missing = []
    for name, parser in sub.choices.items():
        if f"`{name}`" not in headings:
            missing.append(f"section for {name}")
        for action in parser._actions:
            for flag in action.option_strings:
                if flag not in ("-h", "--help") and f"`{flag}" not in page:
                    missing.append(f"{name} {flag}")
    assert not missing, f"docs/cli.md does not document: {missing}"
