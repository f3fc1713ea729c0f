"""Seconds left of a training attempt, from the cost of its recent steps.

A step's cost is not the same all through a run. Until its head is dead
(about step 1,000) the PointNet encoder runs too, and once it is, the `fast`
preset skips it (solver.optimize); from `late_from` on every frame draws
`late_atlas_points` atlas points instead of `atlas_points`. Measured with
bench/eta.py (walking_cat, 2 threads, float32 on a 2-core AMD EPYC with AVX2
only): 87 ms a step with the encoder, 61 without, 158 in the late phase, so
the last quarter takes 40% of the time. An average since the start is 20%
short of the whole at a quarter of the run.

So the clock splits a run into phases (encoder, early, late), times the
steps of the current phase over its last WINDOW_S seconds, and prices the
steps of the phases it has not seen yet by prior ratios to the current
cost, a phase's own measured cost once it has seen it.
"""

from __future__ import annotations

import time
from collections import deque

# A step with the encoder over one without it (87 / 61 ms above; 1.3-1.4 on
# the machines of docs/results.md).
ENCODER_STEP_COST = 1.4
# The step at which the dead encoder is expected to be skipped (its head dies
# at about step 1,000, and three checks 100 steps apart confirm it).
EXPECTED_ENCODER_SKIP = 1300
# A late step over an early one, per unit of (late_atlas_points / atlas_points
# - 1): measured 0.79 in float32 on the AVX2 EPYC above, 0.41 in float32 and
# 0.30 in bfloat16 on a 2-core Xeon with AVX-512. The prior takes the middle of
# each; the clock measures
# the late steps once they come.
LATE_STEP_COST = {"float32": 0.6, "bfloat16": 0.3}
WINDOW_S = 30.0  # the recent steps whose cost is measured, in seconds


class StepClock:
    """Estimate the seconds left of `steps` steps (one attempt) as they pass.

    Args:
        steps: the attempt's steps.
        late_from: the first step of the late phase (`steps` when there is none).
        late_ratio: the prior cost of a late step over an early one.
        encoder_skip: the step from which the encoder is expected to be
            skipped (0 when it never is, or never runs apart).
        start: the step it starts (or resumes) at.
        clock: the time source (seconds), time.monotonic by default.
    """

    def __init__(self, steps: int, late_from: int, late_ratio: float = 1.0,
                 encoder_skip: int = 0, start: int = 0, clock=time.monotonic) -> None:
        self.steps, self.late_from, self.encoder_skip = steps, late_from, encoder_skip
        self.prior = {"encoder": ENCODER_STEP_COST, "early": 1.0, "late": late_ratio}
        self.clock = clock
        self.phase = "late" if start >= late_from else "encoder" if start < encoder_skip \
            else "early"
        self.marks: deque[tuple[int, float]] = deque([(start, clock())])
        self.measured: dict[str, float] = {}  # phase -> seconds a step, when seen

    @classmethod
    def for_config(cls, config, start: int = 0, clock=time.monotonic) -> StepClock:
        """A clock for one attempt of a SolverConfig (its iterations and
        precision already resolved, as solver.pipelines.prepare.prepare_training does)."""
        steps = config.schedule.iterations
        sampling = config.sampling
        if sampling.late_atlas_points and sampling.late_atlas_points != sampling.atlas_points:
            late_from = min(steps, int(-(-sampling.late_from * steps // 1)))
            extra = config.sampling.late_atlas_points / max(config.sampling.atlas_points, 1) - 1
            per_unit = LATE_STEP_COST.get(config.schedule.precision, LATE_STEP_COST["float32"])
            ratio = max(1.0 + per_unit * extra, 0.1)
        else:
            late_from, ratio = steps, 1.0
        skip = min(EXPECTED_ENCODER_SKIP, late_from) if config.schedule.skip_dead_encoder else 0
        return cls(steps, late_from, ratio, skip, start, clock)

    def tick(self, step: int, encoder_on: bool = False) -> float | None:
        """Record that `step` steps are done (encoder_on: the encoder still ran
        in them); return the seconds left (None until a step has been timed)."""
        now = self.clock()
        self.marks.append((step, now))
        phase = "late" if step >= self.late_from else "encoder" if encoder_on else "early"
        if phase != self.phase:  # time the new phase's steps alone from here
            cost = self._recent_cost()
            if cost is not None:
                self.measured[self.phase] = cost
            self.phase = phase
            self.marks = deque([(step, now)])
        while len(self.marks) > 2 and now - self.marks[1][1] >= WINDOW_S:
            self.marks.popleft()
        if self._recent_cost() is not None:
            self.measured[self.phase] = self._recent_cost()
        return self.eta()

    def _recent_cost(self) -> float | None:
        (first, t0), (last, t1) = self.marks[0], self.marks[-1]
        return (t1 - t0) / (last - first) if last > first else None

    def _cost(self, phase: str) -> float | None:
        """Seconds a step of `phase`: measured, or the prior ratio to what was."""
        if phase in self.measured:
            return self.measured[phase]
        if not self.measured:
            return None
        seen = self.phase if self.phase in self.measured else next(reversed(self.measured))
        return self.measured[seen] * self.prior[phase] / self.prior[seen]

    def eta(self) -> float | None:
        """Seconds left: each phase's steps left times its cost per step."""
        last = self.marks[-1][0]
        if last >= self.steps:
            return 0.0
        late = self.steps - max(last, self.late_from)
        early = max(self.late_from - last, 0)
        # While the encoder runs, it is expected to stop at encoder_skip (if
        # that step is still to come; otherwise it is taken to stay on).
        encoder = 0
        if self.phase == "encoder":
            encoder = early if last >= self.encoder_skip else min(self.encoder_skip - last, early)
        counts = {"encoder": encoder, "early": early - encoder, "late": late}
        total = 0.0
        for phase, n in counts.items():
            if n:
                cost = self._cost(phase)
                if cost is None:
                    return None
                total += n * cost
        return total
