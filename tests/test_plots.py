"""The figures people read: the grasp trace (``grasp --trace F.png``) and the batch report's
success and angle-error figures; what a reader needs is on them, and legends sit off the data."""

from __future__ import annotations

from pathlib import Path

import pytest

from handctl.control.controllers import make_controller
from handctl.control.plan import GraspPlan, GraspResult
from handctl.control.runner import run_grasp
from handctl.plots import trace_figure
from handctl.profile import HandProfile, load_profile
from tests.fakes import FakeHand


@pytest.fixture(scope="module")
def h2() -> HandProfile:
    return load_profile("H2")


@pytest.fixture(scope="module")
def faulty(h2: HandProfile) -> GraspResult:
    """H2, event-based: M touches the object, I finds nothing (closes to its limit and
    reopens), R and P are left out of the plan (inactive)."""
    plan = GraspPlan.from_targets(h2, {"T1": 130.0, "I": 45.0, "M": 50.0})
    hand = FakeHand(h2, contact_deg={"M": 55.0})
    hand.open()
    result = run_grasp(
        hand, make_controller("event", h2, plan), plan, object_name="C22", height_in=2.5
    )
    assert result.motors["I"].stopped_by == "limit"
    return result


def test_one_legend_names_every_line_and_event_drawn(faulty: GraspResult, h2: HandProfile) -> None:
    fig = trace_figure(faulty, h2)
    (legend,) = fig.legends
    names = {t.get_text() for t in legend.get_texts()}
    assert {"commanded angle", "target angle", "sensed torque", "torque threshold"} <= names
    assert {"start", "joint limit (faulty)", "reopened", "threshold reached"} <= names
    assert "stage 2 (torque) begins" in names and "string released" in names
    # an event that did not happen gets no entry
    kinds = {e.kind for e in faulty.events}
    assert "stall" not in kinds and "stall release" not in names
    assert ("object dropped" in names) == ("drop" in kinds)


def test_the_panels_say_how_each_motor_ended_and_keep_their_legend_off_the_data(
    faulty: GraspResult, h2: HandProfile
) -> None:
    fig = trace_figure(faulty, h2, torque_unit="lbin")
    fig.canvas.draw()
    titles = [ax.get_title() for ax in fig.axes]
    assert "I: stopped by limit, faulty activation" in titles and "M: stopped by torque" in titles
    assert "R: inactive" in titles and "P: inactive" in titles
    assert "H2 event grasp of C22 at H = 2.5 in" in fig.get_suptitle()
    inside = [ax for ax in fig.axes if ax.get_legend() is not None]
    assert len(inside) == 1  # the thumb panel's motor names, beside it
    (thumbs,) = inside
    legend = thumbs.get_legend()
    assert legend is not None
    assert legend.get_window_extent().x0 >= thumbs.get_window_extent().x1
    labels = {t.get_text() for t in legend.get_texts()}
    assert labels == {"T1", "T2 (inactive)", "T3 (inactive)", "T4 (inactive)"}
    assert any(ax.get_ylabel() == "torque (lb-in)" for ax in fig.axes)
    # a motor that never moved gets its travel as the axis, not a hair's width around 0
    r_angle = next(ax for ax in fig.axes if ax.get_title() == "R: inactive")
    lo, hi = r_angle.get_ylim()
    assert hi - lo >= h2.motor("R").max_deg - h2.motor("R").min_deg


def test_report_figures_name_hand_and_plan_and_keep_legends_off_the_bars(monkeypatch) -> None:
    """batch report's success and angle-error figures: the legend is the figure's (beside or
    under the panels), not an axes' on the bars; the title names hand and plan; every bar
    carries its value, so an all-zero controller still shows."""
    from handctl.experiments import report

    figures: list = []
    monkeypatch.setattr(report, "_save", lambda fig, path: figures.append(fig))
    rows = [
        {"controller": c, "predictor": p, "height_in": 2.5, "success": ok, "undergrasps": u}
        for c, p, ok, u in [
            ("open-loop", "short", False, 3),
            ("event", "short", True, 0),
            ("open-loop", "oracle", True, 0),
            ("event", "oracle", True, 0),
        ]
    ]
    report.plot_success(rows, Path("unused.png"), subject="H2, plan small")
    errors = {
        p: {m: {"over_mean_deg": 1.0, "under_mean_deg": 20.0 * (p == "short")} for m in "IM"}
        for p in ("short", "wide")
    }
    report.plot_angle_errors(errors, ["I", "M"], Path("unused.png"), subject="H2, plan small")
    success, angles = figures
    for fig in (success, angles):
        assert "H2, plan small" in fig.get_suptitle()
        assert len(fig.legends) == 1
        assert all(ax.get_legend() is None for ax in fig.axes)
    labels = [t.get_text() for t in success.axes[1].texts]
    assert labels.count("0") == 1 and "3" in labels  # event's zero undergrasps are labelled
    # one scale for every predictor's panel
    assert len({ax.get_ylim() for ax in angles.axes if ax.get_visible()}) == 1


def test_report_of_a_hand_given_as_a_profile_file_keeps_its_motors_and_sensors(
    tmp_path: Path, monkeypatch
) -> None:
    """A plan whose hand is a profile file: the results name the hand, which is no built-in,
    and the report took every motor as sensed (H1's unsensed thumb drawn solid, as a finger
    with a current sensor) in sorted order (T after P, in the tables and angle bars)."""
    from handctl.experiments import report
    from tests.cli import run

    (tmp_path / "lab.toml").write_text('extends = "H1"\nname = "lab-h1"\n')
    (tmp_path / "plan.toml").write_text(
        '[plan]\nname = "lab"\nhand = "lab.toml"\nheights_in = [2.5]\n'
        'controllers = ["open-loop", "event"]\nhold_s = 0.5\nsnapshots = false\n'
        '[[predictor]]\nname = "short"\nangles = { T = 50, I = 20, M = 25 }\n'
        '[[predictor]]\nname = "oracle"\nmodel = "oracle"\n[[object]]\nid = "C22"\n'
    )
    out = tmp_path / "lab.sqlite"
    proc = run("batch", "run", "plan.toml", "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    figures: dict[str, object] = {}
    monkeypatch.setattr(report, "_save", lambda fig, path: figures.__setitem__(path.name, fig))
    report.build_report(out, tmp_path / "report")
    h1 = ["T", "I", "M", "R", "P"]
    md = (tmp_path / "report" / "report.md").read_text()
    assert "| predictor | " + " | ".join(h1) + " | mean AD |" in md
    angles = figures["angle_errors.png"]
    ticks = [t.get_text() for t in angles.axes[0].get_xticklabels()]  # type: ignore[attr-defined]
    assert ticks == h1
    trace = figures["trace_1.png"]
    styles = {
        line.get_label(): line.get_linestyle()
        for line in trace.axes[0].get_lines()  # type: ignore[attr-defined]
        if not line.get_label().startswith("_")  # the event lines and markers
    }
    assert styles == {"T": "--", "I": "-", "M": "-", "R": "-", "P": "-"}
    # one torque row per sensed finger, the thumb none
    torque_lines = [
        {line.get_label() for line in ax.get_lines() if not line.get_label().startswith("_")}
        for ax in trace.axes[2::2]  # type: ignore[attr-defined]
    ]
    assert torque_lines == [{"I"}, {"M"}, {"R"}, {"P"}]


@pytest.mark.parametrize("sensed", [0, 1])
def test_a_trace_of_a_hand_with_few_sensed_motors_keeps_title_and_legend_in_the_figure(
    tmp_path: Path, sensed: int
) -> None:
    """The figure was 3.4 in wide per sensed motor: a gripper with one sensed finger or
    none got a figure narrower than its own title and legend, both cut off at the edges."""
    from handctl.profile import builtin_profiles

    # H1 with its current sensors taken off all fingers but the first `sensed` (extends
    # cannot remove a key, so the text is edited); the operator closes the others to a torque.
    head, *motors = builtin_profiles()["H1"].read_text().split("[[motor]]")
    edited = []
    for block in motors:
        if not (sensed == 1 and 'name = "I"' in block):
            block = block.replace('sensor = "acs712"', "teach_torque_lbin = 1.0")
            block = "\n".join(ln for ln in block.split("\n") if "threshold_lbin" not in ln)
        edited.append(block)
    text = "[[motor]]".join([head, *edited]).replace('name = "H1"', 'name = "few-sensors"', 1)
    (tmp_path / "few.toml").write_text(text)
    profile = load_profile(tmp_path / "few.toml")
    assert sum(m.sensor is not None for m in profile.motors) == sensed
    plan = GraspPlan.from_targets(profile, {"T": 40.0, "I": 45.0, "M": 50.0})
    hand = FakeHand(profile, contact_deg={"I": 40.0, "M": 55.0})
    hand.open()
    result = run_grasp(
        hand, make_controller("event", profile, plan), plan, object_name="C22", height_in=2.5
    )
    fig = trace_figure(result, profile)
    fig.canvas.draw()
    box = fig.bbox
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    title = next(t for t in fig.texts if t.get_text() == fig.get_suptitle())
    for artist in (title, *fig.legends):
        extent = artist.get_window_extent(renderer)
        assert box.x0 - 1 <= extent.x0 and extent.x1 <= box.x1 + 1, (artist, extent, box)


def _marker_points(ax, shape: str) -> list[tuple[float, float]]:  # type: ignore[no-untyped-def]
    """The (x, y) of every single-point line drawn with marker ``shape`` on ``ax``."""
    return [
        (float(line.get_xdata()[0]), float(line.get_ydata()[0]))
        for line in ax.get_lines()
        if line.get_marker() == shape and len(line.get_xdata()) == 1
    ]


def _hlines(ax) -> list[float]:  # type: ignore[no-untyped-def]
    """The y of every horizontal dashed (or dash-dotted: a mass-scaled threshold) line across
    ``ax`` (axhline: two x in axes units)."""
    return [
        float(line.get_ydata()[0])
        for line in ax.get_lines()
        if line.get_linestyle() in ("--", "-.") and list(line.get_xdata()) == [0, 1]
    ]


def test_the_grasp_trace_marks_a_regrip_and_draws_each_threshold_at_its_value(
    faulty: GraspResult, h2: HandProfile
) -> None:
    """``grasp --trace``: a finger that lost its grip and closed again got no marker, so its
    second climb to the threshold read as noise; the threshold is the profile's, in lb-in."""
    import dataclasses

    from handctl.control.plan import Event
    from handctl.units import LBIN_NM

    regrip = dataclasses.replace(faulty, events=[*faulty.events, Event(9.5, "M", "regrip")])
    fig = trace_figure(regrip, h2, torque_unit="lbin")
    (legend,) = fig.legends
    assert "grip lost: closes again" in {t.get_text() for t in legend.get_texts()}
    # the sensed motors' torque panels, in the profile's order (one column each)
    sensed = [m.name for m in h2.motors if m.sensor is not None]
    panels = [ax for ax in fig.axes if ax.get_ylabel() == "torque (lb-in)"]
    torque_axes = dict(zip(sensed, panels, strict=True))
    assert [x for x, _ in _marker_points(torque_axes["M"], "P")] == [9.5]
    assert _marker_points(torque_axes["I"], "P") == []
    for name, ax in torque_axes.items():
        assert ax.get_title() == "" and fig.axes[fig.axes.index(ax) - 1].get_title().startswith(
            name
        )
        threshold = h2.motor(name).threshold_nm
        assert threshold is not None
        assert _hlines(ax) == [pytest.approx(threshold / LBIN_NM)]
    # one torque scale for every finger, so thresholds and loads compare by height
    assert len({ax.get_ylim() for ax in panels}) == 1


def _trial(controller: str, events: list[dict], torque: dict[str, list[float]]) -> dict:
    """A stored trial as ``ResultStore.rows(with_blobs=True)`` gives it (the fields the
    report's traces read), 10 samples at 10 Hz."""
    t = [i / 10 for i in range(10)]
    return {
        "controller": controller, "object": "C22", "height_in": 2.5, "predictor": "short",
        "condition": "nominal", "success": controller == "event",
        "dropped": controller != "event", "undergrasp_motors": [],
        "trace": {"t": t, "command_deg": {"T": [40.0] * 10, **{m: [10.0 * i for i in range(10)]
                                                              for m in torque}},
                  "torque_nm": {"T": [None] * 10, **torque}},
        "result": {"events": events, "motors": {
            m: {"active": True, "stopped_by": "torque", "contact": True} for m in torque}},
    }  # fmt: skip


def test_report_traces_draw_each_fingers_threshold_and_the_events_that_stopped_it(
    monkeypatch,
) -> None:
    """``batch report``'s traces had no threshold and no events: a reader could not see why
    a finger stopped. Each sensed finger has its own torque row with its threshold at the
    value given, its threshold and regrip events marked where they happened, and the stage,
    release and drop times as lines across every panel."""
    from handctl.experiments import report

    figures: list = []
    monkeypatch.setattr(report, "_save", lambda fig, path: figures.append(fig))
    ramp = [0.02 * i for i in range(10)]
    ol = _trial("open-loop", [{"t": 0.5, "motor": "*", "kind": "release"},
                              {"t": 0.7, "motor": "*", "kind": "drop"}],
                {"I": ramp, "M": ramp})  # fmt: skip
    ev = _trial("event", [{"t": 0.3, "motor": "*", "kind": "stage"},
                          {"t": 0.6, "motor": "I", "kind": "threshold"},
                          {"t": 0.75, "motor": "I", "kind": "regrip"},
                          {"t": 0.8, "motor": "M", "kind": "limit"},
                          {"t": 0.9, "motor": "*", "kind": "release"}],
                {"I": ramp, "M": ramp})  # fmt: skip
    thresholds = {"I": 0.11, "M": 0.07}
    report.plot_traces((ol, ev), Path("unused.png"), ["I", "M"], thresholds=thresholds)
    (fig,) = figures
    top_ol, top_ev, i_ol, i_ev, m_ol, m_ev = fig.axes[:6]
    for ax, name in ((i_ol, "I"), (i_ev, "I"), (m_ol, "M"), (m_ev, "M")):
        assert _hlines(ax) == [pytest.approx(thresholds[name])]
    # the threshold X at the sample of its time (t = 0.6 -> 0.12 N*m), on I's row only
    assert _marker_points(i_ev, "X") == [(0.6, pytest.approx(0.12))]
    assert _marker_points(i_ev, "P") == [(0.75, pytest.approx(0.14))]
    assert _marker_points(m_ev, "X") == [] and _marker_points(i_ol, "X") == []
    assert _marker_points(top_ev, "s") == [(0.8, pytest.approx(80.0))]  # M's joint limit

    def vlines(ax) -> list[float]:  # type: ignore[no-untyped-def]
        return sorted(
            float(line.get_xdata()[0]) for line in ax.get_lines() if line.get_linestyle() == ":"
        )

    for ax in (top_ol, i_ol, m_ol):
        assert vlines(ax) == [0.5, 0.7]
    for ax in (top_ev, i_ev, m_ev):
        assert vlines(ax) == [0.3, 0.9]
    # legends off the panels: none inside an axes
    assert all(ax.get_legend() is None for ax in fig.axes)
    names = {t.get_text() for legend in fig.legends for t in legend.get_texts()}
    assert {"torque threshold (profile)", "threshold reached", "grip lost: closes again"} <= names
    assert {"stage 2 (torque) begins", "string released", "object dropped"} <= names
    # without thresholds (a hand given as a profile file) no line is drawn
    figures.clear()
    report.plot_traces((ol, ev), Path("unused.png"), ["I", "M"])
    assert all(_hlines(ax) == [] for ax in figures[0].axes)


def test_snapshot_tiles_say_they_are_not_to_one_scale_and_give_each_objects_real_size(
    monkeypatch,
) -> None:
    """Snapshots stored before batch trials used the fixed camera were zoomed to fit their
    hand and object, so a 2.25 in sphere filled its tile as a 6.5 in cup did, and the grid
    read as objects of one size. Their PNGs carry no scale, so none can be restored: each
    tile names the object's real size (from the stored settings) against the hand's D_h, and
    says it was framed on its own."""
    import io

    import matplotlib.image as mpimg
    import numpy as np

    from handctl.experiments import report

    figures: list = []
    monkeypatch.setattr(report, "_save", lambda fig, path: figures.append(fig))
    png = io.BytesIO()
    mpimg.imsave(png, np.zeros((4, 4, 3), dtype=np.uint8), format="png")

    def trial(key: str, obj: str, controller: str) -> dict:
        return {"key": key, "controller": controller, "object": obj, "height_in": 2.5,
                "predictor": "short", "condition": "nominal", "repeat": 0,
                "success": True, "snapshot": png.getvalue()}  # fmt: skip

    pairs = [
        (trial("s-ol", "S1", "open-loop"), trial("s-ev", "S1", "event")),
        (trial("c-ol", "C13", "open-loop"), trial("c-ev", "C13", "event")),
    ]
    sphere = {"object": {"shape": "sphere", "diameter_m": 2.25 * 0.0254, "length_m": 0.05715}}
    cup = {"object": {"shape": "cylinder", "diameter_m": 3.5 * 0.0254, "length_m": 6.5 * 0.0254}}
    settings = {"s-ol": sphere, "s-ev": sphere, "c-ol": cup, "c-ev": None}
    assert report.plot_snapshots(pairs, Path("unused.png"), settings=settings, hand_width_in=3.7)
    (fig,) = figures
    titles = [ax.get_title() for ax in fig.axes]
    assert titles[0].split("\n")[1] == "D_o 2.25 in = 0.61 D_h; framed on its own"
    assert titles[2].split("\n")[1] == "D_o 3.50 in = 0.95 D_h, L_o 6.50 in; framed on its own"
    # a trial stored before results files kept settings: no size is made up
    assert titles[3].split("\n")[1] == "size not stored; framed on its own"
    assert "not to one scale" in fig.get_suptitle()


def test_an_event_mass_trials_trace_draws_the_thresholds_it_stopped_at(monkeypatch) -> None:
    """The report drew the profile's thresholds beside an event-mass trial, which stops its
    fingers at thresholds scaled with the object's mass: at 0.4 kg (5 x the 80 g default)
    the line is the scaled value, capped at 80 % of the cut-off, on the event-mass side only."""
    from handctl.control.controllers import MASS_THRESHOLD_CAP
    from handctl.experiments import report
    from handctl.profile import load_profile
    from handctl.units import lbin_to_nm

    h2 = load_profile("H2")
    figures: list = []
    monkeypatch.setattr(report, "_save", lambda fig, path: figures.append(fig))
    ramp = [0.02 * i for i in range(10)]
    ol = _trial("open-loop", [], {"I": ramp, "P": ramp})
    heavy = {**_trial("event-mass", [], {"I": ramp, "P": ramp}), "mass_kg": 0.4}
    base = {m: h2.motor(m).threshold_nm for m in ("I", "P")}
    report.plot_traces((ol, heavy), Path("unused.png"), ["I", "P"], thresholds=base, profile=h2)
    (fig,) = figures
    _, _, i_ol, i_ev, p_ol, p_ev = fig.axes[:6]
    cap = MASS_THRESHOLD_CAP * lbin_to_nm(h2.safety.torque_cutoff_lbin)
    assert _hlines(i_ol) == [pytest.approx(base["I"])]
    assert _hlines(p_ol) == [pytest.approx(base["P"])]
    assert _hlines(i_ev) == [pytest.approx(min(5 * base["I"], cap))]
    assert _hlines(p_ev) == [pytest.approx(min(5 * base["P"], cap))]
    assert _hlines(i_ev) != _hlines(i_ol)


def _snapshot_png(framing: str | None, mm_per_px: float = 1.9) -> bytes:
    """A 320 x 240 stand-in snapshot carrying ``framing`` and ``mm_per_px`` as the simulated
    hand writes them (None: none, as stored before snapshots carried their scale)."""
    import io

    import matplotlib.image as mpimg
    import numpy as np

    from handctl.hardware.sim.snapshot import SnapshotScale, png_text

    png = io.BytesIO()
    meta = None if framing is None else png_text(SnapshotScale(framing, mm_per_px))
    mpimg.imsave(png, np.full((240, 320, 3), 255, dtype=np.uint8), format="png", metadata=meta)
    return png.getvalue()


def _snapshot_pairs(pngs: list[bytes]) -> list:
    def trial(key: str, png: bytes, controller: str) -> dict:
        return {"key": key, "controller": controller, "object": "C22", "height_in": 2.5,
                "predictor": "short", "condition": "nominal", "repeat": 0,
                "success": True, "snapshot": png}  # fmt: skip

    return [
        (trial(f"{i}-ol", a, "open-loop"), trial(f"{i}-ev", b, "event"))
        for i, (a, b) in enumerate(zip(pngs[::2], pngs[1::2], strict=True))
    ]


def _bars(ax) -> list[str]:
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    return [a.txt_label.get_text() for a in ax.artists if isinstance(a, AnchoredSizeBar)]


def test_snapshot_tiles_from_the_fixed_camera_are_at_one_scale_with_one_scale_bar(
    monkeypatch, tmp_path
) -> None:
    """Batch snapshots are taken with the hand's fixed camera: the grid says the tiles are at
    one scale, draws the same millimetre bar (as long as the scale says) on every tile and
    drops "framed on its own"; the report's text gives the scale."""
    from handctl.experiments import report

    figures: list = []
    monkeypatch.setattr(report, "_save", lambda fig, path: figures.append(fig))
    pairs = _snapshot_pairs([_snapshot_png("fixed", 1.9)] * 4)
    assert report.snapshots_scale(pairs) == 1.9
    assert report.plot_snapshots(pairs, tmp_path / "unused.png", hand_width_in=3.7)
    (fig,) = figures
    assert "at one scale" in fig.get_suptitle() and "not to one scale" not in fig.get_suptitle()
    # 320 px at 1.9 mm/px is 608 mm across; a quarter of it rounds down to 100 mm
    assert [_bars(ax) for ax in fig.axes] == [["100 mm"]] * 4
    bar = next(a for a in fig.axes[0].artists if hasattr(a, "size_bar"))
    (rect,) = bar.size_bar.get_children()
    assert rect.get_width() == pytest.approx(100 / 1.9)  # image pixels
    assert all("framed on its own" not in ax.get_title() for ax in fig.axes)


@pytest.mark.parametrize(
    "pngs",
    [
        # one tile stored before snapshots carried a scale
        [
            _snapshot_png("fixed"),
            _snapshot_png(None),
            _snapshot_png("fixed"),
            _snapshot_png("fixed"),
        ],
        # one tile zoomed to its own grasp
        [
            _snapshot_png("fixed"),
            _snapshot_png("auto", 0.7),
            _snapshot_png("fixed"),
            _snapshot_png("fixed"),
        ],
        # two hands' cameras
        [_snapshot_png("fixed", 1.9), _snapshot_png("fixed", 2.4)] * 2,
    ],
)
def test_snapshot_tiles_of_mixed_framing_are_not_called_one_scale(
    monkeypatch, tmp_path, pngs: list[bytes]
) -> None:
    from handctl.experiments import report

    figures: list = []
    monkeypatch.setattr(report, "_save", lambda fig, path: figures.append(fig))
    pairs = _snapshot_pairs(pngs)
    assert report.snapshots_scale(pairs) is None
    assert report.plot_snapshots(pairs, tmp_path / "unused.png")
    (fig,) = figures
    assert "not to one scale" in fig.get_suptitle()
    assert all("framed on its own" in ax.get_title() for ax in fig.axes)
    # a tile whose own scale is known keeps its own bar; one without gets none
    from handctl.hardware.sim.snapshot import read_scale

    for ax, png in zip(fig.axes, pngs, strict=True):
        assert bool(_bars(ax)) == (read_scale(png) is not None)


def test_a_trace_without_a_hold_test_is_not_titled_dropped(h2: HandProfile) -> None:
    """``grasp --hold 0 --trace t.png``: the console says NOT TESTED, the figure's title said
    DROPPED, a test that never ran."""
    plan = GraspPlan.from_targets(h2, {"I": 45.0, "M": 50.0})
    hand = FakeHand(h2, contact_deg={"I": 40.0, "M": 45.0})
    hand.open()
    result = run_grasp(
        hand, make_controller("event", h2, plan), plan, object_name="C22", height_in=2.5,
        hold_s=0.0,
    )  # fmt: skip
    assert result.hold is None and result.error is None
    assert trace_figure(result, h2).get_suptitle().endswith(": NOT TESTED")


def test_report_success_bar_of_no_trials_is_not_labelled_zero(monkeypatch) -> None:
    """A partial run (``batch run --limit``): a predictor with no trial yet under a controller
    got a bar labelled 0, read as 0 % held; it is labelled "-" (no trial), a real 0 % still 0."""
    from handctl.experiments import report

    figures: list = []
    monkeypatch.setattr(report, "_save", lambda fig, path: figures.append(fig))
    rows = [
        {"controller": c, "predictor": p, "height_in": 2.5, "success": ok, "undergrasps": 0}
        for c, p, ok in [("open-loop", "a", False), ("open-loop", "b", True), ("event", "a", True)]
    ]
    report.plot_success(rows, Path("unused.png"))
    (fig,) = figures
    labels = [t.get_text() for t in fig.axes[0].texts]
    # bars by controller (event, then open-loop), each over predictors a, b
    assert labels == ["100", "-", "0", "100"]


def test_an_event_mass_grasp_trace_draws_the_thresholds_it_stopped_at(h2: HandProfile) -> None:
    """``grasp --controller event-mass --mass 0.9kg --trace t.png`` drew the profile's
    thresholds, though the controller scaled them with the mass: its X markers sat far above
    the dashed line, read as a finger stopped late."""
    from handctl.control.controllers import mass_thresholds_nm
    from handctl.plots import controller_thresholds_nm

    scaled = mass_thresholds_nm(h2, 0.9)
    assert controller_thresholds_nm(h2, "event-mass", 0.9) == scaled
    base = {m.name: m.threshold_nm for m in h2.motors if m.threshold_nm is not None}
    assert controller_thresholds_nm(h2, "event", 0.9) == base
    assert scaled["I"] > base["I"]
    plan = GraspPlan.from_targets(h2, {"I": 45.0, "M": 50.0})
    hand = FakeHand(h2, contact_deg={"I": 40.0, "M": 45.0})
    hand.open()
    ctrl = make_controller("event-mass", h2, plan, mass_kg=0.9)
    result = run_grasp(hand, ctrl, plan, object_name="C22", height_in=2.5)
    fig = trace_figure(result, h2, thresholds_nm=scaled)
    sensed = [m.name for m in h2.motors if m.sensor is not None]
    panels = [ax for ax in fig.axes if ax.get_ylabel() == "torque (N*m)"]
    for name, ax in zip(sensed, panels, strict=True):
        assert _hlines(ax) == [pytest.approx(scaled[name])]


def test_a_report_trace_legend_says_an_event_mass_threshold_is_not_the_profiles(
    monkeypatch,
) -> None:
    """Beside an event-mass trial the report draws its mass-scaled thresholds, but the legend
    named the dashed line "torque threshold (profile)" only."""
    from handctl.experiments import report
    from handctl.profile import load_profile

    h2 = load_profile("H2")
    figures: list = []
    monkeypatch.setattr(report, "_save", lambda fig, path: figures.append(fig))
    ramp = [0.02 * i for i in range(10)]
    base = {m: h2.motor(m).threshold_nm for m in ("I", "P")}
    pairs = {
        "event": (_trial("open-loop", [], {"I": ramp}), _trial("event", [], {"I": ramp})),
        "event-mass": (
            _trial("open-loop", [], {"I": ramp}),
            {**_trial("event-mass", [], {"I": ramp}), "mass_kg": 0.4},
        ),
    }
    names = {}
    for ctrl, pair in pairs.items():
        report.plot_traces(pair, Path("unused.png"), ["I"], thresholds=base, profile=h2)
        names[ctrl] = {t.get_text() for t in figures[-1].legends[-1].get_texts()}
    assert "torque threshold (scaled with the mass)" not in names["event"]
    assert "torque threshold (scaled with the mass)" in names["event-mass"]
    assert "torque threshold (profile)" in names["event-mass"]  # the open-loop side's
