"""A markdown report with PNGs from a results file (``handctl batch report``).

What it shows follows the source's evaluation: success rate and undergrasp counts per
controller x predictor x height x object class (its tables); per-motor angular error of each
predictor's targets against the simulated operator's taught pattern, overgrasp and
undergrasp in two colours (its Figures 3.18 to 3.21); torque and angle traces of chosen
trials, open-loop beside event-based (Figures 5.5 to 5.7); and a grid of final-grasp
snapshots, open-loop beside event-based (Figure 5.9).

Angles in servo degrees, torques in N*m (lb-in in the trace plots' second axis label).
"""

from __future__ import annotations

import io
import json
from collections import defaultdict
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from handctl.errors import HandctlError
from handctl.experiments.results import ResultStore
from handctl.outfiles import check_parent_dir

if TYPE_CHECKING:
    from handctl.profile import HandProfile

MAX_TRACE_PAIRS = 2
MAX_SNAPSHOT_ROWS = 6
OVER_COLOUR = "#c0392b"
UNDER_COLOUR = "#2471a3"


def counted(n: int, noun: str) -> str:
    """``n`` and ``noun``, plural (an ``s`` added) unless ``n`` is 1: "1 trial", "2 trials"
    (the report and the run's summary said "1 trials")."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _group(
    rows: Iterable[dict[str, Any]], *keys: str
) -> dict[tuple[Any, ...], list[dict[str, Any]]]:
    out: dict[tuple[Any, ...], list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        out[tuple(r[k] for k in keys)].append(r)
    return out


def _stats(rows: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(rows)
    ok = sum(r["success"] for r in rows)
    return {
        "trials": n,
        "success_rate": None if n == 0 else ok / n,
        "successes": ok,
        "firm": sum(r["firm"] for r in rows),
        "drops": sum(r["dropped"] for r in rows),
        "undergrasps": sum(r["undergrasps"] for r in rows),
        "undergrasps_sensed": sum(r["undergrasps_sensed"] for r in rows),
        "faulty_activations": sum(r["faulty_activations"] for r in rows),
    }


def _order(key: tuple[Any, ...]) -> tuple[tuple[int, float, str], ...]:
    """A table row's sort key: numbers (heights, in) by value, names as text (as text,
    heights sorted 12.5 in before 2.5 in)."""
    return tuple((0, float(x), "") if isinstance(x, int | float) else (1, 0.0, str(x)) for x in key)


def _table(
    title: str, groups: dict[tuple[Any, ...], list[dict[str, Any]]], names: list[str]
) -> str:
    head = [*names, "trials", "held", "success", "firm", "drops"]
    head += ["undergrasps (sensed fingers)", "faulty"]
    lines = [f"### {title}", "", "| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for key in sorted(groups, key=_order):
        s = _stats(groups[key])
        rate = "-" if s["success_rate"] is None else f"{100 * s['success_rate']:.1f} %"
        cells = [
            *(f"{k:g}" if isinstance(k, float) else str(k) for k in key),
            str(s["trials"]),
            str(s["successes"]),
            rate,
            str(s["firm"]),
            str(s["drops"]),
            f"{s['undergrasps']} ({s['undergrasps_sensed']})",
            str(s["faulty_activations"]),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _error_reasons(errored: list[dict[str, Any]]) -> list[tuple[str, int]]:
    """Each distinct error (white space collapsed) and how many trials ended in it, most
    first, ties by name (in stored order, as Counter.most_common leaves them, two runs of
    one plan listed them differently)."""
    from collections import Counter

    counts = Counter(" ".join(str(r["error"]).split()) for r in errored)
    return sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> None:
    from handctl.outfiles import atomic_write

    with atomic_write(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    _plt().close(fig)


def _controller_colours(controllers: Iterable[str]) -> dict[str, str]:
    """One colour per controller, the same in every figure of a report (the source's
    open-loop beside event-based); controllers beyond those two take the next ones."""
    fixed = {"open-loop": "tab:gray", "event": "tab:blue"}
    spare = iter(["tab:orange", "tab:green", "tab:purple", "tab:brown"])
    return {c: fixed.get(c) or next(spare, "black") for c in controllers}


def plot_success(rows: list[dict[str, Any]], path: Path, *, subject: str = "") -> None:
    """Success rate per predictor, one bar per controller; undergrasps per height below.

    ``subject`` (such as "H2, plan reproduce-h2") heads the figure.
    """
    plt = _plt()
    controllers = sorted({r["controller"] for r in rows})
    predictors = sorted({r["predictor"] for r in rows})
    heights = sorted({r["height_in"] for r in rows})
    colours = _controller_colours(controllers)
    fig, (ax1, ax2) = plt.subplots(
        2, 1, figsize=(max(6.5, 1.1 * len(predictors) + 2.5), 7.5), layout="constrained"
    )
    width = 0.8 / max(1, len(controllers))
    for j, ctrl in enumerate(controllers):
        rates: list[float | None] = []
        for p in predictors:
            sel = [r for r in rows if r["controller"] == ctrl and r["predictor"] == p]
            rates.append(100 * sum(r["success"] for r in sel) / len(sel) if sel else None)
        bars = ax1.bar([i + j * width for i in range(len(predictors))],
                       [0.0 if v is None else v for v in rates], width, label=ctrl,
                       color=colours[ctrl])  # fmt: skip
        # The value on each bar: a 0 % or 0-undergrasp bar is otherwise no bar at all. A
        # predictor with no trial under this controller yet (a partial run) is "-", not 0 %.
        ax1.bar_label(bars, labels=["-" if v is None else f"{v:.0f}" for v in rates],
                      fontsize=8, padding=2)  # fmt: skip
        unders = [
            sum(r["undergrasps"] for r in rows if r["controller"] == ctrl and r["height_in"] == h)
            for h in heights
        ]
        bars = ax2.bar([i + j * width for i in range(len(heights))], unders, width,
                       label=ctrl, color=colours[ctrl])  # fmt: skip
        ax2.bar_label(bars, fmt="%d", fontsize=8, padding=2)
    # Slanted names end at their tick (rotated about their centre, they sat beside it).
    ax1.set_xticks([i + 0.4 - width / 2 for i in range(len(predictors))], predictors,
                   rotation=20, ha="right", rotation_mode="anchor")  # fmt: skip
    ax1.set_xlabel("predictor (source of the target angles)")
    ax1.set_ylabel("success (% of trials held)")
    ax1.set_ylim(0, 112)  # room for the bar labels above 100 %
    ax1.set_title("Hold-test success per predictor")
    ax2.set_xticks(
        [i + 0.4 - width / 2 for i in range(len(heights))], [f"{h:g} in" for h in heights]
    )
    ax2.set_xlabel("object height H below the index metacarpal")
    ax2.set_ylabel("undergrasped motors (all trials)")
    ax2.set_ylim(0, max(1, ax2.get_ylim()[1] * 1.1))
    ax2.set_title("Undergrasps per height (active motor touching nothing)")
    for ax in (ax1, ax2):
        ax.grid(axis="y", alpha=0.3)
        ax.set_axisbelow(True)
    # One legend for both panels, beside them: inside, it sat on the bars.
    fig.legend(*ax1.get_legend_handles_labels(), title="controller", loc="outside right upper")
    if subject:
        fig.suptitle(subject)
    _save(fig, path)


def angle_errors(
    rows: list[dict[str, Any]], taught: dict[tuple[str, float], dict[str, Any]], motors: list[str]
) -> dict[str, dict[str, Any]]:
    """Per predictor and motor: mean overgrasp (target above the taught angle) and mean
    undergrasp (below), in servo degrees, over each object x height once (the targets do not
    depend on the controller nor on the condition: the first stored row of each is taken).
    """
    out: dict[str, dict[str, Any]] = {}
    seen: set[tuple[str, str, float]] = set()
    acc: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        k = (r["predictor"], r["object"], r["height_in"])
        ref = taught.get((r["object"], r["height_in"]))
        # Not only the first row's condition: an object x height whose trials under that
        # condition were not stored yet (a partial run) was left out of the errors.
        if k in seen or ref is None:
            continue
        seen.add(k)
        for m in motors:
            if m in r["targets"] and m in ref["pattern"]:
                acc[r["predictor"]][m].append(float(r["targets"][m]) - float(ref["pattern"][m]))
    # By name: in the order first stored (the workers' finishing order), --json's keys
    # changed from run to run.
    for pred, per in sorted(acc.items()):
        out[pred] = {}
        for m in motors:
            errs = per.get(m, [])
            over = [e for e in errs if e > 0]
            under = [-e for e in errs if e < 0]
            n = max(1, len(errs))
            out[pred][m] = {
                "n": len(errs),
                "over_mean_deg": sum(over) / n,
                "under_mean_deg": sum(under) / n,
                "ad_deg": sum(abs(e) for e in errs) / n,
            }
    return out


def plot_angle_errors(
    errors: dict[str, dict[str, Any]], motors: list[str], path: Path, *, subject: str = ""
) -> None:
    """Per predictor, a panel of per-motor mean overgrasp (up, red) and undergrasp (down,
    blue) of its targets against the taught pattern, servo degrees; one y scale for all."""
    plt = _plt()
    preds = sorted(errors)
    cols = min(3, len(preds))
    rows_n = (len(preds) + cols - 1) // cols
    # sharey: panels side by side on their own scales made a 5 degree error look like 50.
    fig, axes = plt.subplots(rows_n, cols, figsize=(0.55 * len(motors) * cols + 1.5,
                             3.2 * rows_n + 0.9), squeeze=False, sharey=True,
                             layout="constrained")  # fmt: skip
    for ax, pred in zip(axes.flat, preds, strict=False):
        over = [errors[pred][m]["over_mean_deg"] for m in motors]
        under = [-errors[pred][m]["under_mean_deg"] for m in motors]
        ax.bar(motors, over, color=OVER_COLOUR, label="overgrasp (target past taught)")
        ax.bar(motors, under, color=UNDER_COLOUR, label="undergrasp (target short of taught)")
        ax.axhline(0, color="black", lw=0.6)
        ax.set_title(f"predictor {pred}", fontsize=10)
        ax.set_xlabel("motor")
        ax.grid(axis="y", alpha=0.3)
        ax.set_axisbelow(True)
    for ax in axes[:, 0]:
        ax.set_ylabel("mean error vs taught (deg)")
    for ax in list(axes.flat)[len(preds) :]:
        ax.axis("off")
    # Under the panels, not on the first one's bars.
    fig.legend(*axes.flat[0].get_legend_handles_labels(), loc="outside lower center", ncols=2,
               fontsize=9)  # fmt: skip
    head = "Per-motor angle error of the targets against the taught pattern"
    fig.suptitle(f"{subject}\n{head}" if subject else head)
    _save(fig, path)


def _pairs(rows: list[dict[str, Any]]) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """(open-loop, event-based) trials of the same object, height, predictor and condition,
    those where the outcomes differ first."""
    by = _group(rows, "object", "height_in", "predictor", "condition", "repeat")
    out = []
    for group in by.values():
        ol = [r for r in group if r["controller"] == "open-loop"]
        # The plain event-based controller first, then others by name: in stored order, a
        # plan with event and event-mass drew whichever a worker stored first.
        ev = sorted(
            (r for r in group if r["controller"] != "open-loop"),
            key=lambda r: (r["controller"] != "event", r["controller"]),
        )
        if ol and ev:
            out.append((ol[0], ev[0]))

    def interest(pair: tuple[dict[str, Any], dict[str, Any]]) -> tuple[int, int, str]:
        a, b = pair
        differs = a["success"] != b["success"] or a["undergrasps_sensed"] != b["undergrasps_sensed"]
        return (0 if differs else 1, -a["undergrasps_sensed"], a["key"])

    return sorted(out, key=interest)


# Per-motor events drawn on the report's traces: where a finger stopped or changed course.
# The cubics' starts and targets are left out: the command lines show them, and eight motors'
# worth of them hid the few markers that say why a finger stopped.
_ANGLE_EVENTS = ("limit", "reopen", "stall")
_TORQUE_EVENTS = ("threshold", "regrip")


def plot_traces(
    pair: tuple[dict[str, Any], dict[str, Any]],
    path: Path,
    sensed: list[str],
    *,
    thresholds: dict[str, float] | None = None,
    subject: str = "",
    profile: HandProfile | None = None,
) -> None:
    """Open-loop (left) beside event-based (right), against time (s): every motor's commanded
    angle (servo degrees) on top; below it one row per sensed finger, its sensed torque (N*m,
    lb-in on the right) with its threshold (``thresholds``, N*m per motor; none drawn for a
    motor not in it) dashed; an ``event-mass`` trial's are scaled with its mass as that
    controller scales them (needs ``profile``). Markers: threshold reached and grip lost
    (torque rows), joint limit, reopened and stall release (angle row); dotted lines: stage 2
    begins, string released, object dropped (the trial's stored events)."""
    from handctl.plots import GLOBAL_EVENTS, MOTOR_EVENTS, value_at
    from handctl.units import LBIN_NM

    plt = _plt()
    thresholds = thresholds or {}
    names = list(dict.fromkeys(m for r in pair if r["trace"] for m in r["trace"]["command_deg"]))
    rows_t = [m for m in sensed if any(r["trace"] and r["trace"]["torque_nm"].get(m) for r in pair)]
    # The angle row is taller: it carries every motor; a torque row carries one finger, so
    # its threshold line and markers belong to that finger alone (four fingers' torques in
    # one panel, with four thresholds, could not say which finger stopped where).
    fig = plt.figure(figsize=(12, 3.2 + 1.55 * len(rows_t) + 1.2), layout="constrained")
    grid = fig.add_gridspec(1 + len(rows_t), 2, height_ratios=[2.0] + [1.0] * len(rows_t))
    top = [fig.add_subplot(grid[0, 0])]
    top.append(fig.add_subplot(grid[0, 1], sharex=top[0], sharey=top[0]))
    torque: list[list[Any]] = []
    for i in range(len(rows_t)):
        # One torque scale for every finger and both controllers: a finger's 0.06 N*m did
        # not look like another's 0.16.
        first = torque[0][0] if torque else None
        left = fig.add_subplot(grid[1 + i, 0], sharex=top[0], sharey=first)
        torque.append([left, fig.add_subplot(grid[1 + i, 1], sharex=top[0], sharey=left)])
    # A motor keeps one colour in every panel; motors with no current sensor (the thumb)
    # are dashed, so the eight lines of H2 fall into the two groups the torques split them in.
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    style = {
        m: {"color": cycle[i % len(cycle)], "ls": "-" if m in sensed else "--"}
        for i, m in enumerate(names)
    }
    motor_keys: dict[str, Any] = {}
    event_keys: dict[str, Any] = {}
    from matplotlib.lines import Line2D

    def marker(ax: Any, kind: str, when: float, y: float, colour: str) -> None:
        shape, _, text = MOTOR_EVENTS[kind]
        ax.plot([when], [y], marker=shape, ms=8, ls="none", color=colour, mec="black", zorder=5)
        # The legend's marker in grey: its colour on the plot is the motor's.
        event_keys.setdefault(text, Line2D([], [], marker=shape, ms=8, ls="none", color="0.6",
                                           mec="black"))  # fmt: skip

    for col, r in enumerate(pair):
        tr = r["trace"]
        col_thresholds = thresholds
        if r["controller"] == "event-mass" and profile is not None and thresholds:
            from handctl.control.controllers import mass_thresholds_nm

            # The trial's own stopping torques, not the profile's: the drawn line is where
            # this controller stopped the finger.
            scaled = mass_thresholds_nm(profile, r.get("mass_kg"), thresholds)
            col_thresholds = {m: scaled[m] for m in thresholds if m in scaled}
        verdict = "held" if r["success"] else ("dropped" if r["dropped"] else "failed")
        under = ", ".join(r["undergrasp_motors"]) or "none"
        top[col].set_title(f"{r['controller']}: {verdict}; undergrasp: {under}", fontsize=10)
        if not tr:
            continue
        t = tr["t"]
        events = (r.get("result") or {}).get("events") or []
        outcomes = (r.get("result") or {}).get("motors") or {}
        for m, series in tr["command_deg"].items():
            (line,) = top[col].plot(t, series, label=m, lw=1.1, **style[m])
            motor_keys.setdefault(m, line)
        for e in events:
            if e["kind"] in _ANGLE_EVENTS and e["motor"] in tr["command_deg"]:
                y = value_at(t, tr["command_deg"][e["motor"]], e["t"])
                marker(top[col], e["kind"], e["t"], y, style[e["motor"]]["color"])
        for ax, m in zip((row[col] for row in torque), rows_t, strict=True):
            series = [float("nan") if v is None else v for v in tr["torque_nm"].get(m) or []]
            ax.plot(t[: len(series)], series, label=m, lw=1, **style[m])
            if m in col_thresholds:
                # An event-mass trial's line is its mass-scaled threshold, not the profile's:
                # dash-dotted and named so (the legend called both the profile's).
                own = col_thresholds is not thresholds
                ls = "-." if own else "--"
                ax.axhline(col_thresholds[m], color="black", ls=ls, lw=1.0)
                text = f"torque threshold ({'scaled with the mass' if own else 'profile'})"
                event_keys.setdefault(text, Line2D([], [], color="black", ls=ls, lw=1.0))
            for e in events:
                if e["kind"] in _TORQUE_EVENTS and e["motor"] == m:
                    marker(ax, e["kind"], e["t"], value_at(t, series, e["t"]), style[m]["color"])
            o = outcomes.get(m)
            how = "" if o is None else (
                "inactive" if not o["active"] else f"stopped by {o['stopped_by']}"
                + ("" if o["contact"] else ", no contact")
            )  # fmt: skip
            ax.text(0.01, 0.93, f"{m}: {how}" if how else m, transform=ax.transAxes,
                    fontsize=8, va="top", color=style[m]["color"],
                    bbox={"facecolor": "white", "alpha": 0.8, "lw": 0})  # fmt: skip
        for ax in [top[col], *(row[col] for row in torque)]:
            for e in events:
                if e["kind"] in GLOBAL_EVENTS:
                    colour, text = GLOBAL_EVENTS[e["kind"]]
                    ax.axvline(e["t"], color=colour, ls=":", lw=1.2)
                    event_keys.setdefault(text, Line2D([], [], color=colour, ls=":", lw=1.2))
    for ax in fig.axes:
        ax.grid(alpha=0.3)
    bottom = torque[-1] if torque else top
    for ax in bottom:
        ax.set_xlabel("time (s)")
    for ax in fig.axes:
        if ax not in bottom:
            ax.tick_params(labelbottom=False)
        if ax not in (top[0], *(row[0] for row in torque)):
            ax.tick_params(labelleft=False)
    top[0].set_ylabel("command (deg)")
    for row in torque:
        row[0].set_ylabel("sensed torque (N·m)")
        lbin = row[1].secondary_yaxis(
            "right", functions=(lambda nm: nm / LBIN_NM, lambda lb: lb * LBIN_NM)
        )
        lbin.set_ylabel("(lb-in)")
    # Off the lines: the motors beside the angle row they name, the events and the threshold
    # under the panels (two legends at one outside spot were drawn over each other).
    if motor_keys:
        fig.legend(
            list(motor_keys.values()),
            list(motor_keys),
            title="motor\n(dashed: no\ncurrent sensor)",
            loc="outside right upper",
            fontsize=9,
        )
    if event_keys:
        fig.legend(
            list(event_keys.values()),
            list(event_keys),
            title="events (a marker takes its motor's colour); torques are raw samples, "
            "the controller acts on their filtered value",
            loc="outside lower center",
            ncols=min(len(event_keys), 4),
            fontsize=9,
        )
    a = pair[0]
    what = f"{a['object']} at H = {a['height_in']:g} in, predictor {a['predictor']}"
    what += "" if a["condition"] == "nominal" else f", {a['condition']}"
    fig.suptitle(f"{subject}: {what}" if subject else what)
    _save(fig, path)


def snapshot_title(r: dict[str, Any]) -> str:
    """A final-grasp tile's title. The condition and repeat are named (unless nominal and
    the first): two trials of one object, height and predictor under two conditions had the
    same title, so the grid seemed to show one trial twice with two outcomes."""
    # An error is said as one: such a grasp keeps its snapshot, and its tile read "dropped".
    verdict = "held" if r["success"] else ("error" if r.get("error") else "dropped")
    extra = "" if r["condition"] == "nominal" else f", {r['condition']}"
    extra += "" if not r["repeat"] else f", repeat {r['repeat'] + 1}"
    return (
        f"{r['controller']}: {r['object']} {r['height_in']:g} in, {r['predictor']}{extra} "
        f"({verdict})"
    )


def snapshot_size(
    settings: dict[str, Any] | None, hand_width_in: float | None, *, framed_alone: bool = True
) -> str:
    """A tile's second title line: the object's real size (inches, from the trial's stored
    settings) and its width as a fraction of the hand's D_h; "size not stored" for a trial
    stored before results files kept its settings. ``framed_alone``: the snapshot was zoomed
    to fit its own grasp (stored before snapshots were taken with the fixed camera), so this
    line, not the picture, is what compares two objects' sizes, and it says so."""
    alone = "; framed on its own" if framed_alone else ""
    obj = (settings or {}).get("object")
    if not obj:
        return f"size not stored{alone}"
    from handctl.units import m_to_in

    d_in = m_to_in(float(obj["diameter_m"]))
    l_in = m_to_in(float(obj["length_m"]))
    share = "" if not hand_width_in else f" = {d_in / hand_width_in:.2f} D_h"
    size = f"D_o {d_in:.2f} in{share}"
    if obj.get("shape") != "sphere":
        size += f", L_o {l_in:.2f} in"
    return f"{size}{alone}"


def _shown_pairs(
    pairs: list[tuple[dict[str, Any], dict[str, Any]]],
) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """The pairs the snapshot grid shows: both trials have a snapshot, at most
    :data:`MAX_SNAPSHOT_ROWS`."""
    return [p for p in pairs if p[0]["snapshot"] and p[1]["snapshot"]][:MAX_SNAPSHOT_ROWS]


def snapshots_scale(pairs: list[tuple[dict[str, Any], dict[str, Any]]]) -> float | None:
    """The one scale (mm per pixel at the hand's centre) of every snapshot the grid shows,
    when each was taken with the simulated hand's fixed camera and they agree (to 0.5 %);
    None when any was framed on its own (auto framing, or stored before snapshots carried
    their scale) or when the grid is empty."""
    from handctl.hardware.sim.snapshot import read_scale

    scales = [read_scale(r["snapshot"]) for pair in _shown_pairs(pairs) for r in pair]
    if not scales or any(s is None or s.framing != "fixed" for s in scales):
        return None
    values = [s.mm_per_px for s in scales if s is not None]
    if max(values) > min(values) * 1.005:
        return None  # fixed cameras of two hands: not one scale
    return values[0]


def _scale_bar(ax: Any, mm_per_px: float, bar_mm: float) -> None:
    """A ``bar_mm`` long scale bar in the lower right of an image tile whose data units are
    the image's pixels (``imshow``), at ``mm_per_px``."""
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    ax.add_artist(
        AnchoredSizeBar(
            ax.transData,
            bar_mm / mm_per_px,
            f"{bar_mm:g} mm",
            "lower right",
            pad=0.4,
            sep=3,
            color="black",
            frameon=False,
            size_vertical=2,
            fontproperties={"size": 8},
        )
    )


def plot_snapshots(
    pairs: list[tuple[dict[str, Any], dict[str, Any]]],
    path: Path,
    *,
    subject: str = "",
    settings: dict[str, dict[str, Any] | None] | None = None,
    hand_width_in: float | None = None,
) -> bool:
    """A grid of final-grasp snapshots, open-loop (left) beside event-based (right); False
    (and nothing written) when no pair has both.

    Batch trials are shot with the simulated hand's fixed camera (one camera for the hand),
    so the tiles are at one scale (:func:`snapshots_scale`): each gets the same scale bar
    (mm, at the hand's centre) and the figure's title says so. Tiles stored before that, or
    of mixed scales, were zoomed to fit their own hand and object: each says it was framed
    on its own, and the title warns that a small sphere and a tall cup fill their tiles
    alike; a tile whose own scale is known still gets its own bar. Each tile names the
    object's real size (``settings``: per trial key, the stored settings; ``hand_width_in``:
    the hand's D_h, inches).
    """
    plt = _plt()
    import matplotlib.image as mpimg

    from handctl.hardware.sim.snapshot import read_scale, scale_bar_mm

    settings = settings or {}
    pairs = _shown_pairs(pairs)
    if not pairs:
        return False
    common = snapshots_scale(pairs)
    # constrained: tight_layout left the figure title on the first row's tile titles.
    fig, axes = plt.subplots(len(pairs), 2, figsize=(8, 3.3 * len(pairs) + 0.8), squeeze=False,
                             layout="constrained")  # fmt: skip
    bar_mm: float | None = None
    for row, pair in zip(axes, pairs, strict=True):
        for ax, r in zip(row, pair, strict=True):
            img = mpimg.imread(io.BytesIO(r["snapshot"]), format="png")
            ax.imshow(img)
            ax.axis("off")
            # The outcome in colour too, so a dropped grasp stands out in a tall grid.
            colour = "black" if r["success"] else OVER_COLOUR
            size = snapshot_size(settings.get(r["key"]), hand_width_in, framed_alone=common is None)
            ax.set_title(f"{snapshot_title(r)}\n{size}", fontsize=9, color=colour)
            scale = read_scale(r["snapshot"])
            if scale is not None:
                # One bar length for the whole grid when it is at one scale.
                tile_bar = scale_bar_mm(scale.mm_per_px, img.shape[1])
                bar_mm = tile_bar if bar_mm is None or common is None else bar_mm
                _scale_bar(ax, scale.mm_per_px, bar_mm)
    head = "Final grasps: open-loop (left) and event-based (right)"
    if common is not None:
        head += f"\nat one scale (one camera for the hand): the bar is {bar_mm:g} mm at the hand"
    else:
        head += (
            "\nnot to one scale: each tile is zoomed to fit its hand and object (sizes under "
            "titles)"
        )
    fig.suptitle(f"{subject}: {head}" if subject else head)
    _save(fig, path)
    return True


def build_report(
    results: Path, out_dir: Path, *, progress: Callable[[float], None] | None = None
) -> dict[str, Any]:
    """Write ``out_dir/report.md`` and its PNGs; returns what was written (stable keys)."""
    from handctl.profile import load_profile

    if out_dir.exists() and not out_dir.is_dir():
        raise HandctlError(f"--out {str(out_dir)!r} is a file; give a directory for the report")
    check_parent_dir(out_dir, what="--out")  # missing, or a file ("r.sqlite/report")
    import os

    # Before any figure is drawn: a directory that cannot be written ended in mkdir's or
    # savefig's traceback (a report of read-only results, written beside them).
    target = out_dir if out_dir.is_dir() else out_dir.parent.resolve()
    if not os.access(target, os.W_OK | os.X_OK):
        raise HandctlError(
            f"--out {str(out_dir)!r}: directory {str(target)!r} is not writable; give a "
            "directory you can write"
        )
    with ResultStore(results, readonly=True) as store:
        meta = store.meta()
        rows = store.rows(with_blobs=True)
        taught = store.taught()
        settings = store.settings()
    if not rows:
        raise HandctlError(f"results file {str(results)!r} holds no trials yet; run a plan first")
    hand = meta.get("hand", "?")
    thresholds: dict[str, float] = {}
    threshold_note = ""
    trace_profile: HandProfile | None = None
    hand_width_in: float | None = None
    try:
        profile = load_profile(hand)
        motors = list(profile.motor_names)
        sensed = [m.name for m in profile.motors if m.sensor is not None]
        hand_width_in = profile.dimensions.D_h_in
        # The results keep no thresholds: the profile's are drawn only when it is the one the
        # trials ran with (an edited built-in would draw lines the controller never used).
        if meta.get("profile_digest") in (None, profile.digest):
            thresholds = {
                m.name: m.threshold_nm for m in profile.motors if m.threshold_nm is not None
            }
            trace_profile = profile
        else:
            threshold_note = (
                f"the profile {hand} has changed since these trials ran, so its thresholds "
                "are not drawn"
            )
    except HandctlError:
        # A plan's hand given as a profile file: the results name the hand, not the file.
        # Its traces still list the motors in the profile's order (targets are stored with
        # sorted keys: T after P on H1) and carry torques for the sensed ones only; taking
        # every motor as sensed drew an unsensed thumb as a finger with a current sensor.
        traces = [r["trace"] for r in rows if r.get("trace")]
        motors = list(
            dict.fromkeys(
                [m for tr in traces for m in tr["command_deg"]]
                + sorted({m for r in rows for m in r["targets"]})
            )
        )
        sensed = (
            [
                m
                for m in motors
                if any(v is not None for tr in traces for v in tr["torque_nm"].get(m) or [])
            ]
            if traces
            else motors
        )
        threshold_note = (
            f"the hand {hand!r} is a profile file the results do not keep, so its thresholds "
            "are not drawn"
        )
    try:
        out_dir.mkdir(exist_ok=True)
    except OSError as exc:
        raise HandctlError(f"--out {str(out_dir)!r}: cannot make the directory: {exc}") from None
    figures: list[str] = []

    def tick(f: float) -> None:
        if progress is not None:
            progress(f)

    subject = f"{hand}, plan {meta.get('plan', '?')}"
    md = [f"# Batch report: {meta.get('plan', '?')} on {hand}", ""]
    md += [
        f"{counted(len(rows), 'trial')} from `{results.name}`. Success (held) = the source's "
        "test: after the",
        "string is released the object is still in the hand, at rest, when the hold ends; firm =",
        "held without ever moving more than the hold's tolerance (10 mm). Undergrasp = a motor",
        "planned active whose finger touches nothing at the end of the grasp; in brackets those",
        "of the sensed fingers (I, M, R, P on the source's hands), which the event-based",
        "controller can correct.",
    ]
    md.append("")
    errored = [r for r in rows if r["error"]]
    if errored:
        # Said, not only counted: a trial that could not run, or ran without its hold test,
        # is in the tables as not held with no undergrasp, which a file of failed trials made
        # read as grasps that all dropped cleanly.
        reasons = _error_reasons(errored)
        md += [
            # "1 of 1 trial", "1 of 2 trials": the noun goes with the number next to it.
            f"{len(errored)} of {counted(len(rows), 'trial')} ended in an error (the `error` "
            "column of",
            "`batch export`); they count below as not held:",
            "",
            *(f"- {n} x {reason}" for reason, n in reasons[:5]),
            *([f"- and {counted(len(reasons) - 5, 'other reason')}"] if len(reasons) > 5 else []),
            "",
        ]
    conditions = sorted({r["condition"] for r in rows})
    if len(conditions) > 1:
        md.append(
            _table(
                "Per condition",
                _group(rows, "condition", "controller"),
                ["condition", "controller"],
            )
        )
    md.append(
        _table(
            "Per controller and object class",
            _group(rows, "controller", "object_class"),
            ["controller", "object class"],
        )
    )
    md.append(
        _table(
            "Per controller and predictor",
            _group(rows, "controller", "predictor"),
            ["controller", "predictor"],
        )
    )
    md.append(
        _table(
            "Per controller and height",
            _group(rows, "controller", "height_in"),
            ["controller", "height (in)"],
        )
    )
    md.append(
        _table(
            "Per controller, predictor, height and object class",
            _group(rows, "controller", "predictor", "height_in", "object_class"),
            ["controller", "predictor", "height (in)", "object class"],
        )
    )
    tick(0.2)
    plot_success(rows, out_dir / "success.png", subject=subject)
    figures.append("success.png")
    md += ["## Success and undergrasps", "", "![success](success.png)", ""]
    tick(0.4)

    errors = angle_errors(rows, taught, motors)
    # The oracle's targets are the taught pattern itself. Results files name its predictor
    # (whatever the plan called it); those from before, only by the name "oracle".
    from handctl.experiments.runner import PREDICTOR_SOURCES_KEY

    sources = meta.get(PREDICTOR_SOURCES_KEY)
    oracles = (
        {"oracle"}
        if sources is None
        else {name for name, source in json.loads(sources).items() if source == "oracle"}
    )
    for name in oracles:
        errors.pop(name, None)
    if errors:
        plot_angle_errors(errors, motors, out_dir / "angle_errors.png", subject=subject)
        figures.append("angle_errors.png")
        md += [
            "## Angle errors against the taught pattern",
            "",
            "Mean per motor over every object x height, overgrasp (target past the taught angle)",
            "in red, undergrasp in blue (servo degrees).",
            "",
            "![angle errors](angle_errors.png)",
            "",
            "| predictor | " + " | ".join(motors) + " | mean AD |",
            "|" + " --- |" * (len(motors) + 2),
        ]
        for pred in sorted(errors):
            ads = [errors[pred][m]["ad_deg"] for m in motors]
            md.append(
                f"| {pred} | "
                + " | ".join(f"{a:.1f}" for a in ads)
                + f" | {sum(ads) / len(ads):.1f} |"
            )
        md.append("")
    tick(0.6)

    pairs = _pairs(rows)
    if pairs:
        md += ["## Traces: open-loop beside event-based", ""]
        md += [
            "Commanded angles of every motor on top; below, each sensed finger's torque (raw",
            "samples, every 5th control tick) with its threshold dashed (an event-mass trial's",
            "scaled with its mass, dash-dotted). The controller stops a",
            "finger on its filtered torque (a moving average, confirmed on several ticks), so a",
            "single raw spike above the line does not stop it; an X marks where it did. A plus",
            "marks a finger whose torque fell away (grip lost) closing again in stage 2.",
            "",
        ]
        if threshold_note:
            md += [f"Thresholds: {threshold_note}.", ""]
        for i, pair in enumerate(pairs[:MAX_TRACE_PAIRS]):
            name = f"trace_{i + 1}.png"
            plot_traces(
                pair, out_dir / name, sensed, thresholds=thresholds, subject=subject,
                profile=trace_profile,
            )  # fmt: skip
            figures.append(name)
            md += [f"![trace {i + 1}]({name})", ""]
    tick(0.8)
    if pairs and plot_snapshots(
        pairs,
        out_dir / "snapshots.png",
        subject=subject,
        settings=settings,
        hand_width_in=hand_width_in,
    ):
        figures.append("snapshots.png")
        md += ["## Final grasps", ""]
        common = snapshots_scale(pairs)
        if common is not None:
            md += [
                "Every snapshot is taken by one camera fixed for the hand, so the tiles are at",
                f"one scale: {common:.2f} mm per pixel at the hand's centre (parts nearer the",
                "camera look a little larger), shown by the bar in each tile. The object's real",
                "size is under each tile's title.",
                "",
            ]
        else:
            md += [
                "Each snapshot is zoomed to fit its hand and object (trials stored before",
                "snapshots were taken with the fixed camera), so the tiles are not at one",
                "scale: the hand is the same in every tile, and how large it looks shows the",
                "tile's zoom. The object's real size is under each tile's title.",
                "",
            ]
        md += [
            "![snapshots](snapshots.png)",
            "",
        ]
    report = out_dir / "report.md"
    from handctl.outfiles import write_text_atomic

    write_text_atomic(report, "\n".join(md))
    tick(1.0)
    from handctl.experiments.runner import summarize

    # batch run --json's summary, key for key: this one lacked firm_rate and errors.
    summary = summarize(rows)
    return {
        "report": str(report),
        "figures": [str(out_dir / f) for f in figures],
        "trials": len(rows),
        "summary": {c: summary[c] for c in sorted(summary)},
        "angle_errors": errors,
    }
