"""The ETA of a training attempt (solver.eta) and the threads a job uses
(solver.threads)."""

from __future__ import annotations

import pytest
import torch

from solver.config import make_config
from solver.eta import EXPECTED_ENCODER_SKIP, LATE_STEP_COST, WINDOW_S, StepClock
from solver.threads import available_cores, cgroup_cpu_limit, job_threads, use_threads


class FakeClock:
    """A clock the test advances by each step's cost (seconds)."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def run(clock: StepClock, fake: FakeClock, costs: list[float], every: int = 10,
        encoder_until: int = 0) -> list:
    """Advance through the steps with the given per-step costs; (step, eta) every
    `every`. The encoder runs in the steps before encoder_until."""
    out = []
    for step, cost in enumerate(costs, start=1):
        fake.now += cost
        if step % every == 0:
            out.append((step, clock.tick(step, encoder_on=step <= encoder_until)))
    return out


def test_eta_prices_the_late_phase_before_it_starts() -> None:
    fake = FakeClock()
    clock = StepClock(steps=1000, late_from=750, late_ratio=1.4, clock=fake)
    costs = [1.0] * 750 + [1.4] * 250
    true_left = [sum(costs[s:]) for s in range(len(costs) + 1)]
    for step, eta in run(clock, fake, costs):
        assert eta == pytest.approx(true_left[step], rel=0.02), step


def test_eta_measures_the_late_cost_once_it_sees_it() -> None:
    """The prior ratio is wrong (1.4 against 2.0): from the late phase on the
    clock uses the late steps' own cost."""
    fake = FakeClock()
    clock = StepClock(steps=1000, late_from=750, late_ratio=1.4, clock=fake)
    costs = [1.0] * 750 + [2.0] * 250
    results = dict(run(clock, fake, costs))
    assert results[740] == pytest.approx(10 + 250 * 1.4, rel=0.01)  # the prior
    assert results[800] == pytest.approx(200 * 2.0, rel=0.01)  # measured


def test_eta_follows_a_cheaper_step_within_its_window() -> None:
    """The first steps cost twice as much (the encoder): an average since the
    start would overestimate, the window forgets them."""
    fake = FakeClock()
    clock = StepClock(steps=2000, late_from=2000, clock=fake)
    costs = [2.0] * 100 + [1.0] * 1900
    results = dict(run(clock, fake, costs))
    later = 100 + int(WINDOW_S) + 20
    later -= later % 10
    assert results[later] == pytest.approx(2000 - later, rel=0.01)
    assert results[10] == pytest.approx(2.0 * 1990, rel=0.01)  # honest about what it saw


def test_eta_expects_the_encoder_to_stop() -> None:
    """Steps with the encoder cost 1.4 times: the clock prices the steps after
    the expected skip without it, and measures the new cost once it comes."""
    fake = FakeClock()
    clock = StepClock(steps=1000, late_from=1000, encoder_skip=200, clock=fake)
    costs = [1.4] * 200 + [1.0] * 800
    results = dict(run(clock, fake, costs, encoder_until=200))
    assert results[100] == pytest.approx(100 * 1.4 + 800 * 1.0, rel=0.01)
    assert results[300] == pytest.approx(700.0, rel=0.01)


def test_eta_none_before_a_step_is_timed_and_zero_at_the_end() -> None:
    fake = FakeClock()
    clock = StepClock(steps=10, late_from=10, clock=fake)
    assert clock.eta() is None
    fake.now = 5
    assert clock.tick(10) == 0


def test_eta_for_the_fast_preset() -> None:
    config = make_config("our", "fast", {"schedule.precision": "float32"})
    clock = StepClock.for_config(config)
    assert clock.late_from == int(config.sampling.late_from * config.schedule.iterations)
    assert clock.prior["late"] == pytest.approx(1 + 2 * LATE_STEP_COST["float32"])
    assert clock.encoder_skip == EXPECTED_ENCODER_SKIP and clock.phase == "encoder"
    bf16 = StepClock.for_config(make_config("our", "fast", {"schedule.precision": "bfloat16"}))
    assert bf16.prior["late"] < clock.prior["late"]
    flat = StepClock.for_config(make_config("atlasnet", "fast", {
        "sampling.late_atlas_points": 0, "schedule.skip_dead_encoder": False}))
    assert flat.late_from == flat.steps and flat.prior["late"] == 1.0
    assert flat.encoder_skip == 0 and flat.phase == "early"
    resumed = StepClock.for_config(config, start=config.schedule.iterations - 10)
    assert resumed.phase == "late"


def test_job_threads_divides_the_cores() -> None:
    cores = available_cores()
    assert 1 <= cores
    assert job_threads() == cores
    assert job_threads(concurrency=2) == max(1, cores // 2)
    assert job_threads(concurrency=4 * cores) == 1
    assert job_threads(concurrency=2, threads=3) == 3
    with pytest.raises(ValueError, match="concurrency"):
        job_threads(concurrency=0)
    with pytest.raises(ValueError, match="threads"):
        job_threads(threads=-1)


def test_use_threads_sets_torch() -> None:
    before = torch.get_num_threads()
    try:
        use_threads(1)
        assert torch.get_num_threads() == 1
        with pytest.raises(ValueError):
            use_threads(0)
    finally:
        torch.set_num_threads(before)


def test_cgroup_quota_is_read(tmp_path) -> None:
    limit = tmp_path / "cpu.max"
    limit.write_text("max 100000\n")
    assert cgroup_cpu_limit(limit) is None
    limit.write_text("250000 100000\n")
    assert cgroup_cpu_limit(limit) == 2
    limit.write_text("50000 100000\n")
    assert cgroup_cpu_limit(limit) == 1
    assert cgroup_cpu_limit(tmp_path / "missing") is None
