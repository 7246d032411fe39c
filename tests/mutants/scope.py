"""The functions ``make mutate`` hands to mutmut: every function of the modules that
compute a verdict, an interval or a statistic, and of the three study modules whose
other functions are process pools, checkpoints and report plumbing
(``studies/montecarlo.py``, ``studies/flight.py``, ``studies/tolerance.py``) only the
statistics. Patterns are mutmut's mutant names, matched with fnmatch
(``<module>.x_<function>__mutmut_<n>``, methods ``<module>.xǁ<class>ǁ<method>__mutmut_<n>``).

``python -m tests.mutants.scope`` prints the patterns, one a line (``make mutate`` passes
them to ``mutmut run``). ``python -m tests.mutants.scope --sample N --seed S PATTERN... <
results.txt`` prints ``N`` mutant names drawn without replacement, uniformly: the first
``N`` of the sorted names of ``mutmut results --all true`` that match one of the patterns,
shuffled by ``random.Random(S).shuffle``. The sample of a module too large to run in full;
a larger ``N`` extends the same sample.
"""

import fnmatch
import random
import re
import sys

#: The modules whose every function is mutated.
WHOLE = ["mcstudy.estimation.consistency", "mcstudy.estimation.gate",
         "mcstudy.estimation.kalman", "mcstudy.sim.rng", "mcstudy.model.errormodel",
         "mcstudy.estimation.suboptimal", "mcstudy.estimation.covariance",
         "mcstudy.studies.residuals"]

#: The statistics of the other modules, by function.
FUNCTIONS = {
    # the fast NEES: the driver of its kernels (tests/mutants/kernels.py mutates those)
    "mcstudy.estimation.fastnees": ["x__blocks", "x_nees_and_groups"],
    # the Monte Carlo reduction: the fold of the chunks, the summary, the effect sizes
    # and the gate
    "mcstudy.studies.montecarlo": ["xǁ_Accumulatorǁadd", "x__result", "x_effect_fields",
                                   "x_gate_summary", "xǁEstimatorSummaryǁband"],
    # the flight's end-to-end statistics: RMS and reliability intervals, power, document
    "mcstudy.studies.flight": ["x_end_to_end", "xǁEndToEndǁrms_interval_m",
                               "xǁEndToEndǁreliability_interval", "x_reliability_rates",
                               "x_prediction_power", "x_end_to_end_dict"],
    # the tolerance search's root, its expected ANEES and the confirmation interval
    "mcstudy.studies.tolerance": ["x__upper_root", "x__trace_nees",
                                  "x_predicted_anees_interval"],
}

PATTERNS = [f"{m}.*" for m in WHOLE] + [f"{m}.{f}__mutmut_*" for m, fs in FUNCTIONS.items()
                                         for f in fs]

NAME = re.compile(r"^\s*(?P<name>[\w.ǁ]+__mutmut_\d+):")


def in_scope(name, patterns=PATTERNS):
    """Whether a mutant name matches one of ``patterns``."""
    return any(fnmatch.fnmatch(name, p) for p in patterns)


def sample(lines, n, seed, patterns):
    """The first ``n`` of the sorted names of the ``mutmut results`` lines that match one
    of ``patterns``, shuffled by ``random.Random(seed)``."""
    names = sorted({m["name"] for m in map(NAME.match, lines)
                    if m and in_scope(m["name"], patterns)})
    random.Random(seed).shuffle(names)
    return sorted(names[:n])


if __name__ == "__main__":
    args = sys.argv[1:]
    if args[:1] == ["--sample"]:
        print("\n".join(sample(sys.stdin, int(args[1]), int(args[3]), args[4:])))
    else:
        print("\n".join(PATTERNS))
