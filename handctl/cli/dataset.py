"""``handctl dataset``: the store of taught grasps (list, show, export, import, delete) and
teaching the source's data set in simulation (generate).

Only ``generate`` imports the simulator (and only once its inputs are checked); the other
commands read the SQLite store and stay light.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from handctl.cli.common import (
    JsonOpt,
    check_seed,
    load_hand,
    signal_status,
    stopped_how,
    terminate_as_interrupt,
)
from handctl.cli.output import Output
from handctl.errors import HandctlError

if TYPE_CHECKING:
    from rich.console import Console

    from handctl.learn.records import GraspRecord
    from handctl.learn.store import GraspStore

app = typer.Typer(
    help="Taught grasps: list, show, export/import CSV, delete, generate in simulation.",
    no_args_is_help=True,
)

DbOpt = Annotated[
    str | None,
    typer.Option(
        "--db",
        help="Grasp store (SQLite). Default: $HANDCTL_DATA_DIR, else $XDG_DATA_HOME/handctl, "
        "else ~/.local/share/handctl; file grasps.sqlite.",
    ),
]
HandFilter = Annotated[str | None, typer.Option("--hand", help="Only grasps of this hand.")]
ObjectFilter = Annotated[str | None, typer.Option("--object", help="Only grasps of this object.")]


def _db_path(db: str | None) -> Path:
    from handctl.learn.store import default_db_path

    if db is not None and not db.strip():  # as GraspStore says it: Path("") is "."
        raise HandctlError(f"grasp store {db!r} is empty; give a .sqlite file (--db)")
    return default_db_path() if db is None else Path(db)


def _open(db: str | None, *, create: bool = False) -> GraspStore:
    from handctl.learn.store import GraspStore

    return GraspStore(db, create=create)


def _check_filters(hand: str | None, object_id: str | None) -> None:
    """Refuse a blank --hand or --object (an unset shell variable, --hand "$HAND"): it
    matches no grasp, so list, export and delete said 0 as if the store held none."""
    for flag, value, what in (("--hand", hand, "a hand name"), ("--object", object_id, "an id")):
        if value is not None and not value.strip():
            raise HandctlError(f"{flag} {value!r}: give {what}, or leave {flag} out")


def _backend_text(backend: str) -> str:
    """A grasp's backend as the text output shows it: stores from before grasps recorded it
    hold '' (``--json`` prints that as it is)."""
    return backend or "unknown"


@app.command("list")
def list_grasps(
    hand: HandFilter = None,
    object_id: ObjectFilter = None,
    role: Annotated[
        str | None,
        typer.Option(
            "--role",
            help="Only objects of this role: train, test, unknown, irregular or custom.",
        ),
    ] = None,
    db: DbOpt = None,
    json_out: JsonOpt = False,
) -> None:
    """List stored grasps (angles in servo degrees, heights in inches)."""
    from handctl.learn.store import ROLES

    # Roles are a fixed set: a misspelt one would otherwise list nothing, as if none matched.
    if role is not None:
        # Any case, as hand names and object ids are; the store holds roles in lower case.
        if role.strip().lower() not in ROLES:
            raise HandctlError(f"unknown --role {role!r}; allowed: {', '.join(ROLES)}")
        role = role.strip().lower()
    _check_filters(hand, object_id)
    out = Output(json_out)
    path = _db_path(db)
    if not path.exists():
        # Nothing taught yet is an empty list, not an error; and listing creates no file.
        records: list[GraspRecord] = []
        out.note(f"no grasp store at {path} yet")
    else:
        with _open(db) as store:
            records = store.grasps(hand=hand, object_id=object_id, role=role)
    data = {
        "db": str(path),
        "count": len(records),
        "grasps": [r.to_json() for r in records],
    }

    def render(console: Console) -> None:
        from rich.table import Table

        table = Table(title=f"{len(records)} grasps in {path}", title_justify="left")
        columns = ("id", "hand", "object", "role", "H in", "angles°", "active", "taught", "backend")
        for name in columns:
            justify = "right" if name in ("id", "H in") else "left"
            table.add_column(name, justify=justify)  # type: ignore[arg-type]
        for r in records:
            table.add_row(
                str(r.id),
                r.hand,
                r.object_id,
                r.role,
                f"{r.height_in:g}",
                " ".join(f"{m}={a:.0f}" for m, a in r.angles.items()),
                " ".join(r.active),
                r.taught_by,
                _backend_text(r.backend),
            )
        console.print(table)

    out.result(data, render)


@app.command("show")
def show(
    grasp_id: Annotated[int, typer.Argument(help="Grasp id (see `handctl dataset list`).")],
    db: DbOpt = None,
    json_out: JsonOpt = False,
) -> None:
    """Show one grasp: object, height, angle, activity and torque per motor."""
    with _open(db) as store:
        record = store.get(grasp_id)

    def render(console: Console) -> None:
        from rich.table import Table

        from handctl.units import m_to_in

        mass = "profile default" if record.mass_kg is None else f"{record.mass_kg * 1e3:g} g"
        console.print(
            f"[bold]grasp {record.id}[/]: {record.hand} (profile {record.profile_digest[:12]}), "
            f"{record.object_id} ({record.shape}, L {m_to_in(record.length_m):.2f} in, "
            f"D {m_to_in(record.diameter_m):.2f} in, {mass}, role {record.role}) at "
            f"H = {record.height_in:g} in; taught {record.taught_by} on backend "
            f"{_backend_text(record.backend)} at {record.created_at}"
            + (f"; note: {record.note}" if record.note else "")
        )
        table = Table(title_justify="left")
        table.add_column("motor", style="bold")
        table.add_column("angle°", justify="right")
        table.add_column("active")
        table.add_column("torque N*m", justify="right")
        for motor, deg in record.angles.items():
            torque = record.torques_nm.get(motor)
            table.add_row(
                motor,
                f"{deg:.2f}",
                "yes" if motor in record.active else "",
                "-" if torque is None else f"{torque:.4f}",
            )
        console.print(table)

    Output(json_out).result(record.to_json(), render)


@app.command("export")
def export(
    csv_path: Annotated[
        str, typer.Option("--csv", help="CSV file to write, or - for stdout.", show_default=False)
    ],
    hand: HandFilter = None,
    object_id: ObjectFilter = None,
    db: DbOpt = None,
) -> None:
    """Write grasps as CSV: units in the column names (length_in, angle_I_deg, torque_I_nm)."""
    from handctl.outfiles import check_output_path

    out = Output(False)
    _check_filters(hand, object_id)
    if csv_path != "-":  # checked before the store is opened: a typo costs nothing
        check_output_path(csv_path, (".csv",), what="--csv")
    import contextlib

    from handctl.cli.output import writing_stdout

    to_stdout = writing_stdout() if csv_path == "-" else contextlib.nullcontext()
    with _open(db) as store, to_stdout:
        n = store.export_csv(csv_path, hand=hand, object_id=object_id)
    if csv_path != "-":
        out.note(f"exported {n} grasps to {csv_path}")


@app.command("import")
def import_(
    csv_path: Annotated[
        str, typer.Option("--csv", help="CSV file to read (as `dataset export` writes).")
    ],
    db: DbOpt = None,
    json_out: JsonOpt = False,
) -> None:
    """Add the grasps of a CSV; every row is checked first, and one bad row imports nothing."""
    from handctl.learn.store import read_csv

    if not csv_path.strip():  # Path('') is '.': it said "CSV path . is a directory"
        raise HandctlError(f"--csv {csv_path!r} is empty; give a CSV file to import")
    rows = read_csv(csv_path)  # a bad file is reported before the store is created
    out = Output(json_out)
    with _open(db, create=True) as store:
        before = store.count()
        n = store.import_csv(csv_path)
        total = store.count()
        path = store.path
    skipped = len(rows) - n
    if skipped:
        out.note(
            f"skipped {skipped} row(s) of {csv_path} that repeat a grasp already in {path} "
            "or an earlier row (every column but id and created_at equal)"
        )
    data = {"imported": n, "skipped": skipped, "count": total, "db": str(path)}
    out.result(
        data,
        lambda console: console.print(
            f"imported {n} grasps into {path} ({before} before, {total} now)"
        ),
    )


@app.command("delete")
def delete(
    grasp_ids: Annotated[
        list[int] | None, typer.Argument(help="Grasp ids to delete.", show_default=False)
    ] = None,
    hand: HandFilter = None,
    object_id: ObjectFilter = None,
    db: DbOpt = None,
    yes: Annotated[bool, typer.Option("--yes", "-y", help="Do not ask for confirmation.")] = False,
    json_out: JsonOpt = False,
) -> None:
    """Delete grasps by id, or every grasp of --hand (and --object). Never all at once."""
    if grasp_ids and (hand is not None or object_id is not None):
        raise HandctlError("give grasp ids or --hand/--object, not both")
    if not grasp_ids and hand is None and object_id is None:
        raise HandctlError(
            "refusing to delete every grasp: give grasp ids, or --hand H (and --object O)"
        )
    _check_filters(hand, object_id)
    with _open(db) as store:
        if grasp_ids:
            for gid in grasp_ids:
                store.get(gid)  # every id must exist before anything is deleted
            n = len(set(grasp_ids))
            what = f"grasp{'s' if n > 1 else ''} {', '.join(map(str, grasp_ids))}"
        else:
            # The ids counted here are the ones deleted: deleting by the filter again after
            # the question also took grasps another process stored while it waited.
            targets = [r.id for r in store.grasps(hand=hand, object_id=object_id)]
            n = len(targets)
            what = (
                f"{n} grasps"
                + (f" of {hand}" if hand else "")
                + (f" of object {object_id}" if object_id else "")
            )
        deleted = 0
        if n and not yes:
            if not sys.stdin.isatty():
                raise HandctlError(f"would delete {what} from {store.path}; add --yes to confirm")
            if not typer.confirm(f"delete {what} from {store.path}?", err=True):
                raise typer.Exit(1)
        if n:
            deleted = store.delete(
                grasp_ids if grasp_ids else [i for i in targets if i is not None]
            )
        path = store.path
    Output(json_out).result(
        {"deleted": deleted, "db": str(path)},
        lambda console: console.print(f"deleted {deleted} grasps from {path}"),
    )


@app.command("generate")
def generate(
    hand: Annotated[
        str, typer.Option("--hand", help="Hand profile: a built-in name (H1, H2) or a .toml path.")
    ],
    objects: Annotated[
        str,
        typer.Option(
            "--objects",
            help="catalog (the source's 28 training and test objects), a CSV with columns "
            "id,shape,length_in,diameter_in[,mass_kg][,role], or catalog ids such as C22,S1.",
        ),
    ] = "catalog",
    heights: Annotated[
        str,
        typer.Option(
            "--heights",
            help="Heights H, comma-separated: inches (2.5) or with a unit (63.5mm).",
        ),
    ] = "1,1.5,2.5,3.5",
    jitter_deg: Annotated[
        float,
        typer.Option(
            "--jitter-deg",
            help="Operator variation: Gaussian noise (sd, servo degrees) on active motors.",
        ),
    ] = 0.0,
    seed: Annotated[
        int,
        typer.Option("--seed", help="Seed of the simulation and jitter.", callback=check_seed),
    ] = 0,
    workers: Annotated[
        int | None, typer.Option("--workers", help="Processes (default: one per CPU).")
    ] = None,
    db: DbOpt = None,
    json_out: JsonOpt = False,
) -> None:
    """Teach every object at every height with the simulated operator and store the grasps
    that held (in parallel processes; each grasp is committed as it finishes)."""
    from handctl.learn import dataset

    out = Output(json_out)
    profile = load_hand(hand)
    height_list = dataset.parse_heights(heights, profile)
    jitter = dataset.check_jitter(jitter_deg)
    if workers is not None and workers < 1:
        raise HandctlError(f"--workers {workers} must be 1 or more")
    specs = dataset.resolve_objects(objects)
    untaught = profile.untaught_warning()  # left open in every grasp stored
    if untaught is not None:
        out.warn(untaught)
    with _open(db, create=True) as store:
        try:
            # kill (SIGTERM) stops it as Ctrl-C does: the bar closed, the line below printed.
            with terminate_as_interrupt(), _progress(out, profile.name) as progress:
                result = dataset.generate(
                    profile,
                    specs,
                    height_list,
                    store=store,
                    jitter_deg=jitter,
                    seed=seed,
                    workers=workers,
                    progress=progress,
                )
        except KeyboardInterrupt as exc:
            # Each grasp was committed as it finished; the exit status alone said nothing
            # of what was kept or how to go on.
            how = stopped_how(exc)
            out.warn(
                f"{how}; the grasps stored so far are in {store.path}; run the same command "
                "again to teach the rest (a grasp already stored is not stored twice)"
            )
            raise typer.Exit(signal_status(exc)) from None
    data = result.to_json()

    def render(console: Console) -> None:
        console.print(
            f"stored {result.count} of {result.jobs} {profile.name} grasps in {result.db} "
            f"({result.seconds:.1f} s, {result.workers} worker{'' if result.workers == 1 else 's'})"
        )
        if result.skipped:
            from rich.table import Table

            table = Table(title="skipped", title_justify="left")
            table.add_column("object", style="bold")
            table.add_column("H in", justify="right")
            table.add_column("reason")
            for s in result.skipped:
                table.add_row(s.object, f"{s.height_in:g}", s.reason)
            console.print(table)

    out.result(data, render)


class _progress:
    """A rich bar with counts on stderr, fed ``(done, total)``; None in --json mode or when
    stderr is not a terminal (as :meth:`Output.progress`)."""

    def __init__(self, out: Output, hand: str) -> None:
        self.out, self.hand = out, hand
        self.bar = None

    def __enter__(self):
        if self.out.json_mode or not self.out.err.is_terminal:
            return None
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

        self.bar = Progress(
            f"[bold]teaching {self.hand}",
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=self.out.err,
            transient=True,
        )
        self.bar.start()
        task = self.bar.add_task("teach", total=None)

        def update(done: int, total: int) -> None:
            assert self.bar is not None
            self.bar.update(task, completed=done, total=total)

        return update

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.stop()
