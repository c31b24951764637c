"""How far predicted grasp angles are from taught ones: the source's metrics and two more.

All functions take ``pred`` and ``actual`` arrays of servo degrees shaped ``[..., n, m]``
(``n`` grasps, ``m`` motors) and reduce over the last two axes, so one call scores a whole
batch of networks (``[checkpoints, folds, architectures, n, m]``). ``mask`` (shape
broadcastable to ``[..., n]``) selects the grasps that count; a mean over no grasps is NaN.

- :func:`mse`: mean squared error, degrees squared (the source's MSE).
- :func:`apd`: the source's absolute percent difference, its Equation 3.11,
  ``100 * |predicted - actual| / predicted``, averaged over every motor of every grasp.
  It divides by the *prediction*, so a motor taught at 0 deg scores 100 % however close
  the prediction, and a prediction near 0 makes it blow up (the source says so itself).
- :func:`rpd`: range percent difference, ``100 * |predicted - actual| / (max - min)`` of
  the motor's travel: the same idea without the blow-up.
- :func:`ad`: mean absolute difference in degrees (the source's AD).
- :func:`per_motor_error`: signed errors per motor, split into overgrasp (predicted past
  the taught angle) and undergrasp (short of it), as in the source's Figure 3.18.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np


def _weights(shape: tuple[int, ...], mask: np.ndarray | None) -> np.ndarray:
    """Per-grasp weights [..., n, 1] (1 = counts) broadcast against ``shape``."""
    if mask is None:
        return np.ones((*shape[:-1], 1))
    w = np.asarray(mask, dtype=np.float64)[..., None]
    return np.broadcast_to(w, (*shape[:-1], 1))


def _mean(values: np.ndarray, mask: np.ndarray | None) -> np.ndarray | float:
    w = _weights(values.shape, mask)
    # A masked-out grasp may hold inf (APD); it must not turn the sum into NaN.
    total = np.where(w > 0, values * w, 0.0).sum(axis=(-2, -1))
    count = (np.broadcast_to(w, values.shape) > 0).sum(axis=(-2, -1))
    with np.errstate(invalid="ignore", divide="ignore"):
        out = total / count
    return float(out) if np.ndim(out) == 0 else out


def mse(pred: np.ndarray, actual: np.ndarray, mask: np.ndarray | None = None) -> Any:
    """Mean squared error (deg^2) over grasps and motors."""
    err = np.asarray(pred, np.float64) - np.asarray(actual, np.float64)
    return _mean(err * err, mask)


def ad(pred: np.ndarray, actual: np.ndarray, mask: np.ndarray | None = None) -> Any:
    """Mean absolute difference (deg) over grasps and motors."""
    err = np.asarray(pred, np.float64) - np.asarray(actual, np.float64)
    return _mean(np.abs(err), mask)


def apd_values(pred: np.ndarray, actual: np.ndarray) -> np.ndarray:
    """Per-element APD (%) by the source's Equation 3.11: ``100 |p - a| / p``.

    The denominator is the magnitude of the prediction (a slightly negative prediction
    would otherwise give a negative "absolute" difference). An exact prediction scores 0
    even at p = 0; any other prediction of exactly 0 scores infinity.
    """
    p = np.asarray(pred, np.float64)
    diff = np.abs(p - np.asarray(actual, np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        out = 100.0 * diff / np.abs(p)
    return np.where(diff == 0.0, 0.0, out)


def apd(pred: np.ndarray, actual: np.ndarray, mask: np.ndarray | None = None) -> Any:
    """The source's absolute percent difference (%), averaged over grasps and motors."""
    return _mean(apd_values(pred, actual), mask)


def rpd(
    pred: np.ndarray,
    actual: np.ndarray,
    span_deg: Sequence[float] | np.ndarray,
    mask: np.ndarray | None = None,
) -> Any:
    """Range percent difference (%): ``100 |p - a| / span`` with ``span_deg`` each motor's
    travel (max_deg - min_deg, one per motor); bounded, unlike :func:`apd`."""
    err = np.abs(np.asarray(pred, np.float64) - np.asarray(actual, np.float64))
    return _mean(100.0 * err / np.asarray(span_deg, np.float64), mask)


def motor_spans(profile: Any) -> np.ndarray:
    """Each motor's travel max_deg - min_deg (deg), in profile order, for :func:`rpd`."""
    return np.array([m.max_deg - m.min_deg for m in profile.motors], dtype=np.float64)


def per_motor_error(
    pred: np.ndarray, actual: np.ndarray, motors: Sequence[str]
) -> dict[str, dict[str, float]]:
    """Signed error per motor over ``n`` grasps (``pred``, ``actual``: [n, m] degrees).

    Per motor: ``bias_deg`` (mean of predicted - taught), ``ad_deg`` (mean absolute),
    ``over_deg`` (mean of the positive errors over all grasps: predicted past the taught
    angle, overgrasp for a flexing motor), ``under_deg`` (mean magnitude of the negative
    errors: undergrasp), and how many grasps erred each way by more than 0.5 deg.
    """
    err = np.asarray(pred, np.float64) - np.asarray(actual, np.float64)
    out: dict[str, dict[str, float]] = {}
    for j, name in enumerate(motors):
        e = err[:, j]
        out[name] = {
            "bias_deg": float(e.mean()) if e.size else float("nan"),
            "ad_deg": float(np.abs(e).mean()) if e.size else float("nan"),
            "over_deg": float(np.clip(e, 0, None).mean()) if e.size else float("nan"),
            "under_deg": float(np.clip(-e, 0, None).mean()) if e.size else float("nan"),
            "n_over": int((e > 0.5).sum()),
            "n_under": int((e < -0.5).sum()),
        }
    return out


def activation_counts(
    pred_active: np.ndarray, actual_active: np.ndarray, counted: np.ndarray | None = None
) -> dict[str, float]:
    """False and missed activations of predicted against taught activity ([n, m] booleans).

    A false activation is a motor predicted active that the taught grasp has inactive (the
    source's worst failure: that finger closes all the way in stage 2); a missed one is a
    motor predicted inactive that the taught grasp uses. ``counted`` ([m] booleans) limits
    the count to some motors (the closing ones). Rates are per opportunity: false over
    taught-inactive motors, missed over taught-active motors.
    """
    p = np.asarray(pred_active, bool)
    a = np.asarray(actual_active, bool)
    if counted is not None:
        keep = np.asarray(counted, bool)
        p, a = p[..., keep], a[..., keep]
    false = int((p & ~a).sum())
    missed = int((~p & a).sum())
    inactive = int((~a).sum())
    active = int(a.sum())
    return {
        "false_activations": false,
        "taught_inactive": inactive,
        "false_activation_rate": false / inactive if inactive else 0.0,
        "missed_activations": missed,
        "taught_active": active,
        "missed_activation_rate": missed / active if active else 0.0,
    }
