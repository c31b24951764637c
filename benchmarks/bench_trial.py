"""One simulated grasp trial: real-time factor, and its wall time over bare stepSimulation.

The trial is an event-based H2 grasp of C22 at 2.5 in from a fixed pattern, with the 2 s hold
test. The baseline is the same number of ``stepSimulation`` calls on the same scene: a second
run times each stepSimulation call inside the trial itself (the physics exactly as the trial
drives it), so the ratio is handctl's own per-step overhead: controller, servo and tendon
models, sensors, traces. (Replaying saved states instead was tried and rejected: Bullet steps
a restored state at a different cost from the live one, by +-30 % from run to run.)

Aim: trial over bare steps <= 1.3; real-time factor >= 15 per core.
"""

from __future__ import annotations

import math
import time

import handctl.hardware.sim.backend as sim_backend
from handctl.control.controllers import EventBasedController
from handctl.control.plan import GraspPlan
from handctl.control.runner import run_grasp
from handctl.hardware.sim._pybullet import pb
from handctl.hardware.sim.backend import SimHand
from handctl.objects import catalog
from handctl.profile import load_profile
from handctl.units import in_to_m

# The simulated operator's taught pattern for C22 at 2.5 in (handctl teach --auto).
PATTERN = {
    "I": 76.0,
    "M": 78.0,
    "R": 72.0,
    "P": 59.0,
    "T1": 138.0,
    "T2": 140.0,
    "T3": 13.0,
    "T4": 48.0,
}
REPEATS = 3


def _trial(
    hand: SimHand,
    plan: GraspPlan,
    states: list[tuple[int, list[float], list[float]]] | None = None,
    timer: _TimedPyBullet | None = None,
) -> tuple[float, float, int]:
    """One trial: (wall s of the grasp alone, simulated s, physics steps). With ``timer``,
    its seconds are those of the stepSimulation calls in that same window."""
    hand.reset()
    obj = catalog()["C22"]
    hand.load_object(obj, in_to_m(2.5))
    ctrl = EventBasedController(hand.profile, plan)
    steps_before = hand.physics_steps
    if states is not None:
        # Instrumented run: remember the scene at every control period.
        original = hand._step

        def saving_step():
            sid = pb.saveState(physicsClientId=hand.client)
            out = original()
            targets = [
                math.radians(r * (h - z))
                for r, h, z in zip(
                    hand.d_ratio, hand.servos.horn[hand.d_motor], hand.d_zero, strict=True
                )
            ]
            states.append((sid, list(hand.last_tendon_torques), targets))
            return out

        hand._step = saving_step  # type: ignore[method-assign]
    if timer is not None:
        # The baseline counts the steps the trial's wall time counts: not the reset's.
        timer.seconds = 0.0
    t0 = time.perf_counter()
    result = run_grasp(hand, ctrl, plan, object_name=obj.id, height_in=2.5)
    wall = time.perf_counter() - t0
    if states is not None:
        del hand._step
    assert result.hold is not None
    return wall, result.duration_s, hand.physics_steps - steps_before


def main() -> dict:
    profile = load_profile("H2")
    plan = GraspPlan.from_targets(profile, PATTERN, source="bench")
    hand = SimHand(profile, seed=0)
    hand.open()
    try:
        runs = [_trial(hand, plan) for _ in range(REPEATS)]
        wall, sim_s, steps = min(runs)
        timer = _TimedPyBullet()
        sim_backend.pb = timer  # type: ignore[assignment]
        try:
            in_trial = min(_timed(hand, plan, timer) for _ in range(REPEATS))
        finally:
            sim_backend.pb = pb
    finally:
        hand.close()
    return {
        "trial_wall_s": round(wall, 3),
        "trial_sim_s": round(sim_s, 2),
        "physics_steps": steps,
        "real_time_factor_per_core": round(sim_s / wall, 1),
        "bare_steps_in_trial_s": round(in_trial, 3),
        "trial_over_bare_steps_in_trial": round(wall / in_trial, 2),
    }


class _TimedPyBullet:
    """PyBullet with stepSimulation timed (the rest passes straight through)."""

    def __init__(self) -> None:
        self.seconds = 0.0

    def __getattr__(self, name: str):
        return getattr(pb, name)

    def stepSimulation(self, **kwargs):
        t0 = time.perf_counter()
        out = pb.stepSimulation(**kwargs)
        self.seconds += time.perf_counter() - t0
        return out


def _timed(hand: SimHand, plan: GraspPlan, timer: _TimedPyBullet) -> float:
    """Seconds (wall) spent in stepSimulation during one trial's grasp."""
    _trial(hand, plan, timer=timer)
    return timer.seconds
