"""The kinematic stage's cubic: end points, shape, clamping, zero end velocities."""

from __future__ import annotations

import numpy as np
import pytest

from handctl.control.trajectory import Cubic, cubic, cubic_velocity

CASES = [(0.0, 60.0, 5.0), (90.0, 150.0, 5.0), (150.0, 20.0, 2.0), (10.0, 10.0, 1.0)]


@pytest.mark.parametrize(("theta0", "thetaf", "tf"), CASES)
def test_end_points_and_clamping(theta0: float, thetaf: float, tf: float) -> None:
    assert cubic(0.0, theta0, thetaf, tf) == pytest.approx(theta0)
    assert cubic(tf, theta0, thetaf, tf) == pytest.approx(thetaf)
    assert cubic(-3.0, theta0, thetaf, tf) == pytest.approx(theta0)
    assert cubic(tf + 7.0, theta0, thetaf, tf) == pytest.approx(thetaf)
    assert cubic(tf / 2, theta0, thetaf, tf) == pytest.approx((theta0 + thetaf) / 2)


@pytest.mark.parametrize(("theta0", "thetaf", "tf"), CASES)
def test_matches_the_source_polynomial(theta0: float, thetaf: float, tf: float) -> None:
    t = np.linspace(0.0, tf, 37)
    d = thetaf - theta0
    expected = theta0 + 3 / tf**2 * d * t**2 - 2 / tf**3 * d * t**3
    np.testing.assert_allclose(cubic(t, theta0, thetaf, tf), expected, atol=1e-9)
    # The scalar path (used in the control loop) agrees with the vector one.
    for ti, ei in zip(t, expected, strict=True):
        assert cubic(float(ti), theta0, thetaf, tf) == pytest.approx(ei, abs=1e-9)


@pytest.mark.parametrize(("theta0", "thetaf", "tf"), CASES[:3])
def test_monotonic_towards_the_target(theta0: float, thetaf: float, tf: float) -> None:
    values = cubic(np.linspace(-1.0, tf + 1.0, 500), theta0, thetaf, tf)
    steps = np.diff(values) * np.sign(thetaf - theta0)
    assert (steps >= -1e-12).all()
    assert values.min() >= min(theta0, thetaf) - 1e-9
    assert values.max() <= max(theta0, thetaf) + 1e-9


@pytest.mark.parametrize(("theta0", "thetaf", "tf"), CASES[:3])
def test_zero_velocity_at_both_ends(theta0: float, thetaf: float, tf: float) -> None:
    assert cubic_velocity(0.0, theta0, thetaf, tf) == 0.0
    assert cubic_velocity(tf, theta0, thetaf, tf) == pytest.approx(0.0, abs=1e-12)
    # Finite differences agree, and the peak is 1.5 * delta / tf at mid-time.
    h = 1e-6
    assert (cubic(h, theta0, thetaf, tf) - cubic(0.0, theta0, thetaf, tf)) / h == pytest.approx(
        0.0, abs=1e-3
    )
    assert (cubic(tf, theta0, thetaf, tf) - cubic(tf - h, theta0, thetaf, tf)) / h == pytest.approx(
        0.0, abs=1e-3
    )
    mid = (cubic(tf / 2 + h, theta0, thetaf, tf) - cubic(tf / 2 - h, theta0, thetaf, tf)) / (2 * h)
    assert mid == pytest.approx(1.5 * (thetaf - theta0) / tf, rel=1e-5)
    assert cubic_velocity(tf / 2, theta0, thetaf, tf) == pytest.approx(mid, rel=1e-5)
    v = cubic_velocity(np.array([-1.0, tf + 1.0]), theta0, thetaf, tf)
    np.testing.assert_allclose(v, 0.0, atol=1e-12)


def test_scheduled_cubic_uses_the_grasp_clock() -> None:
    c = Cubic(theta0_deg=0.0, thetaf_deg=60.0, start_s=4.0, t_f_s=5.0)
    assert c.end_s == 9.0
    assert c.at(0.0) == 0.0
    assert c.at(4.0) == 0.0
    assert c.at(6.5) == pytest.approx(30.0)
    assert c.at(9.0) == pytest.approx(60.0)
    assert c.at(20.0) == pytest.approx(60.0)
    assert c.velocity(6.5) == pytest.approx(18.0)


@pytest.mark.parametrize("tf", [0.0, -1.0])
def test_rejects_a_non_positive_duration(tf: float) -> None:
    with pytest.raises(ValueError, match="t_f_s"):
        cubic(1.0, 0.0, 10.0, tf)
    with pytest.raises(ValueError, match="t_f_s"):
        Cubic(0.0, 10.0, 0.0, tf)
