"""The PyBullet-simulated hand (the default backend): tendons, servos, sensors, objects."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from handctl.hardware.sim.backend import SimHand
    from handctl.plugins import BackendOptions
    from handctl.profile import HandProfile


def make_backend(profile: HandProfile, options: BackendOptions) -> SimHand:
    """The ``sim`` entry point of ``handctl.backends``: an unopened simulated hand.

    ``options.extra["zero_drift_v"]`` offsets every current sensor's zero (V), for
    robustness runs. pybullet is imported here, not when the entry point is discovered.
    """
    from handctl.hardware.sim.backend import SimHand

    drift = float(options.extra.get("zero_drift_v", 0.0))
    return SimHand(profile, seed=options.seed, gui=options.gui, zero_drift_v=drift)
