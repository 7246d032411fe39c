"""Every function that ``make mutate`` hands to mutmut by name exists, so a renamed or
removed function cannot leave the mutation scope silently."""

import importlib
import inspect

import pytest

from tests.mutants.scope import FUNCTIONS, WHOLE


@pytest.mark.parametrize("module", sorted(FUNCTIONS))
def test_every_scoped_function_is_in_its_module(module):
    mod = importlib.import_module(module)
    for name in FUNCTIONS[module]:
        parts = name[1:].split("ǁ") if name.startswith("xǁ") else [name[2:]]
        obj = mod
        for part in filter(None, parts):
            obj = inspect.getattr_static(obj, part)
        assert callable(obj) or isinstance(obj, (property, staticmethod, classmethod)), name


@pytest.mark.parametrize("module", WHOLE)
def test_every_whole_module_imports(module):
    assert inspect.ismodule(importlib.import_module(module))
