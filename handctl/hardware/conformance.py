"""One conformance check that every backend passes (simulated, serial, plugin).

Modelled on Gymnasium's ``env_checker``: a backend author runs :func:`check_backend` on a
fresh instance and gets a list of the contract points it breaks, each a sentence. The test
suite runs it on the simulated hand; the serial backend and third-party backends run the same
function. It drives the hand only inside its limits, and leaves it open.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from handctl.errors import CommandError, HandctlError
from handctl.hardware.base import HandBackend, HandReading


class ConformanceError(AssertionError):
    """A backend broke its contract; the message lists every broken point."""


def _reading_problems(backend: HandBackend, reading: HandReading, where: str) -> list[str]:
    problems: list[str] = []
    names = set(backend.profile.motor_names)
    if set(reading.motors) != names:
        problems.append(
            f"{where}: reading names motors {sorted(reading.motors)}, profile has {sorted(names)}"
        )
    for m in backend.profile.motors:
        mr = reading.motors.get(m.name)
        if mr is None:
            continue
        if not (m.min_deg - 1e-6 <= mr.command_deg <= m.max_deg + 1e-6):
            problems.append(
                f"{where}: motor {m.name} reports command {mr.command_deg} outside its limits"
            )
        sensed = m.sensor is not None
        if sensed and (mr.current_a is None or mr.torque_nm is None):
            problems.append(f"{where}: sensed motor {m.name} has no current/torque reading")
        if not sensed and mr.torque_nm is not None:
            problems.append(f"{where}: motor {m.name} has no sensor but reports torque")
        for value in (mr.current_a, mr.torque_nm):
            if value is not None and not math.isfinite(value):
                problems.append(f"{where}: motor {m.name} reports a non-finite value {value}")
    return problems


def check_backend(make: Callable[[], HandBackend], *, steps: int = 10) -> None:
    """Open a backend built by ``make()``, exercise its contract, close it; raise on breaks."""
    from handctl.plugins import check_guarded

    problems: list[str] = []
    backend = make()
    profile = backend.profile
    # What the host refuses when it opens a backend (a class overriding command or step,
    # where the guard runs; a guard other than its profile's): told here, while writing it.
    try:
        check_guarded(getattr(backend, "name", type(backend).__name__), backend, profile)
    except HandctlError as exc:
        problems.append(str(exc))
    try:
        backend.open()
        first = backend.reset()
        problems += _reading_problems(backend, first, "reset()")
        if abs(first.t_s) > 2 * backend.control_period_s + 1e-9:
            problems.append(f"reset(): clock starts at {first.t_s} s, expected about 0")
        for m in profile.motors:
            if abs(first.motors[m.name].command_deg - m.rest_deg) > 1e-6:
                problems.append(f"reset(): motor {m.name} not at its open angle {m.rest_deg}")

        # Time advances by one control period per step.
        t_prev = first.t_s
        for k in range(steps):
            r = backend.step()
            problems += _reading_problems(backend, r, f"step {k}")
            dt = r.t_s - t_prev
            if not math.isclose(dt, backend.control_period_s, rel_tol=0.05, abs_tol=1e-4):
                period = backend.control_period_s
                problems.append(
                    f"step {k}: clock advanced {dt:.4f} s, control period is {period:.4f} s"
                )
                break
            t_prev = r.t_s

        # Safety can't be bypassed: a command past the limit is clamped, and reported so.
        m0 = profile.motors[0]
        applied = backend.command({m0.name: m0.max_deg + 1000.0})
        if applied.get(m0.name, math.inf) > m0.max_deg:
            problems.append(
                f"command(): motor {m0.name} accepted {applied.get(m0.name)} above max {m0.max_deg}"
            )
        r = backend.step()
        if r.motors[m0.name].command_deg > m0.max_deg + 1e-6:
            shown = r.motors[m0.name].command_deg
            problems.append(f"command(): motor {m0.name} reading shows {shown} above max")
        backend.command({m0.name: m0.rest_deg})
        backend.step()

        # Unknown motors are refused with a user error, not a crash.
        try:
            backend.command({"__no_such_motor__": 0.0})
            problems.append("command(): an unknown motor name was accepted")
        except CommandError:
            pass

        contacts = backend.contacts()
        if contacts is not None and set(contacts) != set(profile.motor_names):
            problems.append(f"contacts(): keys {sorted(contacts)} are not the motors")
        loads = backend.load_torques_nm()
        if loads is not None and set(loads) != set(profile.motor_names):
            problems.append(f"load_torques_nm(): keys {sorted(loads)} are not the motors")

        # An optional snapshot() must take what grasp --snapshot and batch plans pass it.
        from handctl.session import snapshot_method

        try:
            snapshot_method(backend)
        except HandctlError as exc:
            problems.append(str(exc))

        # reset() returns every motor to open and the clock to zero.
        again = backend.reset()
        if again.t_s > 2 * backend.control_period_s + 1e-9:
            problems.append(f"reset(): clock not restarted ({again.t_s} s)")
    except HandctlError as exc:
        # HandBackend refuses a reading that leaves a motor out (or names one the profile
        # lacks) as it is read: the first such break ends the check, and is reported.
        problems.append(str(exc))
    finally:
        backend.close()
        backend.close()  # closing twice must be harmless
    if problems:
        raise ConformanceError("backend breaks its contract:\n  " + "\n  ".join(problems))
