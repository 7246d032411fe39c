"""The structure figures of tests/spine_metrics.py count what they say."""

import ast

from tests import spine_metrics as sm


def _first(code):
    return sm._private_import(ast.parse(code).body[0])


def test_private_imports_are_found_and_public_ones_are_not():
    assert _first("from scipy.special._ufuncs import _beta_ppf") == "scipy.special._ufuncs._beta_ppf"
    assert _first("from numba.np.random import _constants") == "numba.np.random._constants"
    assert _first("import numpy._core") == "numpy._core"
    assert _first("from numba.extending import intrinsic") == "numba.extending.intrinsic"
    assert _first("from llvmlite import ir") == "llvmlite.ir"
    for public in ("from scipy.special import betaincinv", "import numpy as np",
                   "from numba.extending import overload", "from mcstudy.sim._kernels import x",
                   "from ._kernels import x", "import llvmlite.binding"):
        assert _first(public) is None, public


def test_function_imports_are_split_by_owner():
    tree = ast.parse("import os\n"
                     "def f():\n    import numpy\n    from mcstudy.x import y\n"
                     "    from . import z\n    if 1:\n        import scipy.stats\n"
                     "    def g():\n        import json\n")
    assert sm._function_imports(tree) == (2, 3)         # os is at module level


def test_the_package_figures_add_up():
    m = sm.metrics()
    total = sum(len(p.read_text().splitlines()) for p in sm._files())
    assert m["lines"] == total and m["largest_module"][1] <= total
    assert m["string_subscripts"] > 0
    assert all(":" in p for p in m["private_imports"])
