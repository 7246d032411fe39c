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
    # The API page really rendered docstrings (a directive that renders nothing is no
    # reference): the loader's own docstring text appears.
    assert "load_scenario" in api and "ScenarioError" in api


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
