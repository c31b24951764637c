"""``handctl train | sweep | predict``: the grasp network from the command line.

The data comes from the grasp store (``--db``; see ``handctl dataset``): networks train on
the grasps of objects with role ``train`` and are tested on role ``test`` (the source's
split: C22, S1, S6). torch is imported inside the commands, once their inputs are checked,
so ``handctl --help`` and the other commands stay light.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from handctl.cli.common import (
    DEFAULT_HEIGHT,
    DiameterOpt,
    JsonOpt,
    LengthOpt,
    MeshOpt,
    ObjectOpt,
    ShapeOpt,
    check_seed,
    load_hand,
)
from handctl.cli.output import Output
from handctl.errors import HandctlError
from handctl.learn import MAX_SEED

if TYPE_CHECKING:
    from rich.console import Console

    from handctl.learn.features import GraspArrays
    from handctl.learn.network import SweepResult
    from handctl.profile import HandProfile

MAX_HIDDEN = 256
MAX_ITERATIONS = 1_000_000
MODEL_SUFFIXES = (".pt", ".pth")

DbOpt = Annotated[
    str | None,
    typer.Option(
        "--db",
        help="Grasp store (SQLite). Default: $HANDCTL_DATA_DIR, else $XDG_DATA_HOME/handctl, "
        "else ~/.local/share/handctl; file grasps.sqlite.",
    ),
]
KindOpt = Annotated[
    str, typer.Option("--kind", help="Cy (cylinders), Sp (spheres) or CySp (any object).")
]
OptimizerOpt = Annotated[
    str | None,
    typer.Option(
        "--optimizer",
        help="gd (gradient descent, as the source) or adam.",
        show_default="adam for Cy and CySp, gd for Sp",
    ),
]


def _check_network_seed(value: int) -> int:
    """Typer callback for ``--seed`` of train and sweep: 0..MAX_SEED, checked before the store
    is opened (a larger seed ended in torch's 'Overflow when unpacking long long' traceback
    once training had started)."""
    check_seed(value)
    if value > MAX_SEED:
        raise HandctlError(f"--seed {value} must be an integer within 0..{MAX_SEED} (2**64 - 2)")
    return value


SeedOpt = Annotated[
    int,
    typer.Option("--seed", help="Seed of the initial weights.", callback=_check_network_seed),
]
HandReq = Annotated[
    str, typer.Option("--hand", help="Hand profile: a built-in name (H1, H2) or a .toml path.")
]


# -- parsing -------------------------------------------------------------------------------
_RANGE_RE = re.compile(r"^\s*(\d+)\s*(?:-\s*(\d+)\s*(?::\s*(\d+)\s*)?)?$")


def parse_hidden(text: str) -> list[int]:
    """Hidden sizes: ``13``, ``1-15`` or ``1-15:2`` (inclusive, ascending, 1..MAX_HIDDEN)."""
    values = _parse_range(text, "--hidden", default_step=1, lowest=1, highest=MAX_HIDDEN)
    return values


def parse_iterations(text: str) -> list[int]:
    """Iteration checkpoints: ``5000`` or ``200-5000:200`` (every value a multiple of the step)."""
    match = _RANGE_RE.match(text)
    if match and match.group(2) is not None and match.group(3) is None:
        raise HandctlError(
            f"--iterations {text!r} needs a step: START-STOP:STEP, e.g. 200-5000:200"
        )
    if match and match.group(3) is not None and int(match.group(3)) > 0:
        step = int(match.group(3))
        start, stop = int(match.group(1)), int(match.group(2))
        if start % step or stop % step:
            raise HandctlError(
                f"--iterations {text!r}: START and STOP must be multiples of STEP {step} "
                "(they are checkpoints of one run), e.g. 200-5000:200"
            )
    values = _parse_range(text, "--iterations", default_step=1, lowest=1, highest=MAX_ITERATIONS)
    return values


def _parse_range(
    text: str, what: str, *, default_step: int, lowest: int, highest: int
) -> list[int]:
    match = _RANGE_RE.match(text)
    example = "e.g. 13, 1-15 or 1-15:2" if what == "--hidden" else "e.g. 5000 or 200-5000:200"
    if not match:
        raise HandctlError(f"{what} {text!r} is not N or START-STOP[:STEP] ({example})")
    start = int(match.group(1))
    stop = int(match.group(2)) if match.group(2) is not None else start
    step = int(match.group(3)) if match.group(3) is not None else default_step
    if step < 1:
        raise HandctlError(f"{what} {text!r}: the step must be 1 or more ({example})")
    if start < lowest or stop > highest:
        raise HandctlError(f"{what} {text!r} must lie within {lowest}..{highest} ({example})")
    if stop < start:
        raise HandctlError(f"{what} {text!r} runs backwards; give START-STOP with START <= STOP")
    if (stop - start) % step:
        raise HandctlError(
            f"{what} {text!r}: STOP - START is not a multiple of STEP {step} ({example})"
        )
    return list(range(start, stop + 1, step))


def parse_single(text: str, what: str, highest: int) -> int:
    """One positive whole number (``--hidden`` and ``--iterations`` of ``train``)."""
    try:
        value = int(text.strip())
    except ValueError:
        value = 0
    if not 1 <= value <= highest:
        raise HandctlError(f"{what} {text!r} must be a whole number within 1..{highest}")
    return value


# -- data ----------------------------------------------------------------------------------
@dataclass
class _Data:
    train: GraspArrays
    test: GraspArrays
    db: str
    other_digest: int
    physical: bool = False
    """Every grasp of the hand in the store of a shape this kind takes was taught on a
    physical hand (a known backend that is no simulation): a model of them is tied to the
    profile's hardware digest."""


def _load_data(profile: HandProfile, kind: str, db: str | None, out: Output) -> _Data:
    """The hand's grasps of ``kind`` from the store, split by role."""
    from handctl.learn.features import grasp_arrays
    from handctl.learn.store import GraspStore

    with GraspStore(db, create=False) as store:
        records = store.grasps(hand=profile.name)
        path = str(store.path)
        if not records:
            # "0 grasps, at least 6 are needed; generate more" read as if the store were
            # empty, where it may hold another hand's (a lab profile's) grasps.
            from collections import Counter

            held = Counter(r.hand for r in store.grasps())
            if held:
                hands = ", ".join(f"{h} ({n})" for h, n in sorted(held.items()))
                raise HandctlError(
                    f"{path} holds no grasps of hand {profile.name}, only of {hands}; give "
                    "--hand for one of those (the .toml of a hand of your own), or teach "
                    f"{profile.name}'s with `handctl dataset generate`"
                )
    from handctl.learn.features import accepts, check_kind
    from handctl.learn.records import is_simulated, of_this_profile

    other = sum(1 for r in records if not of_this_profile(profile, r))
    # Only the grasps a network of this kind learns from can tie it to the simulator: a
    # simulated sphere's grasp does not make a cylinder network depend on it.
    physical = all(
        r.backend and not is_simulated(r.backend)
        for r in records
        if accepts(check_kind(kind), r.shape)
    )
    if other:
        out.note(
            f"{other} of {len(records)} {profile.name} grasps in {path} were taught with "
            f"another version of the profile (digest differs); they are used"
        )
    data = grasp_arrays(kind, records, profile)
    unused = [r for r in data.roles if r not in ("train", "test")]
    if unused:
        # Said, not skipped silently: a user's own objects (role custom) are in neither split
        # unless an objects or import CSV gave them role train or test (docs/data.md).
        out.note(
            f"{len(unused)} {kind} grasp(s) in {path} have role {', '.join(sorted(set(unused)))} "
            "and are not used "
            "(networks train on role train and are scored on role test; an objects or "
            "import CSV can give an object its role, docs/data.md)"
        )
    return _Data(data.with_role("train"), data.with_role("test"), path, other, physical)


def _check_out(path: str) -> Path:
    from handctl.outfiles import check_output_path

    return check_output_path(path, MODEL_SUFFIXES, what="--out")


def _round(value: Any, nd: int = 3) -> Any:
    if isinstance(value, float):
        return round(value, nd)
    if isinstance(value, dict):
        return {k: _round(v, nd) for k, v in value.items()}
    if isinstance(value, list):
        return [_round(v, nd) for v in value]
    return value


# -- train ---------------------------------------------------------------------------------
def train(
    hand: HandReq,
    out_path: Annotated[
        str, typer.Option("--out", help="Model file to write (.pt).", show_default=False)
    ],
    kind: KindOpt = "CySp",
    hidden: Annotated[str, typer.Option("--hidden", help="Hidden tanh nodes.")] = "13",
    iterations: Annotated[
        str, typer.Option("--iterations", help="Full-batch training iterations.")
    ] = "5000",
    optimizer: OptimizerOpt = None,
    seed: SeedOpt = 0,
    db: DbOpt = None,
    json_out: JsonOpt = False,
) -> None:
    """Train a grasp network (regression + activation head) on the store's training grasps
    and write it to --out; scored on the test grasps (role test)."""
    from handctl.learn.features import check_kind

    out = Output(json_out)
    profile = load_hand(hand)
    kind = check_kind(kind)
    n_hidden = parse_single(hidden, "--hidden", MAX_HIDDEN)
    n_iter = parse_single(iterations, "--iterations", MAX_ITERATIONS)
    path = _check_out(out_path)
    data = _load_data(profile, kind, db, out)

    from handctl.learn import network

    opt = network.check_optimizer(
        network.default_optimizer(kind) if optimizer is None else optimizer
    )
    network.check_training_set(data.train, what=f"{data.db}: the training set (role train)")
    from handctl.learn.model import model_name

    label = model_name(profile.name, kind, n_hidden, n_iter)
    with out.progress(f"training {label}") as progress:
        model = network.train_model(
            data.train,
            profile,
            hidden=n_hidden,
            iterations=n_iter,
            seed=seed,
            optimizer=opt,
            test=data.test if len(data.test) else None,
            progress=progress,
            # Learnt from a physical hand's grasps alone, the model does not depend on the
            # simulator's settings, as those grasps do not (records.recorded_digest).
            profile_digest=profile.hardware_digest if data.physical else None,
        )
    network.save_model(model, path)
    metrics = model.metrics
    result = {
        "model": model.name,
        "path": str(path),
        "hand": model.hand,
        "profile_digest": model.profile_digest,
        "kind": model.kind,
        "hidden": model.hidden,
        "iterations": model.iterations,
        "optimizer": model.optimizer,
        "learning_rate": model.learning_rate,
        "seed": model.seed,
        "n_train": model.n_train,
        "n_test": len(data.test),
        "training_sha256": model.training_sha256,
        "db": data.db,
        # "test" is null without test grasps, not left out: the keys stay the same.
        "metrics": _round({"train": metrics.get("train"), "test": metrics.get("test")}),
    }

    def render(console: Console) -> None:
        console.print(
            f"wrote [bold]{model.name}[/] to {path}: {model.n_train} training grasps, "
            f"{model.optimizer}, seed {model.seed}"
        )
        _render_metrics(console, metrics)

    out.result(result, render)


def _render_metrics(console: Console, metrics: dict[str, Any]) -> None:
    from rich.table import Table

    table = Table(title_justify="left")
    for col in (
        "set",
        "grasps",
        "MSE deg²",
        "APD %",
        "RPD %",
        "AD °",
        "final AD °",
        "false act. head / margin",
    ):
        table.add_column(col, justify="left" if col == "set" else "right")
    for name in ("train", "test"):
        m = metrics.get(name)
        if not m:
            continue
        head, margin = m["activation_head"], m["activation_margin"]
        table.add_row(
            name,
            str(m["n"]),
            f"{m['mse']:.1f}",
            f"{m['apd']:.1f}",
            f"{m['rpd']:.1f}",
            f"{m['ad_deg']:.2f}",
            f"{m['final_ad_deg']:.2f}",
            f"{head['false_activations']} / {margin['false_activations']} "
            f"of {head['taught_inactive']}",
        )
    console.print(table)


# -- sweep ---------------------------------------------------------------------------------
RANK_KEYS = {"ad": "ad_deg", "mse": "mse", "apd": "apd", "rpd": "rpd"}


def sweep(
    hand: HandReq,
    kind: KindOpt = "CySp",
    hidden: Annotated[
        str, typer.Option("--hidden", help="Hidden sizes: N, START-STOP or START-STOP:STEP.")
    ] = "1-15",
    iterations: Annotated[
        str,
        typer.Option("--iterations", help="Iteration checkpoints: N or START-STOP:STEP."),
    ] = "200-5000:200",
    optimizer: OptimizerOpt = None,
    seed: SeedOpt = 0,
    db: DbOpt = None,
    cv: Annotated[
        bool,
        typer.Option("--cv", help="Also score by leave-one-object-out cross-validation."),
    ] = False,
    by: Annotated[
        str, typer.Option("--by", help="Rank by ad, mse, apd or rpd (cross-validated with --cv).")
    ] = "ad",
    top: Annotated[int, typer.Option("--top", help="Rows of the table.")] = 10,
    plots: Annotated[
        str | None, typer.Option("--plots", help="Directory for the PNG figures.")
    ] = None,
    json_out: JsonOpt = False,
) -> None:
    """Score every hidden size x iteration count in one batched training run (the source's
    architecture sweep), on the test grasps and, with --cv, leaving one object out at a time."""
    from handctl.learn.features import check_kind

    out = Output(json_out)
    profile = load_hand(hand)
    kind = check_kind(kind)
    sizes = parse_hidden(hidden)
    checkpoints = parse_iterations(iterations)
    rank = by.strip().lower()
    if rank not in RANK_KEYS:
        raise HandctlError(f"--by {by!r} is not a metric; allowed: {', '.join(RANK_KEYS)}")
    if cv and rank == "apd":
        raise HandctlError("--by apd is not cross-validated (it blows up near 0 deg); use rpd")
    if top < 1:
        raise HandctlError(f"--top {top} must be 1 or more")
    plot_dir = _check_plot_dir(plots) if plots is not None else None
    data = _load_data(profile, kind, db, out)

    from handctl.learn import network

    opt = network.check_optimizer(
        network.default_optimizer(kind) if optimizer is None else optimizer
    )
    network.check_sweep_data(data.train, data.test, db=data.db)
    network.check_sweep_size(data.train, data.test, hidden=sizes, checkpoints=checkpoints, cv=cv)
    with out.progress(f"sweeping {len(sizes) * len(checkpoints)} architectures") as progress:
        result = network.sweep(
            data.train,
            data.test,
            profile,
            hidden=sizes,
            checkpoints=checkpoints,
            seed=seed,
            optimizer=opt,
            cv=cv,
            progress=progress,
        )
    rows = _architectures(result, cv)
    key = ("cv_" if cv else "test_") + RANK_KEYS[rank]
    rows.sort(key=lambda r: (r[key] is None, r[key] if r[key] is not None else 0.0))
    best = rows[0]
    written: list[str] = []
    if plot_dir is not None:
        from handctl.learn import plots as plots_mod

        plot_dir.mkdir(exist_ok=True)
        stem = f"{profile.name}-{kind}"
        written.append(
            str(
                plots_mod.plot_sweep_metrics(
                    result, plot_dir / f"{stem}-sweep.png", hand=profile.name
                )
            )
        )
        written.append(
            str(
                plots_mod.plot_motor_errors(
                    result,
                    best["hidden"],
                    best["iterations"],
                    plot_dir / f"{best['name']}-motor-errors.png",
                    hand=profile.name,
                )
            )
        )
    data_out = {
        "hand": profile.name,
        "kind": kind,
        "optimizer": opt,
        "seed": seed,
        "db": data.db,
        "n_train": len(data.train),
        "n_test": len(data.test),
        "test_objects": sorted(set(data.test.objects)),
        "cv_folds": len(result.cv_folds),
        "hidden": result.hidden,
        "iterations": result.checkpoints,
        "ranked_by": key,
        "seconds": round(result.seconds, 3),
        "best": best,
        "per_motor_test": _round(_best_motor_errors(result, best)),
        "architectures": rows,
        "plots": written,
    }

    def render(console: Console) -> None:
        from rich.table import Table

        table = Table(
            title=f"{profile.name} {kind} sweep: {len(rows)} architectures in "
            f"{result.seconds:.2f} s ({opt}, {len(data.train)} training grasps, "
            f"test {', '.join(data_out['test_objects'])}); best {min(top, len(rows))} by {key}",
            title_justify="left",
        )
        cols = ["#", "network", "test MSE deg²", "test APD %", "test RPD %", "test AD °"]
        if cv:
            cols += ["CV MSE deg²", "CV AD °"]
        for c in cols:
            table.add_column(c, justify="left" if c == "network" else "right")
        for i, r in enumerate(rows[:top], start=1):
            cells = [
                str(i),
                r["name"],
                _fmt(r["test_mse"], 1),
                _fmt(r["test_apd"], 1),
                _fmt(r["test_rpd"], 2),
                _fmt(r["test_ad_deg"], 2),
            ]
            if cv:
                cells += [_fmt(r["cv_mse"], 1), _fmt(r["cv_ad_deg"], 2)]
            table.add_row(*cells)
        console.print(table)
        for p in written:
            console.print(f"wrote {p}")

    out.result(data_out, render)


def _fmt(value: float | None, nd: int) -> str:
    return "-" if value is None else f"{value:.{nd}f}"


def _num(value: float) -> float | None:
    import math

    return round(float(value), 4) if math.isfinite(value) else None


def _architectures(result: SweepResult, cv: bool) -> list[dict[str, Any]]:
    from handctl.learn.model import model_name

    rows = []
    for a, h in enumerate(result.hidden):
        for c, it in enumerate(result.checkpoints):
            row: dict[str, Any] = {
                "name": model_name(result.hand, result.kind, h, it),
                "kind": result.kind,
                "hidden": h,
                "iterations": it,
                "test_mse": _num(result.test_mse[a, c]),
                "test_apd": _num(result.test_apd[a, c]),
                "test_rpd": _num(result.test_rpd[a, c]),
                "test_ad_deg": _num(result.test_ad[a, c]),
            }
            if cv and result.cv_ad is not None:
                assert result.cv_mse is not None and result.cv_rpd is not None
                row["cv_mse"] = _num(result.cv_mse[a, c])
                row["cv_rpd"] = _num(result.cv_rpd[a, c])
                row["cv_ad_deg"] = _num(result.cv_ad[a, c])
            rows.append(row)
    return rows


def _best_motor_errors(result: SweepResult, best: dict[str, Any]) -> dict[str, Any]:
    from handctl.learn.metrics import per_motor_error

    a = result.hidden.index(best["hidden"])
    c = result.checkpoints.index(best["iterations"])
    return per_motor_error(result.test_pred[c, a], result.test.y, result.motors)


def _check_plot_dir(text: str) -> Path:
    """The --plots directory, checked but not made: it is made when the figures are written
    (made here, before the store was read, a sweep refused for its data or stopped with
    Ctrl-C left an empty directory behind)."""
    import os

    if not text.strip():
        # Path('') is '.': an unset shell variable put the figures in the working directory.
        raise HandctlError(f"--plots {text!r} is empty; give a directory for the PNG figures")
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise HandctlError(f"--plots {text!r} is a file; give a directory")
    if not path.exists():
        from handctl.outfiles import check_parent_dir

        check_parent_dir(text, what="--plots")  # missing, or a file ("m.pt/figures")
        if not os.access(path.parent, os.W_OK | os.X_OK):
            raise HandctlError(
                f"--plots {text!r} cannot be made: {str(path.parent)!r} is not writable"
            )
    elif not os.access(path, os.W_OK):
        raise HandctlError(f"--plots {text!r} is not writable")
    return path


# -- predict -------------------------------------------------------------------------------
def predict(
    model_path: Annotated[
        str, typer.Option("--model", help="Model file (from `handctl train`).", show_default=False)
    ],
    object_id: ObjectOpt = None,
    shape: ShapeOpt = None,
    diameter: DiameterOpt = None,
    length: LengthOpt = None,
    mesh: MeshOpt = None,
    height: Annotated[
        str | None,
        typer.Option(
            "--height",
            help="Object height H below the index metacarpal: inches, or with a unit (63.5mm). "
            f"[default: {DEFAULT_HEIGHT}, as grasp; not with --csv, whose rows give theirs]",
            show_default=False,
        ),
    ] = None,
    csv_path: Annotated[
        str | None,
        typer.Option(
            "--csv",
            help="Predict many rows: a CSV with height and either object, or shape, diameter "
            "and length.",
        ),
    ] = None,
    hand: Annotated[
        str | None,
        typer.Option(
            "--hand",
            help="Hand profile: a built-in name or a .toml path (default: the model's hand, "
            "if built-in).",
        ),
    ] = None,
    activation: Annotated[
        str,
        typer.Option(
            "--activation",
            help="head (the network's activation output) or margin (plain regression: a "
            "motor 2 deg past open is active).",
        ),
    ] = "head",
    json_out: JsonOpt = False,
) -> None:
    """Predict the stage-1 angle per motor and the active fingers for an object at a height."""
    from handctl.learn.predictor import check_activation

    out = Output(json_out)
    mode = check_activation(activation)
    # --mesh as grasp --model takes it: predict had no way to say what grasp would aim at.
    single = any(v is not None for v in (object_id, shape, diameter, length, mesh))
    if csv_path is not None and (single or height is not None):
        raise HandctlError("give --csv FILE, or one object with --height, not both")
    if csv_path is None and not single:
        raise HandctlError(
            "no object given; use --object ID, --shape with --diameter/--length or --mesh "
            "FILE.obj, and --height (or --csv FILE for many rows)"
        )
    from handctl.objects import ObjectSpec, parse_height, resolve_object

    # Every object is resolved before torch is imported to read the model.
    requests: list[tuple[ObjectSpec, float]] = []
    rows = _read_rows(csv_path) if csv_path is not None else None
    if rows is None:
        spec = resolve_object(object_id, shape=shape, diameter=diameter, length=length, mesh=mesh)
        # Where grasp would aim for the same object: it too defaults to DEFAULT_HEIGHT.
        # None only is the default: --height '' is a bad height, as grasp says.
        requests.append((spec, parse_height(DEFAULT_HEIGHT if height is None else height)))
    else:
        for row_no, row in rows:
            try:
                spec = resolve_object(
                    row.get("object") or None,
                    shape=row.get("shape") or None,
                    diameter=row.get("diameter") or None,
                    length=row.get("length") or None,
                    custom_hint="give shape, diameter and length columns",
                )
                # A row shorter than the header has no height cell at all: row["height"]
                # was a KeyError traceback.
                height_cell = row.get("height", "")
                if not height_cell.strip():
                    raise HandctlError(
                        "no height (the height column is empty or missing in this row)"
                    )
                requests.append((spec, parse_height(height_cell)))
            except HandctlError as exc:
                raise HandctlError(f"{csv_path} row {row_no}: {exc}") from None

    from handctl.learn.network import load_model
    from handctl.learn.predictor import Predictor, describe_outside

    model = load_model(model_path)
    if hand is None:
        from handctl.profile import builtin_profiles

        builtins = builtin_profiles()
        if model.hand not in builtins:
            # The model names its hand, not the file it was loaded from: without --hand a
            # model of a profile file read as "unknown hand 'lab-h2'", with no word of
            # --hand, though the command line had never named a hand.
            raise HandctlError(
                f"model {model.name} ({model_path!r}) was trained for hand {model.hand}, "
                f"which is not a built-in profile ({', '.join(builtins)}): give its profile "
                "file with --hand"
            )
    profile = load_hand(hand or model.hand)
    model.check_profile(profile, source=f"model {model.name} ({model_path!r})")
    predictor = Predictor(model, profile, activation=mode)
    for i, (spec, h_in) in enumerate(requests):
        try:
            predictor.inputs(spec, h_in)  # the hand can take it, the kind is for its shape
        except HandctlError as exc:
            if rows is None:
                raise
            raise HandctlError(f"{csv_path} row {rows[i][0]}: {exc}") from None
    preds = predictor.predict_many(requests)
    outside = [predictor.outside_training(p.inputs) for p in preds]
    extrapolated = [
        f"{spec.id} at {h_in:g} in: {describe_outside(p.inputs, o, model.inputs)}"
        for (spec, h_in), p, o in zip(requests, preds, outside, strict=True)
        if o
    ]
    if extrapolated:
        shown = "; ".join(extrapolated[:3]) + (
            f"; and {len(extrapolated) - 3} more" if len(extrapolated) > 3 else ""
        )
        out.warn(
            f"{len(extrapolated)} of {len(preds)} prediction(s) lie outside the inputs "
            f"{model.name} was trained on, where it extrapolates: {shown}"
        )

    items = [
        {
            "object": spec.id,
            "shape": spec.shape,
            "height_in": round(h_in, 4),
            "inputs": dict(zip(model.inputs, (round(v, 4) for v in p.inputs), strict=True)),
            "outside_training": sorted(o, key=model.inputs.index),
            **p.to_json(),
        }
        for (spec, h_in), p, o in zip(requests, preds, outside, strict=True)
    ]
    result: dict[str, Any]
    if rows is None:
        result = {"model": model.name, "hand": profile.name, "activation": mode, **items[0]}
    else:
        result = {
            "model": model.name,
            "hand": profile.name,
            "activation": mode,
            "predictions": items,
        }

    def render(console: Console) -> None:
        from rich.table import Table

        table = Table(
            title=f"{model.name} ({mode} activation): servo degrees; * = active",
            title_justify="left",
        )
        table.add_column("object", style="bold")
        table.add_column("H in", justify="right")
        for m in model.motors:
            table.add_column(m, justify="right")
        for item in items:
            table.add_row(
                item["object"],
                f"{item['height_in']:g}",
                *(
                    f"{item['motors'][m]:.1f}" + ("*" if m in item["active"] else " ")
                    for m in model.motors
                ),
            )
        console.print(table)

    out.result(result, render)


def _read_rows(path: str) -> list[tuple[int, dict[str, str]]]:
    """Rows of a prediction CSV (header row 1): ``height`` and ``object`` or ``shape``,
    ``diameter``, ``length`` (lengths with units or inches). UTF-8 with or without a
    byte-order mark; ``,``, ``;`` or tabs between columns, with ``;`` or tabs a decimal comma
    in the numbers (as spreadsheets save it, :mod:`handctl.learn.csvtext`)."""
    from handctl.learn import csvtext
    from handctl.outfiles import read_user_text

    if not path.strip():  # Path('') is '.': it said "--csv '' is a directory"
        raise HandctlError(f"--csv {path!r} is empty; give a CSV file of rows to predict")
    text = read_user_text(
        Path(path), file_label=f"--csv {path!r}", dir_label=f"--csv {path!r}", expected="a file"
    )

    def fits(names: list[str]) -> bool:
        return "height" in names and ("object" in names or {"shape", "diameter"} <= set(names))

    delimiter = csvtext.header_delimiter(text, fits)
    table = list(csvtext.reader(text, delimiter))
    fields = [f.strip().lower() for f in table[0]] if table else []
    if not fits(fields):
        raise HandctlError(
            f"--csv {path!r} needs a header with height and object, or height, shape, "
            "diameter (and length)"
        )
    numeric = {"height", "diameter", "length"}
    rows = []
    for row_no, cells in enumerate(table[1:], start=2):
        if not any(c.strip() for c in cells):
            continue  # a blank line, as editors leave at the end; row numbers stay the file's
        if len(cells) > len(fields):
            raise HandctlError(
                f"--csv {path!r} row {row_no}: {len(cells)} cells, the header has "
                f"{len(fields)}{csvtext.extra_cells_hint(delimiter)}"
            )
        clean = {
            name: csvtext.number_text(v, delimiter) if name in numeric else v.strip()
            for name, v in zip(fields, cells, strict=False)
        }
        rows.append((row_no, clean))
    if not rows:
        raise HandctlError(f"--csv {path!r} has no rows")
    return rows
