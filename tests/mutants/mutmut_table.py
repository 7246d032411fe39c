"""Per-module table of ``mutmut results --all true`` (lines ``<module>.x_<function>__mutmut_<n>:
<status>``; methods are ``<module>.xǁ<class>ǁ<method>__mutmut_<n>``): killed (a failing
test, or a timeout: an endless loop) over all, per module and in all.

``python -m tests.mutants.mutmut_table mutants/results.txt``
"""

import re
import sys
from collections import Counter, defaultdict

LINE = re.compile(r"^\s*(?P<module>[\w.]+?)\.x[_ǁ].*__mutmut_\d+:\s*(?P<status>[\w ]+?)\s*$")


def counts(lines):
    """module -> Counter of statuses."""
    out = defaultdict(Counter)
    for line in lines:
        m = LINE.match(line)
        if m:
            out[m["module"]][m["status"]] += 1
    return out


def table(per_module):
    rows = ["| module | mutants | killed | timeout | survived | other | score |",
            "| --- | --- | --- | --- | --- | --- | --- |"]
    total = Counter()
    for mod in sorted(per_module):
        total.update(per_module[mod])
        rows.append(_row(mod, per_module[mod]))
    rows.append(_row("all", total))
    return "\n".join(rows)


def _row(name, c):
    n = sum(c.values())
    k = c["killed"] + c["timeout"]
    other = n - k - c["survived"]
    return (f"| {name} | {n} | {c['killed']} | {c['timeout']} | {c['survived']} | {other} | "
            f"{k}/{n} = {k / max(n, 1):.1%} |")


if __name__ == "__main__":
    with open(sys.argv[1], encoding="utf-8") as f:
        print(table(counts(f)))
