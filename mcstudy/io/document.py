"""A scenario as a TOML document and back, for building variants of a scenario in
memory: :func:`scenario_document` writes one, :func:`with_values` (``--set`` of a
sweep) changes scenario-file keys of a scenario without reading its file."""

import copy
import dataclasses

from mcstudy import units
from mcstudy.config.mismatch import FILTER_KEYS, TruthConfig
from mcstudy.config.scenario import SCHEMA_VERSION
from mcstudy.io.scenario import (
    CALIBRATION_KEYS,
    FLIGHT_KEYS,
    MONTECARLO_KEYS,
    PRIOR_KEYS,
    parse_scenario,
    set_value,
)
from mcstudy.model.errormodel import LAYOUT
from mcstudy.physics.earth import normal_gravity


def scenario_document(scenario):
    """A TOML document (scenario-file keys and units) that loads back to ``scenario``,
    up to the round-off of the unit conversions (see :func:`with_values`, which keeps
    every value a change does not touch bit-identical).

    Gravity is left out when it is the normal gravity of the latitude (a file that
    leaves it out), so that a changed latitude brings its own gravity. A segment turning
    about one model axis is written as ``axis`` and ``rate_deg_per_h`` (a hold as a zero
    rate about ``z``), any other as ``rate_vector_deg_per_h``; durations in seconds.

    Parameters
    ----------
    scenario : Scenario

    Returns
    -------
    dict
    """
    sc = scenario
    site = {"latitude_deg": sc.site.latitude_rad / units.DEG,
            "earth_rate_rad_per_s": sc.site.earth_rate_rad_per_s}
    if sc.site.gravity_m_per_s2 != float(normal_gravity(sc.site.latitude_rad)):
        site["gravity_m_per_s2"] = sc.site.gravity_m_per_s2
    prior = {}
    for key, (group, _) in PRIOR_KEYS.items():
        sl = LAYOUT.group_slices[group]
        prior[key] = [float(v / f) for v, f in zip(sc.prior.sd[sl], LAYOUT.to_si[sl])]
    program = []
    for seg in sc.program.segments:
        rate = [float(v / units.DEG_PER_H) for v in seg.rate_rad_per_s]
        moving = [i for i, v in enumerate(seg.rate_rad_per_s) if v != 0.0]
        if len(moving) <= 1:
            i = moving[0] if moving else 2
            program.append({"axis": "xyz"[i], "rate_deg_per_h": rate[i],
                            "duration_s": float(seg.duration_s)})
        else:
            program.append({"rate_vector_deg_per_h": rate, "duration_s": float(seg.duration_s)})
    mc = {k: getattr(sc.montecarlo, k) for k in MONTECARLO_KEYS}
    mc["estimators"] = list(mc["estimators"])
    if mc["expect_consistent"] is None:
        del mc["expect_consistent"]
    else:
        mc["expect_consistent"] = list(mc["expect_consistent"])
    doc = {"schema_version": SCHEMA_VERSION, "name": sc.name, "description": sc.description,
           "site": site,
           "sensors": {"step_s": sc.sensors.step_s, "accel_noise_mgal_per_rthz":
                       sc.sensors.accel_noise_m_per_s2_per_rthz / units.MGAL_PER_RTHZ},
           "prior": prior, "program": program, "montecarlo": mc,
           "calibration": {k: getattr(sc.calibration, k) for k in CALIBRATION_KEYS}}
    if sc.flight is not None:
        doc["flight"] = {k: getattr(sc.flight, k) for k in FLIGHT_KEYS}
    truth = sc.truth.to_dict()
    if truth != TruthConfig().to_dict():
        doc["truth"] = truth
    filt = {k: list(getattr(sc.filter, k)) for k in FILTER_KEYS if getattr(sc.filter, k)}
    if filt:
        doc["filter"] = filt
    doc.update(sc.sections.to_dict())
    return doc


def _merge(kept, before, after):
    """``after`` where it differs from ``before``, else ``kept``: the parts of a scenario a
    change of its document did not touch stay exactly as they were in memory."""
    if before == after:
        return kept
    if dataclasses.is_dataclass(after) and type(after) is type(before) is type(kept):
        return dataclasses.replace(after, **{
            f.name: _merge(getattr(kept, f.name), getattr(before, f.name),
                           getattr(after, f.name))
            for f in dataclasses.fields(after) if f.init})
    if isinstance(after, tuple) and isinstance(before, tuple) and isinstance(kept, tuple) \
            and len(after) == len(before) == len(kept):
        return tuple(_merge(k, b, a) for k, b, a in zip(kept, before, after))
    return after


def with_values(scenario, values, label=None):
    """``scenario`` with scenario-file keys set (``--set`` of ``mcstudy sweep``),
    validated as a file with those values would be, and built from the scenario in
    memory, not from its file.

    The scenario is written as a document (:func:`scenario_document`), the keys are set
    (:func:`mcstudy.io.scenario.set_value`) and the document is loaded; a value the keys
    change comes from there (so it is the value a file with that key would give), every
    other one is the scenario's own, bit for bit.

    Parameters
    ----------
    scenario : Scenario
    values : mapping
        ``SECTION.KEY`` (or ``program.N.KEY``, or a top-level key) to its value in
        scenario-file units.
    label : str, optional
        What the error messages name (default: the scenario's source).

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        One line naming ``label``, the section and the key.
    """
    return value_setter(scenario)(values, label)


def value_setter(scenario):
    """:func:`with_values` for one scenario and many sets of values (the document and
    the loaded scenario it changes are built once).

    Returns
    -------
    callable
        ``setter(values, label=None)`` -> Scenario.
    """
    doc = scenario_document(scenario)
    before = parse_scenario(copy.deepcopy(doc), scenario.source or "<scenario>")

    def setter(values, label=None):
        changed = copy.deepcopy(doc)
        for key, value in values.items():
            set_value(changed, key, value)
        after = parse_scenario(changed, label or scenario.source or "<scenario>")
        return dataclasses.replace(_merge(scenario, before, after), source=scenario.source)
    return setter
