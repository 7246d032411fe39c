"""Program design: search for calibration programs that beat a given one on the flight
payoff, under the same constraints (total duration, maximum rate, maximum tilt, ending
level with the azimuth free).

The search runs over a generated family of programs that end level by construction:
one to three *blocks*, each a tilt about a body-horizontal axis at angle ``phi`` by
``theta``, a turn about the (tilted) body vertical by ``psi``, and the tilt undone about
the same axis in space (so the platform is level again, turned by ``psi``). Tilts run at
the maximum rate; the turns share the remaining time in proportion to their angles.
Candidates are drawn at random (fixed seed) from the family; the best is then polished
by Nelder-Mead (scipy) on its continuous parameters. The objective is the covariance
analysis' calibrated 1-h flight RMS, which is cheap (about 0.5 s a program).
"""

from dataclasses import dataclass

import numpy as np
from joblib import Parallel, delayed
from scipy.optimize import minimize

from mcstudy import units
from mcstudy.config.budget import workers
from mcstudy.config.scenario import Program, Segment
from mcstudy.model.program import max_tilt_rad, model_attitude, tilt_rad

LEVEL_TOL_RAD = 1e-6  #: a program "ends level" when its final tilt is below this


@dataclass(frozen=True)
class Constraints:
    """Limits a program must respect (SI)."""

    duration_s: float
    max_rate_rad_per_s: float
    max_tilt_rad: float
    step_s: float

    def violations(self, program):
        """Human-readable list of the constraints ``program`` breaks (empty: feasible)."""
        out = []
        if abs(program.duration_s - self.duration_s) > 1e-6:
            out.append(f"duration {program.duration_s:g} s != {self.duration_s:g} s")
        rate = max(float(np.linalg.norm(s.rate_rad_per_s)) for s in program.segments)
        if rate > self.max_rate_rad_per_s * (1 + 1e-9):
            out.append(f"rate {rate / units.DEG_PER_H:.3f} deg/h > "
                       f"{self.max_rate_rad_per_s / units.DEG_PER_H:.3f} deg/h")
        tilt = max_tilt_rad(program)
        if tilt > self.max_tilt_rad + 1e-9:
            out.append(f"tilt {np.degrees(tilt):.3f} deg > {np.degrees(self.max_tilt_rad):.3f} deg")
        end = float(tilt_rad(model_attitude(program, [program.duration_s]))[0])
        if end > LEVEL_TOL_RAD:
            out.append(f"ends tilted by {np.degrees(end):.2e} deg")
        for s in program.segments:
            n = s.duration_s / self.step_s
            if abs(n - round(n)) > 1e-9 * n:
                out.append(f"segment of {s.duration_s:g} s is not a whole number of steps")
        return out


def _steps_for(angle, rate, step):
    return max(1, int(np.ceil(abs(angle) / rate / step - 1e-9)))


def block_program(blocks, c):
    """Build the program of ``blocks`` = [(phi, theta, psi), ...] (rad) under ``c``.

    Returns None when the blocks do not fit (not enough time, or a turn faster than the
    maximum rate).
    """
    step, w = c.step_s, c.max_rate_rad_per_s
    total = int(round(c.duration_s / step))
    tilt_steps = [_steps_for(th, w, step) if th > 0 else 0 for _, th, _ in blocks]
    left = total - 2 * sum(tilt_steps)
    weights = np.array([abs(ps) for _, _, ps in blocks], dtype=float)
    if left < len(blocks):
        return None
    if weights.sum() == 0:
        weights = np.ones(len(blocks))
    share = np.floor(left * weights / weights.sum()).astype(int)
    share[-1] += left - share.sum()
    if np.any(share < 1):
        return None
    segs = []
    L = np.eye(3)

    def advance(rate, n):
        nonlocal L
        seg = Segment(tuple(float(x) for x in rate), n * step)
        segs.append(seg)
        L = model_attitude(Program((seg,)), [seg.duration_s])[0] @ L

    for (phi, th, ps), nt, nb in zip(blocks, tilt_steps, share):
        u = np.array([np.cos(phi), np.sin(phi), 0.0])
        axis_x = L.T @ u                               # the tilt axis, fixed in space
        if nt:
            advance(u * th / (nt * step), nt)
        rate_b = ps / (nb * step)
        if abs(rate_b) > w * (1 + 1e-12):
            return None
        advance(np.array([0.0, 0.0, rate_b]), nb)
        if nt:
            advance(-(L @ axis_x) * th / (nt * step), nt)
    return Program(tuple(segs))


def random_blocks(rng, c, n_blocks):
    """A random member of the family: tilts between 10 % and 100 % of the limit, turns
    up to what the time left after tilting allows at the maximum rate."""
    tilts = c.max_tilt_rad * rng.uniform(0.1, 1.0, n_blocks)
    left = c.duration_s - 2 * np.sum(tilts) / c.max_rate_rad_per_s
    psi_max = max(0.0, 0.95 * left * c.max_rate_rad_per_s / n_blocks)
    return [(float(rng.uniform(0, 2 * np.pi)), float(th), float(rng.uniform(-psi_max, psi_max)))
            for th in tilts]


def objective(scenario):
    """Calibrated 1-h flight RMS, km (the covariance analysis)."""
    from mcstudy.studies.flight import scenario_flight
    fr, _ = scenario_flight(scenario)
    return float(fr.calibrated.rms_position_m[-1] / units.KM)


def _score(scenario, program):
    from dataclasses import replace
    return objective(replace(scenario, program=program))


@dataclass(frozen=True)
class DesignResult:
    best_program: Program
    best_km: float
    best_blocks: list
    baseline_km: float
    baseline_feasible: bool
    evaluated: int
    history: list          # (km, blocks or "baseline") per evaluation, in order


#: Random draws allowed per candidate wanted before the search gives up on the
#: constraints (most draws are feasible when any are: the family is built to fit them).
DRAWS_PER_CANDIDATE = 50
#: Wall-clock limit of the search, s (the polish stops there, keeping the best so far).
MAX_WALL_S = 3600.0


class DesignInfeasible(ValueError):
    """The constraints admit no program of the family."""


def search(scenario, c, budget=60, polish=20, jobs=1, seed=0, max_wall_s=MAX_WALL_S):
    """Random search over the block family, then Nelder-Mead on the best's parameters.

    The scenario's own program is evaluated too; when it satisfies the constraints it is
    a candidate, so the result is never worse than it by the objective. Bounded: at most
    ``DRAWS_PER_CANDIDATE * budget`` random draws (:class:`DesignInfeasible` when none is
    feasible), ``polish`` objective evaluations, and ``max_wall_s`` seconds of polish.
    """
    import time
    deadline = time.monotonic() + max_wall_s
    rng = np.random.default_rng(seed)
    cands = []
    draws = 0
    while len(cands) < budget:
        draws += 1
        if draws > DRAWS_PER_CANDIDATE * budget or time.monotonic() > deadline:
            if not cands:
                raise DesignInfeasible(
                    f"no program of the family meets the constraints after {draws - 1} "
                    "random draws (is the duration long enough to tilt and return at the "
                    "maximum rate?)")
            break
        blocks = random_blocks(rng, c, int(rng.integers(1, 4)))
        prog = block_program(blocks, c)
        if prog is not None and not c.violations(prog):
            cands.append((blocks, prog))
    base_ok = not c.violations(scenario.program)
    progs = [p for _, p in cands] + ([scenario.program] if base_ok else [])
    n_jobs = workers(jobs, max(1, len(progs)))
    scores = (Parallel(n_jobs=n_jobs)(delayed(_score)(scenario, p) for p in progs) if n_jobs > 1
              else [_score(scenario, p) for p in progs])
    history = [(s, b) for s, (b, _) in zip(scores, cands)]
    baseline_km = scores[-1] if base_ok else _score(scenario, scenario.program)
    if base_ok:
        history.append((baseline_km, "baseline"))
    i = int(np.argmin(scores[:len(cands)]))
    best_blocks, best_prog, best_km = cands[i][0], cands[i][1], scores[i]

    def unpack(x, n):
        return [(x[3 * j], c.max_tilt_rad * (0.5 + 0.5 * np.tanh(x[3 * j + 1])), x[3 * j + 2])
                for j in range(n)]

    if polish > 0:
        n = len(best_blocks)
        x0 = []
        for phi, th, ps in best_blocks:
            frac = np.clip(th / c.max_tilt_rad, 1e-6, 1 - 1e-6)
            x0 += [phi, np.arctanh(2 * frac - 1), ps]

        def f(x):
            if time.monotonic() > deadline:
                raise _TimeUp
            prog = block_program(unpack(x, n), c)
            if prog is None or c.violations(prog):
                return 1e9
            km = _score(scenario, prog)
            history.append((km, unpack(x, n)))
            return km

        try:
            res = minimize(f, np.array(x0), method="Nelder-Mead",
                           options={"maxfev": polish, "xatol": 1e-3, "fatol": 1e-4})
        except _TimeUp:
            res = None
        if res is not None and res.fun < best_km:
            best_blocks = unpack(res.x, n)
            best_prog, best_km = block_program(best_blocks, c), float(res.fun)
    if base_ok and baseline_km <= best_km:
        best_prog, best_km, best_blocks = scenario.program, baseline_km, "baseline"
    return DesignResult(best_prog, best_km, best_blocks, baseline_km, base_ok, len(history),
                        history)


class _TimeUp(Exception):
    pass


def constraints_tag(c):
    """File-name tag of constraints: ``tilt45-3h-rate60``."""
    return (f"tilt{np.degrees(c.max_tilt_rad):g}-{c.duration_s / units.HOUR:g}h-"
            f"rate{c.max_rate_rad_per_s / units.DEG_PER_H:g}")
