"""Configuration layer: scenario sections as frozen dataclasses (SI) and name lists."""

from mcstudy.config.scenario import (
           ATTITUDES_CAL,
           ATTITUDES_UNCAL,
           AZIMUTH_MODES,
           AZIMUTHS,
           ESTIMATORS,
           SCHEMA_VERSION,
           SCHEMES,
           TRUTHS,
           FlightConfig,
           LoopConfig,
           MonteCarloConfig,
           Prior,
           Program,
           Scenario,
           ScenarioError,
           Segment,
           Sensors,
           Site,
)
from mcstudy.config.sections import ReportConfig, Sections, Table

__all__ = ["ATTITUDES_CAL", "ATTITUDES_UNCAL", "AZIMUTH_MODES", "AZIMUTHS", "ESTIMATORS",
           "SCHEMA_VERSION", "SCHEMES", "TRUTHS", "FlightConfig", "LoopConfig",
           "MonteCarloConfig", "Prior", "Program", "Scenario", "ScenarioError", "Segment",
           "Sensors", "Site", "ReportConfig", "Sections", "Table"]
