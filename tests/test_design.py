"""Program design: the block family ends level, and the search respects its limits."""

import numpy as np
import pytest

from mcstudy import units
from mcstudy.model.program import max_tilt_rad, model_attitude, tilt_rad
from mcstudy.studies.design import Constraints, block_program, random_blocks, search


@pytest.fixture(scope="module")
def limits(paper):
    return Constraints(duration_s=paper.program.duration_s,
                       max_rate_rad_per_s=60 * units.DEG_PER_H,
                       max_tilt_rad=np.radians(45.0), step_s=1.0)


def test_block_programs_end_level_within_limits(limits):
    rng = np.random.default_rng(0)
    built = 0
    for _ in range(60):
        blocks = random_blocks(rng, limits, int(rng.integers(1, 4)))
        prog = block_program(blocks, limits)
        if prog is None:
            continue
        built += 1
        end = model_attitude(prog, [prog.duration_s])[0]
        assert tilt_rad(end)[()] < 1e-9
        assert max_tilt_rad(prog) <= max(th for _, th, _ in blocks) + 1e-9
        assert limits.violations(prog) == []
    assert built > 30


def test_violations_are_reported(paper, limits):
    tight = Constraints(limits.duration_s, 30 * units.DEG_PER_H, np.radians(20.0), 1.0)
    v = tight.violations(paper.program)
    assert any("rate" in x for x in v) and any("tilt" in x for x in v)
    assert limits.violations(paper.program) == []


def test_search_respects_constraints_and_beats_the_paper(paper, limits):
    from mcstudy.studies.design import _score
    res = search(paper, limits, budget=6, polish=4, jobs=1, seed=1)
    assert limits.violations(res.best_program) == []
    assert res.baseline_feasible
    # the claim that can fail: the search finds a program far better than the paper's
    # (deterministic: fixed search seed), and the figure it reports is the best
    # program's own, recomputed independently, and the least of all it evaluated
    assert res.best_blocks != "baseline" and res.best_km < 0.5 * res.baseline_km
    assert _score(paper, res.best_program) == pytest.approx(res.best_km, rel=1e-12)
    assert res.best_km == pytest.approx(min(h[0] for h in res.history), rel=1e-12)
    assert _score(paper, paper.program) == pytest.approx(res.baseline_km, rel=1e-12)
    assert res.evaluated >= 7
    # under tighter limits the paper's program is infeasible, and the result obeys them
    tight = Constraints(limits.duration_s, 30 * units.DEG_PER_H, np.radians(20.0), 1.0)
    res2 = search(paper, tight, budget=4, polish=0, seed=2)
    assert not res2.baseline_feasible
    assert tight.violations(res2.best_program) == []
