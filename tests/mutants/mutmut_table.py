"""Per-module table of ``mutmut results --all true`` (lines ``<module>.x_<function>__mutmut_<n>:
<status>``; methods are ``<module>.xǁ<class>ǁ<method>__mutmut_<n>``), counting only the
mutants of :data:`tests.mutants.scope.PATTERNS`: killed (a failing test, or a timeout: an
endless loop) over the mutants run, per module and in all. Mutants not run (``not
checked``: a sampled run) are counted apart; when there are any, the score is that of a
sample and its 95 % Clopper-Pearson interval is printed beside it.

``python -m tests.mutants.mutmut_table mutants/results.txt``
"""

import re
import sys
from collections import Counter, defaultdict

from scipy import stats

from tests.mutants.scope import in_scope

LINE = re.compile(r"^\s*(?P<name>(?P<module>[\w.]+?)\.x[_ǁ].*__mutmut_\d+):\s*(?P<status>[\w ]+?)\s*$")
NOT_RUN = "not checked"


def counts(lines):
    """module -> Counter of statuses, for the mutants in scope."""
    out = defaultdict(Counter)
    for line in lines:
        m = LINE.match(line)
        if m and in_scope(m["name"]):
            out[m["module"]][m["status"]] += 1
    return out


def clopper_pearson(k, n, level=0.95):
    """Exact two-sided interval of a binomial proportion from ``k`` of ``n``."""
    a = (1 - level) / 2
    lo = 0.0 if k == 0 else float(stats.beta.ppf(a, k, n - k + 1))
    hi = 1.0 if k == n else float(stats.beta.ppf(1 - a, k + 1, n - k))
    return lo, hi


def table(per_module):
    rows = ["| module | mutants | run | killed | timeout | survived | other | score | 95 % CI |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    total = Counter()
    for mod in sorted(per_module):
        total.update(per_module[mod])
        rows.append(_row(mod, per_module[mod]))
    rows.append(_row("all", total))
    return "\n".join(rows)


def _row(name, c):
    n_all = sum(c.values())
    n = n_all - c[NOT_RUN]
    k = c["killed"] + c["timeout"]
    other = n - k - c["survived"]
    ci = "run in full" if n == n_all else "{:.1%} to {:.1%}".format(*clopper_pearson(k, n))
    return (f"| {name} | {n_all} | {n} | {c['killed']} | {c['timeout']} | {c['survived']} | "
            f"{other} | {k}/{n} = {k / max(n, 1):.1%} | {ci} |")


if __name__ == "__main__":
    with open(sys.argv[1], encoding="utf-8") as f:
        print(table(counts(f)))
