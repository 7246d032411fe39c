"""The measured figures of the package's structure, counted from the source.

``python -m tests.spine_metrics [--json]`` prints, for ``mcstudy/``:

- ``lines``: lines of every ``.py`` file; ``largest_module``: the longest one and its lines;
- ``string_subscripts``: subscripts by a string constant (``x["name"]``) in ``report/``,
  ``plotting/`` and ``studies/``;
- ``private_imports``: imports of another library's private module or name (a dotted part
  or an imported name starting with ``_``), LLVM code generation (``llvmlite.ir``,
  ``numba.extending.intrinsic``), and ``sys.meta_path`` or ``gc.freeze``;
- ``function_imports``: import statements inside a function body, of mcstudy's own
  modules and of other libraries;
- ``import_cycles``: pairs of modules that import each other, directly or through others
  (strongly connected components of the import graph, by grimp).

The figures come from Python's own parser (``ast``), so comments and strings do not count.
"""

import argparse
import ast
import json
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "mcstudy"
SUBSCRIPT_DIRS = ("report", "plotting", "studies")
TRICKS = ("ir", "intrinsic")                 # llvmlite.ir, numba.extending.intrinsic


def _files():
    return sorted(PACKAGE.rglob("*.py"))


def _private_import(node):
    """The text of an import of another library's private part, or None."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    elif isinstance(node, ast.ImportFrom) and node.level == 0:
        names = [f"{node.module}.{a.name}" for a in node.names]
    else:
        return None
    for name in names:
        parts = name.split(".")
        if parts[0] != "mcstudy" and (any(p.startswith("_") for p in parts)
                                      or any(t in parts[1:] for t in TRICKS)):
            return name
    return None


def _function_imports(tree):
    """Import statements inside function bodies (each once, nested functions included):
    (of mcstudy's modules, of others)."""
    own = other = 0
    funcs = (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)

    def visit(node, inside):
        nonlocal own, other
        if inside and isinstance(node, ast.ImportFrom):
            mine = node.level > 0 or (node.module or "").split(".")[0] == "mcstudy"
            own, other = own + mine, other + (not mine)
        elif inside and isinstance(node, ast.Import):
            mine = all(a.name.split(".")[0] == "mcstudy" for a in node.names)
            own, other = own + mine, other + (not mine)
        for child in ast.iter_child_nodes(node):
            visit(child, inside or isinstance(node, funcs))
    visit(tree, False)
    return own, other


def _cycles():
    import grimp
    graph = grimp.build_graph("mcstudy")
    modules = sorted(graph.modules)
    index = {m: i for i, m in enumerate(modules)}
    edges = {m: sorted(graph.find_modules_directly_imported_by(m)) for m in modules}
    # Tarjan's strongly connected components
    low, num, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        num[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in num:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], num[w])
        if low[v] == num[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp, key=index.get))
    sys.setrecursionlimit(10000)
    for m in modules:
        if m not in num:
            visit(m)
    return out


def metrics():
    """The figures, as a dict."""
    lines, subs, private, fimports = {}, 0, [], [0, 0]
    for path in _files():
        text = path.read_text()
        rel = path.relative_to(PACKAGE.parent).as_posix()
        lines[rel] = len(text.splitlines())
        tree = ast.parse(text)
        if path.relative_to(PACKAGE).parts[0] in SUBSCRIPT_DIRS:
            subs += sum(isinstance(n, ast.Subscript) and isinstance(n.slice, ast.Constant)
                        and isinstance(n.slice.value, str) for n in ast.walk(tree))
        for node in ast.walk(tree):
            hit = _private_import(node)
            if hit:
                private.append(f"{rel}:{node.lineno}: {hit}")
            if (isinstance(node, ast.Attribute) and node.attr in ("meta_path", "freeze")
                    and isinstance(node.value, ast.Name) and node.value.id in ("sys", "gc")):
                private.append(f"{rel}:{node.lineno}: {node.value.id}.{node.attr}")
        own, other = _function_imports(tree)
        fimports[0] += own
        fimports[1] += other
    largest = max(lines, key=lines.get)
    private.sort(key=lambda t: (t.split(":")[0], int(t.split(":")[1])))
    return {"lines": sum(lines.values()), "largest_module": [largest, lines[largest]],
            "string_subscripts": subs, "private_imports": private,
            "function_imports": {"mcstudy": fimports[0], "other": fimports[1]},
            "import_cycles": _cycles()}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = p.parse_args(argv)
    m = metrics()
    if args.json:
        print(json.dumps(m, indent=1))
        return
    print(f"lines in mcstudy/:            {m['lines']}")
    print(f"largest module:               {m['largest_module'][0]} ({m['largest_module'][1]})")
    print(f"string-key subscripts ({', '.join(SUBSCRIPT_DIRS)}): {m['string_subscripts']}")
    print(f"private imports and tricks:   {len(m['private_imports'])}")
    for line in m["private_imports"]:
        print(f"    {line}")
    fi = m["function_imports"]
    print(f"imports inside functions:     {fi['mcstudy']} of mcstudy's modules, "
          f"{fi['other']} of other libraries")
    print(f"import cycles:                {len(m['import_cycles'])}")
    for comp in m["import_cycles"]:
        print(f"    {' <-> '.join(comp)}")


if __name__ == "__main__":
    main()
