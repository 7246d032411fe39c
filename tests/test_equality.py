"""The one comparison of stored figures (tests/equality.py): what it lets through and what
it reports. Exact: no statistics."""

import math

import numpy as np
import pytest
from equality import (
    Tolerance,
    assert_close,
    csv_differences,
    csv_max_relative,
    differences,
    max_relative,
    text_differences,
)

TOL = Tolerance(1e-8, 0.0, "test")


def test_tolerance_is_relative_plus_absolute():
    t = Tolerance(1e-8, 1e-12)
    assert t.holds(1.0 + 0.9e-8, 1.0) and not t.holds(1.0 + 1.1e-8, 1.0)
    assert t.holds(0.9e-12, 0.0) and not t.holds(1.1e-12, 0.0)
    assert t.holds(math.nan, math.nan) and not t.holds(math.nan, 1.0)
    assert not t.holds(1.0, math.nan)
    assert t.holds(math.inf, math.inf) and not t.holds(math.inf, -math.inf)
    assert not t.holds(1e308, math.inf)


def test_documents_extend_but_never_change():
    old = {"a": [1, {"b": 2.0}], "flag": True, "name": "x"}
    assert differences({"a": [1, {"b": 2.0}], "flag": True, "name": "x", "new": 3}, old,
                       TOL) == []
    assert differences({"a": [1, {"b": 2.0 * (1 + 1e-9)}], "flag": True, "name": "x"},
                       old, TOL) == []
    assert differences({"a": [1, {"b": 2.0 * (1 + 1e-7)}], "flag": True, "name": "x"},
                       old, TOL)[0].startswith("$.a[1].b: ")
    assert differences({"a": [2, {"b": 2.0}], "flag": True, "name": "x"}, old, TOL) == [
        "$.a[0]: 2 instead of 1"]                                  # integers exact
    assert differences({"a": [1, {"b": 2.0}], "flag": False, "name": "x"}, old, TOL) == [
        "$.flag: False instead of True"]                           # verdicts exact
    assert differences({"a": [1, {"b": 2.0}], "flag": 1, "name": "x"}, old, TOL) == [
        "$.flag: 1 instead of True"]                               # not a boolean
    assert differences({"a": [1, {"b": 2.0}], "flag": True, "name": "y"}, old, TOL) == [
        "$.name: 'y' instead of 'x'"]
    assert differences({"a": [1], "flag": True, "name": "x"}, old, TOL) == [
        "$.a: list of another length"]
    assert differences({"a": [1, {"b": 2.0}], "name": "x"}, old, TOL) == ["$.flag: missing"]
    assert differences({"a": [1, {"b": 2}], "flag": True, "name": "x"}, old, TOL) == [
        "$.a[1].b: 2 instead of 2.0"]                              # a float became an int


def test_a_tolerance_per_path():
    old = {"small": 1.0, "loose": 1.0}
    new = {"small": 1.0 + 1e-7, "loose": 1.0 + 1e-7}
    tol = lambda where: Tolerance(1e-6) if where.endswith("loose") else TOL  # noqa: E731
    assert differences(new, old, tol) == [
        f"$.small: {1.0 + 1e-7!r} instead of 1.0 (1e-07 relative, tolerance 1e-08)"]


def test_arrays_through_assert_close():
    a = np.array([1.0, 2.0, 3.0])
    assert_close(a * (1 + 1e-9), a, TOL)
    with pytest.raises(AssertionError, match=r"x\[2\]"):
        assert_close(a * np.array([1, 1, 1 + 1e-6]), a, TOL, "x")


def test_csv_cells():
    old = "label,n,value\nbeta_1,3,0.5\nbeta_2,4,1e-05\n"
    assert csv_differences("label,n,value\nbeta_1,3,0.5000000001\nbeta_2,4,1e-05\n", old,
                           TOL, "t") == []
    assert csv_differences("label,n,value\nbeta_1,3,0.50001\nbeta_2,4,1e-05\n", old, TOL,
                           "t")[0].startswith("t row 1 value: 0.50001 instead of 0.5")
    assert csv_differences("label,n,value\nbeta_1,5,0.5\nbeta_2,4,1e-05\n", old, TOL,
                           "t") == ["t row 1 n: '5' instead of '3'"]
    assert csv_differences("label,n,value\nbeta_9,3,0.5\nbeta_2,4,1e-05\n", old, TOL,
                           "t") == ["t row 1 label: 'beta_9' instead of 'beta_1'"]
    assert csv_differences("label,n,v\nbeta_1,3,0.5\nbeta_2,4,1e-05\n", old, TOL,
                           "t")[0].startswith("t: header")
    assert csv_differences("label,n,value\nbeta_1,3,0.5\n", old, TOL, "t") == [
        "t: 1 rows instead of 2"]
    assert csv_differences("label,n,value\nbeta_1,3,True\nbeta_2,4,1e-05\n",
                           "label,n,value\nbeta_1,3,False\nbeta_2,4,1e-05\n", TOL, "t") == [
        "t row 1 value: 'True' instead of 'False'"]


def test_printed_numbers_may_change_their_last_digit_only():
    old = "ANEES 23.41 in [18.2, 28.9] over 6 seeds\n"
    assert text_differences("ANEES 23.42 in [18.2, 28.9] over 6 seeds\n", old, TOL, "p") == []
    assert text_differences("ANEES 23.43 in [18.2, 28.9] over 6 seeds\n", old, TOL, "p")
    assert text_differences("ANEES 23.41 in [18.2, 28.9] over 7 seeds\n", old, TOL, "p")
    assert text_differences("ANEES 23.41 in [18.2, 28.9] over 6 runs\n", old, TOL, "p")
    assert text_differences("ANEES 23.41 in [18.2, 28.9]\nover 6 seeds\n", old, TOL, "p")
    assert text_differences("x 1.2345e-05\n", "x 1.2346e-05\n", TOL, "p") == []
    assert text_differences("x 1.2347e-05\n", "x 1.2345e-05\n", TOL, "p")


def test_max_relative_names_the_largest_change():
    r, where = max_relative({"a": [1.0, 2.0 * (1 + 1e-9)], "b": 3.0},
                            {"a": [1.0, 2.0], "b": 3.0 * (1 + 1e-12)})
    assert where == "$.a[1]" and r == pytest.approx(1e-9, rel=1e-6)


def test_csv_max_relative_names_the_largest_change():
    old = "a,b\n1.0,x\n2.0,y\n"
    assert csv_max_relative("a,b\n1.0,x\n2.000002,y\n", old) == (
        pytest.approx(1e-6, rel=1e-6), "row 2 a")
    assert csv_max_relative(old, old) == (0.0, "")
    assert csv_max_relative("a,b\n1.0,x\n", old) == (0.0, "")
