"""The PyBullet-simulated hand (the default backend): tendons, servos, sensors, objects."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from handctl.errors import HandctlError

MAX_ZERO_DRIFT_V = 2.5
"""Largest ``zero_drift_v`` either way (V): half a 5 V ADC's span. ``handctl emulate
--zero-drift`` takes the same, and a batch plan's ``zero_drift_mv`` (in mV)."""

if TYPE_CHECKING:
    from handctl.hardware.sim.backend import SimHand
    from handctl.plugins import BackendOptions
    from handctl.profile import HandProfile


OPTION_KEYS = ("zero_drift_v",)
"""The ``--backend-option`` keys the simulated hand takes (``BackendOptions.extra``)."""


def make_backend(profile: HandProfile, options: BackendOptions) -> SimHand:
    """The ``sim`` entry point of ``handctl.backends``: an unopened simulated hand.

    ``options.extra["zero_drift_v"]`` offsets every current sensor's zero (V), for
    robustness runs. pybullet is imported here, not when the entry point is discovered.
    """
    from handctl.hardware.sim.backend import SimHand

    given = options.extra.get("zero_drift_v", 0.0)
    # A string from --backend-option zero_drift_v=abc was a ValueError traceback, and nan a
    # NaN in every torque reading. The bound is handctl emulate --zero-drift's: half a 5 V
    # ADC's span (the sensors read 0 V or 5 V beyond it).
    try:
        drift = float(given)
    except (TypeError, ValueError):
        drift = math.nan
    if not (math.isfinite(drift) and abs(drift) <= MAX_ZERO_DRIFT_V):
        raise HandctlError(
            f"backend option zero_drift_v={given}: allowed a number of volts, "
            f"-{MAX_ZERO_DRIFT_V:g}..{MAX_ZERO_DRIFT_V:g} (the offset of every current "
            "sensor's zero)"
        )
    return SimHand(profile, seed=options.seed, gui=options.gui, zero_drift_v=drift)
