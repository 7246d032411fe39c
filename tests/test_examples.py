"""Every script in examples/ runs as a user would run it, and produces what it says.

Each example runs as ``python examples/NAME.py`` in a fresh temporary folder (its
outputs land there) with ``MPLBACKEND=Agg``, so figures are written, never shown.
"""

import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))
LABELS = ["beta_1", "beta_2", "beta_3"] + [f"gamma_{i}{j}" for i in (1, 2, 3)
                                           for j in (1, 2, 3)] + \
    ["nu_1", "nu_2", "nu_3", "rho_1", "rho_2", "rho_3", "delta_1", "delta_2", "df_1",
     "df_2", "alpha"]


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def check_covariance_observability(out, stdout):
    rows = _rows(out / "covariance.csv")
    assert [r["label"] for r in rows] == LABELS
    for r in rows:
        prior, post, ratio = float(r["prior_sd"]), float(r["posterior_sd"]), float(r["ratio"])
        assert 0.0 < ratio <= 1.0 and post <= prior
        assert abs(post / prior - ratio) <= 1e-9 * ratio
    obs = _rows(out / "observability.csv")
    assert [r["label"] for r in obs] == LABELS
    assert "stationary platform: rank" in stdout
    assert "Earth rate off, null direction" in stdout


def check_montecarlo_consistency(out, stdout):
    doc = json.loads((out / "montecarlo.json").read_text())
    assert doc["seeds"] == 20 and doc["truth"] == "nonlinear"
    assert set(doc["estimators"]) == {"linear", "iterated"}
    for e in doc["estimators"].values():
        assert len(e["parameters"]) == 23 and set(e["groups"]) == {
            "beta", "gamma", "nu", "rho", "delta", "df", "alpha"}
    # What the example shows: the paper's linear filter against the nonlinear platform
    # is grossly inconsistent (with these 20 fixed seeds its ANEES is about 5e5 against a
    # band that ends near 26: deterministic, and far from any edge).
    lin = doc["estimators"]["linear"]
    assert not lin["consistent"] and lin["anees"] > 100 * lin["anees_band"][1]
    control = json.loads((out / "control.json").read_text())
    assert control["truth"] == "linear" and set(control["estimators"]) == {"linear"}
    assert _rows(out / "montecarlo.csv")
    assert stdout.count("ANEES") == 3


def check_tilt_sweep(out, stdout):
    png = (out / "tilt_sweep.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    rows = _rows(out / "sweep.csv")
    assert len(rows) == 4 * 23 and {r["label"] for r in rows} == set(LABELS)
    assert stdout.count("calibrated flight") == 4


CHECKS = {"covariance_observability": check_covariance_observability,
          "montecarlo_consistency": check_montecarlo_consistency,
          "tilt_sweep": check_tilt_sweep}


def test_there_are_examples_and_each_is_checked():
    names = {p.stem for p in EXAMPLES}
    assert len(names) >= 3
    assert names == set(CHECKS), f"examples without a check (or checks without one): " \
                                 f"{sorted(names ^ set(CHECKS))}"


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_example_is_a_percent_script_on_the_public_api(path):
    """A jupytext percent script (opens as a notebook), that uses only ``mcstudy.NAME``
    from the public API, never an internal module."""
    src = path.read_text(encoding="utf-8")
    assert "format_name: percent" in src and src.count("# %%") >= 3
    assert re.search(r"^import mcstudy$", src, re.M)
    assert not re.search(r"(from|import) mcstudy\.", src), "import the public API only"
    import mcstudy
    used = set(re.findall(r"\bmcstudy\.([a-z_]+)\(", src))
    assert used and used <= set(mcstudy.__all__), sorted(used - set(mcstudy.__all__))


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_example_runs(path, tmp_path):
    env = {**os.environ, "MPLBACKEND": "Agg", "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, str(path)], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    CHECKS[path.stem](tmp_path, out.stdout)
