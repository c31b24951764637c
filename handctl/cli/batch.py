"""``handctl batch run | report | export``: scripted batch grasps from a plan file.

Thin commands over :mod:`handctl.experiments`; the simulator, torch and matplotlib are
imported inside them, so ``handctl --help`` stays light.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from handctl.cli.common import JsonOpt, signal_status, stopped_how, terminate_as_interrupt
from handctl.cli.output import Output
from handctl.errors import HandctlError

if TYPE_CHECKING:
    from rich.console import Console

app = typer.Typer(
    help="Scripted batch grasps: run a plan's trials in parallel (resumable), report, export.",
    no_args_is_help=True,
)


def _given(text: str, what: str, allowed: str) -> Path:
    """``text`` as a path, refusing an empty one: Path("") is the working directory, so
    ``batch report R --out ''`` wrote report.md and its PNGs there, and an empty RESULTS
    was "results file '.' does not exist"."""
    if not text.strip():
        raise HandctlError(f"{what} {text!r} is empty; give {allowed}")
    return Path(text)


class _Phases:
    """One progress bar per phase of a batch run (teaching, training, trials)."""

    def __init__(self, out: Output) -> None:
        self.out = out
        self.stack = contextlib.ExitStack()
        self.phase: str | None = None
        self.bar: Any = None

    def __call__(self, phase: str, done: int, total: int) -> None:
        if phase != self.phase:
            self.stack.close()
            self.stack = contextlib.ExitStack()
            self.bar = self.stack.enter_context(self.out.progress(phase))
            self.phase = phase
        if self.bar is not None and total:
            self.bar(done / total)

    def close(self) -> None:
        self.stack.close()


@app.command("run")
def run(
    plan_path: Annotated[str, typer.Argument(metavar="PLAN", help="Plan file (.toml).")],
    workers: Annotated[
        int | None,
        typer.Option("--workers", help="Worker processes (default: every CPU this may use)."),
    ] = None,
    out_path: Annotated[
        str | None,
        typer.Option(
            "--out",
            help="Results file (.sqlite); default: the plan's name (made a safe file name) "
            "in the cwd.",
        ),
    ] = None,
    executor: Annotated[
        str, typer.Option("--executor", help="process (this machine) or ray (a Ray cluster).")
    ] = "process",
    address: Annotated[
        str | None,
        typer.Option("--address", help="Ray cluster address (default: start Ray locally)."),
    ] = None,
    limit: Annotated[
        int | None,
        typer.Option("--limit", help="Run at most N new trials now; the next run resumes."),
    ] = None,
    json_out: JsonOpt = False,
) -> None:
    """Run every trial of PLAN not yet in the results file; finished trials are kept, so an
    interrupted run resumes where it stopped."""
    from handctl.experiments.plan import load_plan
    from handctl.experiments.results import ResultStore
    from handctl.experiments.runner import batch_json, default_results_path, run_batch

    out = Output(json_out)
    plan = load_plan(_given(plan_path, "PLAN", "a plan .toml file"))
    if out_path is not None:
        results = _given(out_path, "--out", "a results .sqlite file")
    else:
        results = default_results_path(plan.name)
        if results.stem != plan.name:
            from rich.markup import escape

            out.note(
                escape(f"results file {results} (the plan's name {plan.name!r} made a file name)")
            )
    phases = _Phases(out)
    try:
        # kill (SIGTERM, as a job runner or a shell's `kill %1` stops it) ends the run as
        # Ctrl-C does: the progress bar is closed (rich hid the terminal's cursor for it) and
        # the line that says how to resume is printed, instead of dying mid-bar.
        with terminate_as_interrupt():
            batch = run_batch(
                plan,
                results,
                workers=workers,
                executor=executor,
                address=address,
                limit=limit,
                progress=phases,
            )
    except KeyboardInterrupt as exc:
        phases.close()
        # Every finished trial was committed as it finished; say so, and how to go on.
        how = stopped_how(exc)
        out.warn(f"{how}; finished trials are in {results}; run the same command to resume")
        raise typer.Exit(signal_status(exc)) from None
    finally:
        phases.close()
    for note in batch.notes:
        out.note(note)  # what the run changed from what was asked (one worker per port)
    if batch.not_in_plan:
        from rich.markup import escape

        # A plan edited under its name (a height, predictor or condition renamed or left
        # out) resumed without a word, and `batch report` mixed the old trials with the new.
        out.warn(
            escape(
                f"{len(batch.not_in_plan)} trial(s) stored in {results} are not in the plan "
                f"now (e.g. {batch.not_in_plan[0]!r}): this summary leaves them out, batch "
                "report and export include them; give another --out for an edited plan"
            )
        )
    with ResultStore(results, readonly=True) as store:
        data = batch_json(batch, store.rows())

    def render(console: Console) -> None:
        _render_summary(console, data, limit)

    out.result(data, render)


def _pct(rate: float | None) -> str:
    return "-" if rate is None else f"{100 * rate:.1f} %"


def _render_summary(console: Console, data: dict[str, Any], limit: int | None = None) -> None:
    """The run's summary table; ``limit`` is the run's --limit (None for a report)."""
    from rich.table import Table

    from handctl.experiments.report import counted

    r = data["run"]
    console.print(
        f"[bold]{data['plan']}[/] on {data['hand']}: {r['stored']} of "
        f"{counted(r['trials'], 'trial')} stored ({r['new_trials']} new, {r['resumed']} "
        f"resumed) in {r['seconds']:g} s, {r['workers']} {r['executor']} "
        f"worker{'' if r['workers'] == 1 else 's'} -> {data['results']}"
    )
    for cond, summary in data["by_condition"].items():
        table = Table(title=f"condition {cond}", title_justify="left")
        cols = ("controller", "trials", "success", "firm", "undergrasps (sensed)", "faulty")
        for col in (*cols, "drops"):
            table.add_column(col, justify="left" if col == "controller" else "right")
        for ctrl, s in summary.items():
            table.add_row(
                ctrl,
                str(s["trials"]),
                _pct(s["success_rate"]),
                _pct(s["firm_rate"]),
                f"{s['undergrasps']} ({s['undergrasps_sensed']})",
                str(s["faulty_activations"]),
                str(s["drops"]),
            )
        console.print(table)
    if data["skipped"]:
        console.print(
            f"{counted(len(data['skipped']), 'combination')} skipped (see --json 'skipped')"
        )
    if not r["complete"] and limit == 0:
        # The same command again would prepare again and run nothing.
        console.print(
            "[yellow]prepared, no trial run[/] (--limit 0): run without --limit to run them"
        )
    elif not r["complete"]:
        console.print("[yellow]not complete[/]: run the same command again to resume")


@app.command("report")
def report(
    results_path: Annotated[str, typer.Argument(metavar="RESULTS", help="Results file.")],
    out_dir: Annotated[
        str, typer.Option("--out", help="Directory for report.md and its PNGs (created).")
    ],
    json_out: JsonOpt = False,
) -> None:
    """Write a markdown report with PNG plots (success, undergrasps, angle errors against the
    taught pattern, traces, final-grasp snapshots) from a results file."""
    from handctl.experiments.report import build_report

    out = Output(json_out)
    results = _given(results_path, "RESULTS", "a results .sqlite file")
    target = _given(out_dir, "--out", "a directory for report.md and its PNGs")
    with out.progress("report") as bar:
        written = build_report(results, target, progress=bar)

    def render(console: Console) -> None:
        from handctl.experiments.report import counted

        console.print(
            f"wrote {written['report']} with {counted(len(written['figures']), 'figure')}"
        )

    out.result(written, render)


@app.command("export")
def export(
    results_path: Annotated[str, typer.Argument(metavar="RESULTS", help="Results file.")],
    csv_out: Annotated[
        bool, typer.Option("--csv", help="Export as CSV (the only format).")
    ] = False,
    out_path: Annotated[
        str | None, typer.Option("--out", help="CSV file to write (default: stdout).")
    ] = None,
) -> None:
    """Export every stored trial, one row each, for analysis elsewhere."""
    from handctl.experiments.results import ResultStore
    from handctl.outfiles import check_output_path, write_text_atomic

    if not csv_out:
        raise HandctlError("batch export needs a format: --csv")
    results = _given(results_path, "RESULTS", "a results .sqlite file")
    if out_path is not None:
        _given(out_path, "--out", "a .csv file")
    target = None if out_path is None else check_output_path(out_path, (".csv",), what="--out")
    with ResultStore(results, readonly=True) as store:
        text = store.export_csv()
    if target is None:
        from handctl.cli.output import writing_stdout

        with writing_stdout():
            typer.echo(text, nl=False)
    else:
        write_text_atomic(target, text)
