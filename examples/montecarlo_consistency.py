# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Does the filter's covariance tell the truth? A Monte Carlo consistency study
#
# On a short program (the paper's three turns at 180 deg/h, 1 h), 20 random truths are
# simulated with the nonlinear platform model, and both estimators run on the same
# measurements: `linear` (the paper's Kalman filter) and `iterated` (a Gauss-Newton
# smoother that relinearizes about its own estimate). The ANEES, the mean over seeds of
# each seed's normalized estimation error squared, must lie in its chi-square band for
# a consistent estimator. The control case replaces the truth by the filter's own
# linear model, where `linear` must be consistent.
#
# Writes `montecarlo.json`, `montecarlo.csv` and `control.json` into the current folder.
# A real study uses more seeds (`mcstudy run` defaults to 200).

# %%
import json
from pathlib import Path

import mcstudy

try:
    ROOT = Path(__file__).resolve().parents[1]
except NameError:                       # run as a notebook from examples/
    ROOT = Path.cwd().parent
scenario = mcstudy.load_scenario(ROOT / "scenarios" / "ci-consistency.toml")


def verdicts(doc):
    for name, e in doc["estimators"].items():
        lo, hi = e["anees_band"]
        bad = [g for g, v in e["groups"].items() if not v["consistent"]]
        print(f"{name:>9}: ANEES {e['anees']:.4g} in [{lo:.2f}, {hi:.2f}]? "
              f"{'consistent' if e['consistent'] else 'INCONSISTENT'}; "
              f"groups outside their band: {', '.join(bad) or 'none'}; "
              f"{e['diverged']} of {doc['seeds']} seeds diverged")


# %% [markdown]
# ## Against the nonlinear truth

# %%
mc = mcstudy.run_montecarlo(scenario, seeds=20, jobs=1, estimators=["linear", "iterated"])
doc = mc.to_dict()                      # the `mcstudy run --json` document
verdicts(doc)
Path("montecarlo.json").write_text(json.dumps(doc))
mc.to_frame().to_csv("montecarlo.csv", index=False)

# %% [markdown]
# Per parameter, `rms_over_sd` is the RMS of error / sigma over seeds (1 for a consistent
# estimator), with its 95% interval.

# %%
for name in ("linear", "iterated"):
    rows = doc["estimators"][name]["parameters"]
    worst = sorted(rows, key=lambda p: -p["rms_over_sd"])[:4]
    print(name, ", ".join(f"{p['label']} {p['rms_over_sd']:.2f} "
                          f"[{p['rms_over_sd_ci'][0]:.2f}, {p['rms_over_sd_ci'][1]:.2f}]"
                          for p in worst))

# %% [markdown]
# ## The control case: the truth is the filter's own model

# %%
control = mcstudy.run_montecarlo(scenario, seeds=20, jobs=1, estimators=["linear"],
                                 truth="linear")
verdicts(control.to_dict())
Path("control.json").write_text(json.dumps(control.to_dict()))
