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
# # Does a larger tilt buy a better calibration? A tilt sweep
#
# The tilting segments' rates are scaled so that the program's maximum tilt takes each
# value (durations unchanged). For every tilt: the posterior/prior sigma of the 23
# parameters and the RMS position error after a 1-h flight, uncalibrated and
# calibrated, from the covariance analysis.
#
# Writes `tilt-example.toml`, `sweep.csv` and the figure `tilt_sweep.png` into the
# current folder.

# %%
from pathlib import Path

import matplotlib.pyplot as plt

import mcstudy

try:
    ROOT = Path(__file__).resolve().parents[1]
except NameError:                       # run as a notebook from examples/
    ROOT = Path.cwd().parent

# %% [markdown]
# The program is the short one CI checks (the paper's three turns at 180 deg/h, 1 h).
# A scenario is a TOML file, so a variant is a few lines of text: here the flight error
# model integrates with 10 s steps instead of 1 s, which makes each point several times
# cheaper and moves the flight figures by about 1e-9 relative (4th-order Magnus steps,
# against a Schuler period of 84 minutes).

# %%
text = (ROOT / "scenarios" / "ci-consistency.toml").read_text()
Path("tilt-example.toml").write_text(text + "\n[flight]\nstep_s = 10.0\n")
scenario = mcstudy.load_scenario("tilt-example.toml")

# %%
sw = mcstudy.sweep(scenario, tilt_deg=[5, 15, 30, 45])
sw.to_frame().to_csv("sweep.csv", index=False)
points = sorted(sw.to_dict()["points"], key=lambda p: p["tilt_deg"])
tilts = [p["max_tilt_deg"] for p in points]
for p in points:
    print(f"tilt {p['max_tilt_deg']:5.1f} deg: calibrated flight "
          f"{p['flight_km']['calibrated']:.3f} km (uncalibrated "
          f"{p['flight_km']['uncalibrated']:.1f} km)")

# %% [markdown]
# Some parameters need tilt to be seen (the accelerometer scale errors, the debalance),
# but what limits the flight is the drift and the final azimuth.

# %%
labels = ["delta_1", "rho_3", "gamma_11", "nu_1", "beta_3"]
fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
for lbl in labels:
    ax1.plot(tilts, [p["ratios"][lbl] for p in points], marker="o", label=lbl)
ax1.set_yscale("log")
ax1.set_xlabel("maximum tilt [deg]")
ax1.set_ylabel("posterior / prior sigma")
ax1.legend()
ax2.plot(tilts, [p["flight_km"]["calibrated"] for p in points], marker="o")
ax2.set_xlabel("maximum tilt [deg]")
ax2.set_ylabel("calibrated 1-h flight RMS [km]")
fig.suptitle(f"Tilt sweep of {scenario.name}")
fig.savefig("tilt_sweep.png", dpi=100)
