"""Shared fixtures: the paper scenario and a short, fast program for cross-checks."""

from pathlib import Path

import numpy as np
import pytest

from mcstudy import units
from mcstudy.config.scenario import Program, Segment, Sensors, Site
from mcstudy.io.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def paper():
    """The paper scenario as loaded from scenarios/paper.toml."""
    return load_scenario(ROOT / "scenarios" / "paper.toml")


@pytest.fixture(scope="session")
def short_program():
    """Three short segments at high rate about x, z and a skew axis (1200 s in all)."""
    w = 900.0 * units.DEG_PER_H
    return Program((Segment((w, 0.0, 0.0), 300.0), Segment((0.0, 0.0, -w), 600.0),
                    Segment((0.3 * w, 0.8 * w, 0.1 * w), 300.0)))


@pytest.fixture(scope="session")
def site():
    return Site(np.radians(50.0), 9.81)


@pytest.fixture(scope="session")
def sensors():
    return Sensors(1.0, 10.0 * units.MGAL_PER_RTHZ)


@pytest.fixture(scope="session")
def prior(paper):
    return paper.prior
