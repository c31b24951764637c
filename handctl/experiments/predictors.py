"""Stage-1 targets for batch trials: model files, networks trained first, taught grasps, oracle.

Everything here runs in the parent process before the trials, and is cheap there: a network
prediction costs microseconds. Networks a plan asks to train are trained on a data set that
the simulated operator teaches (:func:`handctl.learn.dataset.generate`, the source's 28
objects at its four heights); the data set and every trained model are cached beside the
results file, keyed by the hand's profile digest and the settings, so a second run of the
plan (or another plan for the same hand) trains nothing.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from handctl.errors import HandctlError
from handctl.experiments.plan import BatchPlan, PredictorSpec
from handctl.objects import ObjectSpec

if TYPE_CHECKING:
    from handctl.learn.predictor import Predictor

Targets = tuple[dict[str, float], tuple[str, ...]]
"""Angles per motor (servo degrees) and the motors expected to touch."""
Progress = Callable[[str, int, int], None]


@dataclass
class Prepared:
    """What the trials need from the predictors."""

    kinds: dict[str, str | None] = field(default_factory=dict)
    networks: dict[str, Predictor] = field(default_factory=dict)
    taught_db: dict[str, Path] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    info: dict[str, dict[str, Any]] = field(default_factory=dict)


def dataset_cache(plan: BatchPlan, cache_dir: Path) -> Path:
    p = plan.profile
    return cache_dir / f"dataset-{p.name}-{p.digest[:12]}-j{plan.jitter_deg:g}-s{plan.seed}.sqlite"


def ensure_dataset(
    plan: BatchPlan, cache_dir: Path, workers: int, progress: Progress | None
) -> Path:
    """The simulated operator's data set for ``plan``'s hand, generated once and cached.

    Runs of plans sharing the cache teach it once: the first takes an ``flock`` on a lock
    file beside it for as long as it teaches, and the others wait for it, then read what it
    made. A finished data set is never replaced: swapping an SQLite file another process has
    open leaves that process's ``-wal``/``-shm`` files beside a database they are not for.
    """
    path = dataset_cache(plan, cache_dir)
    if path.is_file():
        return path
    from handctl.locks import Flock

    # Left in place afterwards (it is empty): a lock file removed while another process
    # waits on it would let a third take a lock on a new one, and both teach.
    lock = Flock(cache_dir / f".{path.name}.lock", create=True)

    def waiting() -> None:
        # No time limit: the kernel drops the lock when its holder ends, however it ends, so
        # the wait lasts as long as a live run teaches (a few minutes); named, so that a user
        # can tell which run it is.
        if progress is not None:
            from handctl.locks import lock_holder

            holder = lock_holder({str(lock.path): None}, kind="FLOCK") or "another run"
            progress(f"waiting for {holder}, which is teaching the data set", 0, 1)

    try:
        cache_dir.mkdir(parents=True, exist_ok=True)
        lock.acquire(on_wait=waiting)
    except OSError as exc:
        raise _cache_error(cache_dir, exc) from None
    with lock:  # held already: released at the end of the block
        if not path.is_file():  # the run that held the lock may have made it meanwhile
            _teach_dataset(plan, path, workers, progress)
    return path


def _teach_dataset(plan: BatchPlan, path: Path, workers: int, progress: Progress | None) -> None:
    """Teach the data set into a temporary store beside ``path``, then give it that name."""
    from handctl.learn.dataset import DEFAULT_HEIGHTS_IN, dataset_objects, generate
    from handctl.learn.store import GraspStore

    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    for leftover in (tmp, Path(f"{tmp}-wal"), Path(f"{tmp}-shm")):
        leftover.unlink(missing_ok=True)
    try:
        with GraspStore(tmp) as store:
            generate(
                plan.profile,
                dataset_objects(),
                DEFAULT_HEIGHTS_IN,
                store=store,
                jitter_deg=plan.jitter_deg,
                seed=plan.seed,
                workers=workers,
                progress=None
                if progress is None
                else (lambda d, t: progress("teaching data set", d, t)),
            )
        # Only a complete data set gets the cache's name (an interrupted one is taught
        # again), and never over one that exists: a link fails where os.replace would swap
        # the file under a reader (a handctl from before the lock file, say).
        try:
            os.link(tmp, path)
        except FileExistsError:
            pass  # made by a run that did not take the lock: keep it, readers may have it
        except OSError:
            # A file system without hard links (some network and FUSE mounts): under the
            # lock, and with no file of that name, a rename replaces nothing.
            if not path.exists():
                os.replace(tmp, path)
    finally:
        for leftover in (tmp, Path(f"{tmp}-wal"), Path(f"{tmp}-shm")):
            leftover.unlink(missing_ok=True)


def _cache_error(cache_dir: Path, exc: OSError) -> HandctlError:
    """One line for a cache directory that cannot be used (a file of that name, no
    permission, a full disk), instead of a traceback and a results file left empty."""
    reason = exc.strerror or str(exc)
    if cache_dir.exists() and not cache_dir.is_dir():
        reason = "it is a file, not a directory"
    return HandctlError(
        f"cache directory {str(cache_dir)!r} cannot be used: {reason}; fix or "
        "remove it, or give an --out in another directory (the cache is made beside it)"
    )


def _train(
    plan: BatchPlan, spec: PredictorSpec, db: Path, cache_dir: Path
) -> tuple[Predictor, dict[str, Any]]:
    from handctl.learn import network
    from handctl.learn.features import dataset_sha256, grasp_arrays
    from handctl.learn.predictor import Predictor
    from handctl.learn.store import GraspStore

    profile = plan.profile
    assert spec.kind and spec.hidden and spec.iterations
    with GraspStore(db, create=False) as store:
        records = store.grasps_of(profile)  # a physical hand's hold its hardware digest
    data = grasp_arrays(spec.kind, records, profile)
    train, test = data.with_role("train"), data.with_role("test")
    network.check_training_set(train, what=f"{db}: the training set for {spec.name}")
    opt = network.check_optimizer(spec.optimizer or network.default_optimizer(spec.kind))
    sha = dataset_sha256(train)
    # The test grasps too: the model file keeps the test AD it was scored with, which a
    # store whose test grasps changed (the training ones unchanged) reported stale.
    test_sha = dataset_sha256(test)[:8] if len(test) else "none"
    model_path = cache_dir / (
        f"model-{profile.name}-{profile.digest[:12]}-{spec.kind}-{spec.hidden}-"
        f"{spec.iterations}-{opt}-s{spec.seed}-{sha[:12]}-t{test_sha}.pt"
    )
    cached = model_path.is_file()
    if cached:
        model = network.load_model(model_path, profile)
    else:
        model = network.train_model(
            train,
            profile,
            hidden=spec.hidden,
            iterations=spec.iterations,
            seed=spec.seed,
            optimizer=opt,
            test=test if len(test) else None,
        )
        try:
            cache_dir.mkdir(parents=True, exist_ok=True)
            network.save_model(model, model_path)
        except OSError as exc:
            raise _cache_error(cache_dir, exc) from None
    test_ad = model.metrics.get("test", {}).get("final_ad_deg") if model.metrics else None
    info = {
        "model": model.name,
        "n_train": model.n_train,
        "cached": cached,
        "test_ad_deg": test_ad,
    }
    return Predictor(model, profile, activation=spec.activation), info  # type: ignore[arg-type]


def prepare(
    plan: BatchPlan, cache_dir: Path, *, workers: int, progress: Progress | None = None
) -> Prepared:
    """Load, or train, every predictor of ``plan``; teach the data set first if needed."""
    from handctl.learn.predictor import Predictor

    out = Prepared()
    dataset: Path | None = None

    def data() -> Path:
        nonlocal dataset
        if dataset is None:
            dataset = ensure_dataset(plan, cache_dir, workers, progress)
        return dataset

    trained = [s for s in plan.predictors if s.source == "train"]
    for i, spec in enumerate(plan.predictors):
        if spec.source == "model":
            assert spec.model_path is not None
            try:
                from handctl.learn.network import load_model
                from handctl.learn.predictor import Predictor

                model = load_model(spec.model_path)
                # The plan's hand, not --hand: the message names the key that chose it.
                model.check_profile(
                    plan.profile,
                    source=f"model {model.name} ({str(spec.model_path)!r})",
                    hand_key="[plan] hand",
                )
                predictor = Predictor(
                    model,
                    plan.profile,
                    activation=spec.activation,  # type: ignore[arg-type]
                )
            except HandctlError as exc:
                # Name the plan's key: the model's own message is worded for the CLI.
                raise HandctlError(
                    f"plan {plan.path}: key predictor[{i + 1}].model: {exc}"
                ) from None
            out.networks[spec.name] = predictor
            out.kinds[spec.name] = predictor.kind
            out.info[spec.name] = {"model": predictor.name, "file": str(spec.model_path)}
        elif spec.source == "train":
            db = spec.db or data()
            if progress is not None:
                progress("training networks", trained.index(spec), len(trained))
            predictor, info = _train(plan, spec, db, cache_dir)
            out.networks[spec.name] = predictor
            out.kinds[spec.name] = predictor.kind
            out.info[spec.name] = info
        elif spec.source == "taught":
            out.taught_db[spec.name] = spec.db or data()
            out.kinds[spec.name] = None
            out.info[spec.name] = {"db": str(out.taught_db[spec.name])}
        elif spec.source == "angles":
            out.kinds[spec.name] = None
            out.info[spec.name] = {"source": "scripted angles", "angles": spec.angles}
        else:
            out.kinds[spec.name] = None
            out.info[spec.name] = {"source": "simulated operator"}
    if trained and progress is not None:
        progress("training networks", len(trained), len(trained))
    return out


def targets_for(
    prepared: Prepared,
    plan: BatchPlan,
    spec: PredictorSpec,
    obj: ObjectSpec,
    height_in: float,
    taught: dict[tuple[str, float], dict[str, Any]],
) -> Targets:
    """Stage-1 targets of ``spec`` for ``obj`` at ``height_in`` (inches)."""
    profile = plan.profile
    if spec.source in ("model", "train"):
        from handctl.learn.features import input_row

        predictor = prepared.networks[spec.name]
        # By sizes, not by the kind's shape check: the source typed an apple's bounding sizes
        # into its cylinder and sphere networks alike (see trials.applies).
        x = input_row(predictor.kind, obj.length_m, obj.diameter_m, height_in, profile)
        p = predictor.predict_inputs(x)
        return dict(p.angles), tuple(p.active)
    if spec.source == "taught":
        from handctl.learn.taught import nearest_taught

        rec = nearest_taught(profile, obj, height_in, db=prepared.taught_db[spec.name])
        angles = {
            m: float(rec.angles.get(m, profile.motor(m).rest_deg)) for m in profile.motor_names
        }
        return angles, tuple(rec.active)
    if spec.source == "angles":
        from handctl.control.plan import GraspPlan

        assert spec.angles is not None
        plan_ = GraspPlan.from_targets(profile, spec.angles, source=spec.name)
        return dict(plan_.targets), tuple(sorted(plan_.active, key=profile.motor_names.index))
    got = taught.get((obj.id, float(height_in)))
    if got is None:
        raise HandctlError(f"no taught pattern for {obj.id} at {height_in:g} in (oracle)")
    return dict(got["pattern"]), tuple(got["active"])
