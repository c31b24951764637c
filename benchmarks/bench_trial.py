"""One simulated grasp trial: real-time factor, and its wall time over bare stepSimulation.

The trial is an event-based H2 grasp of C22 at 2.5 in from a fixed pattern, with the 2 s hold
test. The baseline is the same number of bare ``stepSimulation`` calls on the same scene: a
second, instrumented run saves the simulator state at every control period, and the baseline
restores each state, re-applies that period's tendon torques and thumb targets (untimed), and
times only the stepSimulation calls that follow it. The ratio is
handctl's per-step overhead (controller, servo and tendon models, sensors); aim <= 1.3.
"""

from __future__ import annotations

import math
import time

from handctl.control.controllers import EventBasedController
from handctl.control.plan import GraspPlan
from handctl.control.runner import run_grasp
from handctl.hardware.sim._pybullet import pb
from handctl.hardware.sim.backend import SimHand
from handctl.objects import catalog
from handctl.profile import load_profile
from handctl.units import in_to_m

PATTERN = {"I": 120.0, "M": 120.0, "R": 112.0, "P": 95.0, "T1": 140.0, "T2": 140.0, "T3": 15.0, "T4": 45.0}
REPEATS = 3


def _trial(
    hand: SimHand, plan: GraspPlan, states: list[tuple[int, list[float], list[float]]] | None = None
) -> tuple[float, float, int]:
    hand.reset()
    obj = catalog()["C22"]
    hand.load_object(obj, in_to_m(2.5))
    ctrl = EventBasedController(hand.profile, plan)
    steps_before = hand.physics_steps
    if states is not None:
        # Instrumented run: remember the scene at every control period.
        original = hand._step

        def saving_step():  # noqa: ANN202
            sid = pb.saveState(physicsClientId=hand.client)
            out = original()
            targets = [math.radians(r * (h - z)) for r, h, z in zip(
                hand.d_ratio, hand.servos.horn[hand.d_motor], hand.d_zero, strict=True)]
            states.append((sid, list(hand.last_tendon_torques), targets))
            return out

        hand._step = saving_step  # type: ignore[method-assign]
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
        states: list[tuple[int, list[float], list[float]]] = []
        _trial(hand, plan, states)
        c = hand.client
        bare = 0.0
        for sid, tau, targets in states:
            pb.restoreState(sid, physicsClientId=c)
            pb.setJointMotorControlArray(hand.hand, hand.t_joints, pb.TORQUE_CONTROL, forces=tau, physicsClientId=c)
            pb.setJointMotorControlArray(
                hand.hand, hand.d_joints, pb.POSITION_CONTROL, targetPositions=targets,
                forces=hand.d_force, positionGains=hand.d_gain, physicsClientId=c,
            )
            t0 = time.perf_counter()
            for _ in range(hand.substeps):
                pb.stepSimulation(physicsClientId=c)
            bare += time.perf_counter() - t0
        bare *= steps / max(1, len(states) * hand.substeps)
    finally:
        hand.close()
    return {
        "trial_wall_s": round(wall, 3),
        "trial_sim_s": round(sim_s, 2),
        "physics_steps": steps,
        "real_time_factor_per_core": round(sim_s / wall, 1),
        "bare_step_wall_s": round(bare, 3),
        "trial_over_bare_steps": round(wall / bare, 2),
    }
