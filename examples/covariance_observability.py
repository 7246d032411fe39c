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
# # Covariance and observability of a calibration program
#
# What does the paper's program (three 60 deg/h turns, 3 h) pin down? The covariance
# analysis gives the paper's filter's posterior/prior sigma per parameter; the
# observability study adds the information-matrix view (weak and exactly null
# directions), the stationary baseline and the case with Earth rate off.
#
# Writes `covariance.csv` and `observability.csv` into the current folder.

# %%
from pathlib import Path

import mcstudy

try:
    ROOT = Path(__file__).resolve().parents[1]
except NameError:                       # run as a notebook from examples/
    ROOT = Path.cwd().parent
scenario = mcstudy.load_scenario(ROOT / "scenarios" / "paper.toml")

# %% [markdown]
# ## Covariance analysis
#
# One row per parameter, in the scenario file's units: prior sd, posterior sd and their
# ratio (near 0: well determined; near 1: the program learns nothing).

# %%
cov = mcstudy.analyze(scenario)
frame = cov.to_frame()
print(frame[["label", "prior_sd", "posterior_sd", "ratio"]].to_string(index=False))
frame.to_csv("covariance.csv", index=False)

# %%
groups = frame.assign(group=frame["label"].str.replace(r"_\d+$", "", regex=True))
print(groups.groupby("group", sort=False)["ratio"].agg(["min", "max"]).round(4))

# %% [markdown]
# ## Three views of observability
#
# `verdict` classifies the covariance ratio (estimated < 0.5 <= partly < 0.9 <= not
# estimated); `verdict_information` asks where the parameter's direction lies among the
# eigenvectors of the information matrix. Where they differ, the parameter is
# borderline.

# %%
obs = mcstudy.observability(scenario)
doc = obs.to_dict()                     # the `mcstudy observability --json` document
for p in doc["parameters"]:
    flag = "" if p["views_agree"] else "   <- views differ"
    print(f"{p['label']:<9} {p['ratio']:6.3f}  {p['verdict']:<14} "
          f"information: {p['verdict_information']}{flag}")
obs.to_frame().to_csv("observability.csv", index=False)

# %% [markdown]
# The weakest directions are combinations of prior-normalized parameters; a stationary
# platform sees far fewer directions than the program; with Earth rate off some
# directions become exactly unobservable.

# %%
for d in doc["weak_directions"][:3]:
    print(f"ratio {d['ratio']:.3f}: {d['combination']}")
st = doc["stationary"]
print(f"stationary platform: rank {st['rank']} of {st['n_states']}")
for d in doc["earth_rate_off"]["exact_null_directions"]:
    print(f"Earth rate off, null direction: {d['combination']}")
