"""Traces of a grasp for people (PNG) and for other tools (CSV).

The PNG follows the source's Figures 5.5 to 5.7: for each motor with a current sensor, its
commanded angle against time on top and its torque against time below, with the torque
threshold as a dashed line and the controller's events marked; motors without a sensor
(the thumb) get their commanded angles only, in one shared panel.

matplotlib is imported inside the functions, so importing this module stays cheap; figures
are drawn on an Agg canvas without pyplot, so no global backend state is touched.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from handctl.errors import HandctlError
from handctl.outfiles import atomic_write, check_output_path
from handctl.units import LBIN_NM

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from handctl.control.plan import GraspResult, MotorOutcome
    from handctl.profile import HandProfile

TRACE_SUFFIXES = (".png", ".csv")

TORQUE_UNITS: dict[str, tuple[str, float]] = {
    "nm": ("N*m", 1.0),
    "lbin": ("lb-in", 1.0 / LBIN_NM),
}
"""Torque unit key -> (label, factor from N*m)."""

_TORQUE_ALIASES = {"nm": "nm", "n*m": "nm", "n.m": "nm", "n-m": "nm", "n·m": "nm"}
_TORQUE_ALIASES |= {"lbin": "lbin", "lb-in": "lbin", "lb*in": "lbin", "lb.in": "lbin"}
_TORQUE_ALIASES |= {"inlb": "lbin", "in-lb": "lbin"}


def parse_torque_unit(text: str) -> str:
    """Normalise a torque unit as typed (``nm``, ``N*m``, ``lbin``, ``lb-in``) to a key of
    :data:`TORQUE_UNITS`; anything else raises HandctlError naming the allowed ones."""
    key = _TORQUE_ALIASES.get(text.strip().lower().replace(" ", ""))
    if key is None:
        raise HandctlError(f"unknown torque unit {text!r}; allowed: nm (N*m), lbin (lb-in)")
    return key


def check_trace_path(path: str | Path) -> Path:
    """Check a ``--trace`` path before a grasp runs: .png or .csv, in an existing directory."""
    return check_output_path(path, TRACE_SUFFIXES, what="--trace")


# Per-motor event kinds drawn on a motor's own panels: (marker, colour, legend label). The
# batch report's traces use the same markers, so one legend reads the same in both.
MOTOR_EVENTS = {
    "start": ("^", "tab:green", "start"),
    "target": ("o", "tab:blue", "target reached"),
    "threshold": ("X", "tab:red", "threshold reached"),
    # A finger stopped by torque whose torque fell away (it lost its grip) closes again in
    # stage 2; without the marker its second climb to the threshold read as noise.
    "regrip": ("P", "tab:orange", "grip lost: closes again"),
    "limit": ("s", "tab:purple", "joint limit (faulty)"),
    "reopen": ("v", "tab:purple", "reopened"),
    "stall": ("*", "black", "stall release"),
}
# Whole-grasp events drawn as vertical dotted lines across every panel: (colour, label).
GLOBAL_EVENTS = {
    "stage": ("0.45", "stage 2 (torque) begins"),
    "release": ("tab:orange", "string released"),
    "drop": ("tab:red", "object dropped"),
    "stop": ("black", "stopped (a modality's interrupt)"),
}


def _values(series: Sequence[float | None] | None, n: int, factor: float = 1.0) -> list[float]:
    """A trace series as floats (NaN for missing readings), padded or cut to ``n`` samples."""
    out = [math.nan if v is None else float(v) * factor for v in (series or [])][:n]
    return out + [math.nan] * (n - len(out))


def value_at(t: Sequence[float], y: Sequence[float], when: float) -> float:
    """The sample of ``y`` at the last trace time not after ``when`` (step-wise lookup)."""
    import bisect

    i = max(0, min(len(t) - 1, bisect.bisect_right(t, when) - 1))
    return y[i] if y else math.nan


def _motor_title(name: str, outcome: MotorOutcome | None) -> str:
    """A sensed motor's panel title: its name and how it ended."""
    if outcome is None:
        return name
    if not outcome.active:
        return f"{name}: inactive"
    how = ", undergrasp" if outcome.undergrasp else ""
    if outcome.faulty_activation:
        how = ", faulty activation"
    return f"{name}: stopped by {outcome.stopped_by}{how}"


def controller_thresholds_nm(
    profile: HandProfile, controller: str, mass_kg: float | None
) -> dict[str, float]:
    """The torque thresholds (N*m per sensed motor) ``controller`` stops fingers at on an
    object of ``mass_kg`` (kg): ``event-mass`` scales the profile's with the mass, the others
    use them as they are."""
    if controller == "event-mass":
        from handctl.control.controllers import mass_thresholds_nm

        return mass_thresholds_nm(profile, mass_kg)
    return {m.name: m.threshold_nm for m in profile.motors if m.threshold_nm is not None}


def plot_trace(
    result: GraspResult,
    profile: HandProfile,
    path: str | Path,
    torque_unit: str = "nm",
    *,
    thresholds_nm: Mapping[str, float] | None = None,
) -> Path:
    """Draw ``result``'s trace as a PNG at ``path`` (written atomically); returns the path.

    Angles in servo degrees; torques in ``torque_unit`` ("nm" or "lbin"); time in seconds
    since the grasp started; ``thresholds_nm``: as :func:`trace_figure` takes them.
    """
    fig = trace_figure(result, profile, torque_unit, thresholds_nm=thresholds_nm)
    out = Path(path)
    with atomic_write(out) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    return out


MIN_TRACE_WIDTH_IN = 8.5
"""Least width of a trace figure (inches): its title and a legend of two rows fit."""


def trace_figure(
    result: GraspResult,
    profile: HandProfile,
    torque_unit: str = "nm",
    *,
    thresholds_nm: Mapping[str, float] | None = None,
) -> Figure:
    """The figure :func:`plot_trace` writes (an Agg canvas, no pyplot state).

    Per sensed motor, its commanded angle (servo degrees) above its torque (``torque_unit``)
    against time (s), with the threshold the controller stopped it at dashed
    (``thresholds_nm``, N*m per motor, as :func:`controller_thresholds_nm` gives them; by
    default the profile's); the unsensed motors' commands in one panel below; one legend
    for every line and event under the panels.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    label, factor = TORQUE_UNITS[parse_torque_unit(torque_unit)]
    trace = result.trace
    t = list(trace.t)
    n = len(t)
    motors = [m for m in profile.motors if m.name in result.motors or m.name in trace.command_deg]
    sensed = [m for m in motors if m.sensor is not None]
    unsensed = [m for m in motors if m.sensor is None]

    ncols = max(1, len(sensed))
    nrows = 2 * bool(sensed) + bool(unsensed)
    # 3.4 in per sensed motor, but never narrower than the title and legend need: a hand
    # with one sensed motor or none (a gripper) got a 3.4 in figure that cut both off.
    width = max(3.4 * ncols, MIN_TRACE_WIDTH_IN)
    # The extra height is the title and the shared legend under the panels.
    fig = Figure(figsize=(width, 2.5 * max(nrows, 1) + 1.3), layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(max(nrows, 1), ncols)
    by_motor: dict[str, list] = {}
    for e in result.events:
        by_motor.setdefault(e.motor, []).append(e)
    global_events = [e for e in result.events if e.kind in GLOBAL_EVENTS]
    # One legend for the whole figure, under the panels: a legend inside a panel covered
    # its data, and explained only the lines of the panel it sat in.
    key: dict[str, Line2D] = {}

    def add_key(label: str, **style) -> None:  # type: ignore[no-untyped-def]
        key.setdefault(label, Line2D([], [], **style))

    def mark_global(ax) -> None:  # type: ignore[no-untyped-def]
        for e in global_events:
            colour, text = GLOBAL_EVENTS[e.kind]
            ax.axvline(e.t, color=colour, linestyle=":", linewidth=1.2)
            add_key(text, color=colour, linestyle=":", linewidth=1.2)

    def mark(ax, name: str, y: list[float], kinds: set[str]) -> None:  # type: ignore[no-untyped-def]
        for e in by_motor.get(name, []):
            if e.kind not in kinds or e.kind not in MOTOR_EVENTS:
                continue
            marker, colour, text = MOTOR_EVENTS[e.kind]
            style = dict(marker=marker, color=colour, linestyle="none", markersize=7,
                         markeredgecolor="black")  # fmt: skip
            ax.plot([e.t], [value_at(t, y, e.t)], zorder=5, **style)
            add_key(text, **style)

    angle_kinds = {"start", "target", "limit", "reopen", "stall"}
    torque_axes: list = []
    for col, m in enumerate(sensed):
        outcome = result.motors.get(m.name)
        cmd = _values(trace.command_deg.get(m.name), n)
        tq = _values(trace.torque_nm.get(m.name), n, factor)
        ax_a = fig.add_subplot(grid[0, col])
        # One torque scale for every finger: each on its own made a 0.06 N*m threshold sit
        # as high on its panel as a 0.16 N*m one, and the fingers' loads looked alike.
        ax_t = fig.add_subplot(grid[1, col], sharex=ax_a,
                               sharey=torque_axes[0] if torque_axes else None)  # fmt: skip
        torque_axes.append(ax_t)
        ax_a.plot(t, cmd, color="tab:blue", linewidth=1.5)
        add_key("commanded angle", color="tab:blue", linewidth=1.5)
        if outcome is not None:
            ax_a.axhline(outcome.target_deg, color="tab:blue", linestyle="--", linewidth=0.8)
            add_key("target angle", color="tab:blue", linestyle="--", linewidth=0.8)
        ax_a.set_title(_motor_title(m.name, outcome), fontsize=10)
        ax_a.set_ylabel("command (deg)")
        finite = [v for v in cmd if not math.isnan(v)]
        if not finite or max(finite) - min(finite) < 1.0:
            # A motor that never moved: its travel, not a +-0.05 degree axis around one value.
            ax_a.set_ylim(min(m.min_deg, m.max_deg) - 5, max(m.min_deg, m.max_deg) + 5)
        mark(ax_a, m.name, cmd, angle_kinds)
        ax_t.plot(t, tq, color="tab:red", linewidth=1.0)
        add_key("sensed torque", color="tab:red", linewidth=1.0)
        loads = trace.load_torque_nm.get(m.name)
        if loads:
            ax_t.plot(t, _values(loads, n, factor), color="0.55", linewidth=0.8)
            add_key("true load (sim)", color="0.55", linewidth=0.8)
        threshold = (
            m.threshold_nm if thresholds_nm is None else thresholds_nm.get(m.name, m.threshold_nm)
        )
        if threshold is not None:
            ax_t.axhline(threshold * factor, color="black", linestyle="--", linewidth=1.0)
            add_key("torque threshold", color="black", linestyle="--", linewidth=1.0)
        mark(ax_t, m.name, tq, {"threshold", "regrip"})
        ax_t.set_ylabel(f"torque ({label})")
        ax_t.set_xlabel("time (s)")
        for ax in (ax_a, ax_t):
            mark_global(ax)
            ax.grid(True, alpha=0.3)

    if unsensed:
        ax_u = fig.add_subplot(grid[nrows - 1, :])
        for m in unsensed:
            cmd = _values(trace.command_deg.get(m.name), n)
            outcome = result.motors.get(m.name)
            inactive = outcome is not None and not outcome.active
            (line,) = ax_u.plot(t, cmd, linewidth=1.3,
                                label=m.name + (" (inactive)" if inactive else ""))  # fmt: skip
            if outcome is not None:
                ax_u.axhline(outcome.target_deg, color=line.get_color(), linestyle="--",
                             linewidth=0.7)  # fmt: skip
                add_key("target angle", color="tab:blue", linestyle="--", linewidth=0.8)
            mark(ax_u, m.name, cmd, angle_kinds)
        mark_global(ax_u)
        ax_u.set_title("motors without a current sensor (command only)")
        ax_u.set_ylabel("command (deg)")
        ax_u.set_xlabel("time (s)")
        ax_u.grid(True, alpha=0.3)
        # Beside the panel, not on it: inside, it sat on the thumb's lines.
        ax_u.legend(title="motor", fontsize="small", loc="center left",
                    bbox_to_anchor=(1.005, 0.5))  # fmt: skip

    # As the console words it: without a hold test (--hold 0, no object) nothing was dropped.
    if result.success:
        verdict = "HELD"
    elif result.error:
        verdict = "ERROR"
    else:
        verdict = "DROPPED" if result.hold is not None else "NOT TESTED"
    fig.suptitle(
        f"{result.hand} {result.controller} grasp of {result.object} at H = "
        f"{result.height_in:g} in: {verdict}"
    )
    if key:
        # As few rows as the figure's width allows, filled evenly (a short last row).
        rows = math.ceil(len(key) / max(3, 2 * round(width / 3.4)))
        fig.legend(list(key.values()), list(key), loc="outside lower center",
                   ncols=math.ceil(len(key) / rows), fontsize="small")  # fmt: skip
    return fig


def write_trace_csv(result: GraspResult, path: str | Path) -> Path:
    """Write ``result``'s trace as CSV at ``path`` (atomically); returns the path.

    Columns: ``t_s``, then per motor ``<motor>_cmd_deg``, ``<motor>_torque_nm`` (sensed
    estimate, empty without a sensor) and ``<motor>_load_nm`` (true load, empty when the
    backend does not know it).
    """
    trace = result.trace
    names = list(result.motors)
    names += [k for k in trace.command_deg if k not in names]
    n = len(trace.t)
    columns: list[tuple[str, list[float]]] = []
    for name in names:
        columns.append((f"{name}_cmd_deg", _values(trace.command_deg.get(name), n)))
        columns.append((f"{name}_torque_nm", _values(trace.torque_nm.get(name), n)))
        columns.append((f"{name}_load_nm", _values(trace.load_torque_nm.get(name), n)))

    def cell(v: float) -> str:
        return "" if math.isnan(v) else f"{v:.6g}"

    out = Path(path)
    with atomic_write(out) as tmp, tmp.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["t_s", *(c for c, _ in columns)])
        for i, ti in enumerate(trace.t):
            writer.writerow([f"{ti:.4f}", *(cell(values[i]) for _, values in columns)])
    return out


def write_trace(
    result: GraspResult,
    profile: HandProfile,
    path: str | Path,
    *,
    torque_unit: str = "nm",
    thresholds_nm: Mapping[str, float] | None = None,
) -> Path:
    """Write the trace as PNG or CSV, chosen by the suffix of ``path``.

    Any other suffix raises HandctlError. ``torque_unit`` and ``thresholds_nm`` (N*m per
    motor, the dashed lines; default the profile's) apply to the PNG; the CSV is always in
    N*m (its column names say so).
    """
    out = check_trace_path(path)
    if out.suffix.lower() == ".png":
        return plot_trace(result, profile, out, torque_unit, thresholds_nm=thresholds_nm)
    return write_trace_csv(result, out)
