"""The source's kinematic-stage motion: a cubic in time with zero start and end velocity.

    theta(t) = theta0 + 3/tf^2 (thetaf - theta0) t^2 - 2/tf^3 (thetaf - theta0) t^3

Angles are servo degrees, times seconds measured from the start of the motion. Outside
``0 <= t <= tf`` the angle is clamped to the end points, so a caller can evaluate it on any
clock without special cases. Scalars stay plain floats (the control loop calls this a few
times per tick, where numpy's per-call overhead would dominate); numpy arrays are evaluated
element-wise for plots and tests.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import overload

import numpy as np
import numpy.typing as npt

ArrayLike = npt.NDArray[np.float64]


def _check_tf(t_f_s: float) -> None:
    if not t_f_s > 0:
        raise ValueError(f"cubic duration t_f_s must be positive, got {t_f_s!r}")


@overload
def cubic(t_s: float, theta0_deg: float, thetaf_deg: float, t_f_s: float) -> float: ...
@overload
def cubic(t_s: ArrayLike, theta0_deg: float, thetaf_deg: float, t_f_s: float) -> ArrayLike: ...


def cubic(
    t_s: float | ArrayLike, theta0_deg: float, thetaf_deg: float, t_f_s: float
) -> float | ArrayLike:
    """Angle (servo deg) at time ``t_s`` (s since the motion began) of the cubic from
    ``theta0_deg`` to ``thetaf_deg`` lasting ``t_f_s`` seconds; clamped outside [0, t_f_s]."""
    _check_tf(t_f_s)
    delta = thetaf_deg - theta0_deg
    if isinstance(t_s, np.ndarray):
        s = np.clip(np.asarray(t_s, dtype=float) / t_f_s, 0.0, 1.0)
        return theta0_deg + delta * s * s * (3.0 - 2.0 * s)
    u = min(max(float(t_s) / t_f_s, 0.0), 1.0)
    # In normalised time s = t/tf the source's polynomial is theta0 + delta * (3 s^2 - 2 s^3).
    return theta0_deg + delta * u * u * (3.0 - 2.0 * u)


@overload
def cubic_velocity(t_s: float, theta0_deg: float, thetaf_deg: float, t_f_s: float) -> float: ...
@overload
def cubic_velocity(
    t_s: ArrayLike, theta0_deg: float, thetaf_deg: float, t_f_s: float
) -> ArrayLike: ...


def cubic_velocity(
    t_s: float | ArrayLike, theta0_deg: float, thetaf_deg: float, t_f_s: float
) -> float | ArrayLike:
    """Angular velocity (deg/s) of :func:`cubic`; zero outside (0, t_f_s) and at both ends."""
    _check_tf(t_f_s)
    delta = thetaf_deg - theta0_deg
    if isinstance(t_s, np.ndarray):
        s = np.clip(np.asarray(t_s, dtype=float) / t_f_s, 0.0, 1.0)
        return 6.0 * delta / t_f_s * s * (1.0 - s)
    u = min(max(float(t_s) / t_f_s, 0.0), 1.0)
    return 6.0 * delta / t_f_s * u * (1.0 - u)


@dataclass(frozen=True, slots=True)
class Cubic:
    """One motor's scheduled cubic: from ``theta0_deg`` at ``start_s`` to ``thetaf_deg`` at
    ``start_s + t_f_s`` (servo degrees; seconds on the grasp's clock)."""

    theta0_deg: float
    thetaf_deg: float
    start_s: float
    t_f_s: float

    def __post_init__(self) -> None:
        _check_tf(self.t_f_s)

    @property
    def end_s(self) -> float:
        """Time the motion ends (s)."""
        return self.start_s + self.t_f_s

    def at(self, t_s: float) -> float:
        """Angle (deg) at grasp time ``t_s`` (s); the start angle before, the target after."""
        return cubic(t_s - self.start_s, self.theta0_deg, self.thetaf_deg, self.t_f_s)

    def velocity(self, t_s: float) -> float:
        """Angular velocity (deg/s) at grasp time ``t_s`` (s)."""
        return cubic_velocity(t_s - self.start_s, self.theta0_deg, self.thetaf_deg, self.t_f_s)
