"""Run a batch plan: trials in parallel worker processes (or on Ray), stored as they finish.

The work per trial is :func:`run_trial`, a plain function of a picklable :class:`TrialJob`,
so a process pool and a Ray cluster run exactly the same code and, with every trial on a
freshly opened simulated hand seeded from its key, give the same results. The parent keeps
at most one trial in flight per worker: an interrupted run (Ctrl-C) then stops after the
trials already running instead of after a long queue, and every finished trial has been
committed to the results file by then.

Phases of :func:`run_batch`: the predictors (teach the training data set and train networks,
cached), the simulated operator's taught pattern for every object x height of the plan (the
``oracle``'s targets and the report's reference), then the trials still missing from the
results file.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import re
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from handctl.errors import HandctlError
from handctl.experiments.plan import BatchPlan
from handctl.experiments.results import ResultStore
from handctl.experiments.trials import Skip, Trial, expand, object_class
from handctl.objects import ObjectSpec
from handctl.outfiles import check_parent_dir
from handctl.profile import HandProfile

EXECUTORS = ("process", "ray")
RESULTS_SUFFIXES = (".sqlite", ".sqlite3", ".db")
"""What a results file (``batch run --out``) may end in, any case."""
TRACE_EVERY = 5
"""Keep every 5th control tick of a trial's trace (10 Hz at the 50 Hz servo frame): enough
for the report's torque and angle plots, a fifth of the size."""
SNAPSHOT_SIZE = (320, 240)
PREDICTOR_SOURCES_KEY = "predictor_sources"
"""The results file's meta key: JSON, per predictor name its source (``oracle``, ``train``,
``model``, ``taught``, ``angles``), over every run into the file."""

Progress = Callable[[str, int, int], None]
"""Called with (phase, done, total)."""


# -- work done in a worker -------------------------------------------------------------------
@dataclass(frozen=True)
class TrialJob:
    """Everything a worker needs for one trial (picklable)."""

    profile: HandProfile
    backend: str
    trial: Trial
    hold_s: float
    shake: bool
    snapshot: bool
    backend_options: dict[str, Any] = field(default_factory=dict)
    """The plan's ``[backend]`` table (empty for the simulated hand)."""


class BatchStop(HandctlError):
    """A problem no trial of the batch can get past (the hand cannot place objects, the port
    does not answer): the batch stops with one line instead of storing a failure per trial."""


@dataclass(frozen=True)
class TeachJob:
    profile: HandProfile
    object: ObjectSpec
    height_in: float
    seed: int


def run_teach(job: TeachJob) -> dict[str, Any]:
    """The simulated operator's pattern for one object x height (in a worker)."""
    from handctl import session

    try:
        taught = session.auto_teach(
            job.profile,
            job.object,
            job.height_in,
            seed=job.seed,
            mass_kg=job.object.mass_kg,
            friction=job.object.friction,
        )
    except HandctlError as exc:
        return {"error": str(exc)}
    return {"pattern": taught.pattern, "active": list(taught.active), "held": bool(taught.held)}


def _trace(result: Any) -> dict[str, Any]:
    tr = result.trace
    idx = range(0, len(tr.t), TRACE_EVERY)

    def pick(series: dict[str, list[Any]]) -> dict[str, list[Any]]:
        return {
            n: [None if v[i] is None else round(float(v[i]), 4) for i in idx]
            for n, v in series.items()
        }

    return {
        "t": [round(tr.t[i], 3) for i in idx],
        "command_deg": pick(tr.command_deg),
        "torque_nm": pick(tr.torque_nm),
    }


def trial_settings(job: TrialJob) -> dict[str, Any]:
    """What a trial's outcome depends on besides its key, as stored with it: seed, stage-1
    targets (servo degrees, rounded as stored), active motors, object (sizes in metres, mass
    in kg, friction), condition, hold time (s), shake and backend settings. A resumed run
    compares these with the stored ones, so a plan edited under the same name (other angles,
    seed, hold, mass) is not reported with trials that ran under its old settings.

    The port is left out: the same hand may come up on another device path; so is the
    calibration file's resolved path (the plan's folder may move), its name as written stays.
    """
    trial = job.trial
    obj = trial.object
    return {
        "seed": trial.seed,
        "targets": {k: round(v, 3) for k, v in (trial.targets or {}).items()},
        "active": sorted(trial.active or ()),
        "object": _object_settings(obj),
        "condition": trial.condition.model_dump(exclude={"name"}),
        "hold_s": job.hold_s,
        "shake": job.shake,
        "backend": job.backend,
        "backend_options": {
            k: v for k, v in job.backend_options.items() if k not in ("port", "calibration_path")
        },
    }


def _object_settings(obj: ObjectSpec) -> dict[str, Any]:
    """An object as trial and teaching settings store it: sizes (m), mass (kg), friction,
    the mesh file's name."""
    return {
        "shape": obj.shape,
        "diameter_m": round(obj.diameter_m, 9),
        "length_m": round(obj.length_m, 9),
        "mass_kg": obj.mass_kg,
        "friction": obj.friction,
        "mesh": None if obj.mesh_path is None else Path(obj.mesh_path).name,
    }


def teach_settings(job: TeachJob) -> dict[str, Any]:
    """What the simulated operator's pattern for one object x height depends on besides the
    hand (the results file's profile digest): the object and the seed (:func:`run_teach`)."""
    return {"object": _object_settings(job.object), "seed": job.seed}


def check_taught_settings(store: ResultStore, jobs: Iterable[TeachJob]) -> None:
    """Refuse, in one line, a results file whose taught pattern for an object x height of
    the plan was taught with other settings than the plan now gives (the plan was edited
    but kept its name): the oracle's targets and the report's reference would be the old
    object's."""
    stored = store.taught_settings()
    for job in jobs:
        old = stored.get((job.object.id, float(job.height_in)))
        if old is None:
            continue  # not taught yet, or taught before results files kept its settings
        new = json.loads(json.dumps(teach_settings(job), sort_keys=True))
        if old != new:
            raise HandctlError(
                f"results file {str(store.path)!r} holds the pattern taught for "
                f"{job.object.id} at {job.height_in:g} in with other settings "
                f"({_changed(old, new)}): the plan changed since; give another --out for the "
                "changed plan"
            )


def _changed(old: dict[str, Any], new: dict[str, Any]) -> str:
    """The first setting that differs, as 'name OLD -> NEW' (values shortened)."""
    for name in sorted(set(old) | set(new)):
        a, b = old.get(name), new.get(name)
        if a != b:
            if isinstance(a, dict) and isinstance(b, dict):
                inner = _changed(a, b)
                return f"{name}.{inner}"
            return f"{name} {_short(a)} -> {_short(b)}"
    return "(nothing)"


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def check_stored_settings(store: ResultStore, jobs: Iterable[TrialJob]) -> None:
    """Refuse, in one line, a results file whose stored trials ran with other settings than
    the plan now gives the same trial keys (the plan was edited but kept its name)."""
    stored = store.settings()
    for job in jobs:
        old = stored.get(job.trial.key)
        if old is None:
            continue  # not stored yet, or stored before results files kept settings
        new = json.loads(json.dumps(trial_settings(job), sort_keys=True))
        if old != new:
            raise HandctlError(
                f"results file {str(store.path)!r} holds trial {job.trial.key!r} run with "
                f"other settings ({_changed(old, new)}): the plan changed since; give another "
                "--out for the changed plan"
            )


def run_trial(job: TrialJob) -> dict[str, Any]:
    """One trial on a freshly opened backend: place the object (with the trial's condition),
    run the controller on the predictor's targets, hold-test, and report the row to store.

    A problem with this one trial (the object cannot be placed, the backend fails) is the
    trial's ``error`` and a failure, not an exception: one bad trial does not stop a batch.
    """
    from handctl.plugins import BackendOptions, backend_factory

    t0, cpu0 = time.perf_counter(), time.process_time()
    trial, profile = job.trial, job.profile
    cond, obj = trial.condition, trial.object
    assert trial.targets is not None
    mass = trial.mass_kg
    base_mu = obj.friction if obj.friction is not None else profile.scene.default_friction
    friction = base_mu * cond.friction_scale
    row: dict[str, Any] = {
        "key": trial.key,
        "object": obj.id,
        "object_class": object_class(obj),
        "shape": obj.shape,
        "height_in": trial.height_in,
        "predictor": trial.predictor,
        "controller": trial.controller,
        "condition": cond.name,
        "repeat": trial.repeat,
        "seed": trial.seed,
        "mass_kg": profile.scene.mass_kg(mass),
        "targets": {k: round(v, 3) for k, v in trial.targets.items()},
        "active": list(trial.active or ()),
        "trace": None,
        "snapshot": None,
        "settings": trial_settings(job),
    }
    options = BackendOptions(seed=trial.seed, extra={"zero_drift_v": cond.zero_drift_mv / 1e3})
    with contextlib.ExitStack() as stack:
        # A serial plan: the trial's own emulator (emulate = true) or the plan's port.
        physics = None
        if job.backend == "serial":
            options, physics = _serial_scene(stack, job, options)
        hand = backend_factory(job.backend)(profile, options)
        row = _run_on(hand, job, row, obj, mass, friction, t0, cpu0, physics)
    return row


def _serial_scene(
    stack: contextlib.ExitStack, job: TrialJob, options: Any
) -> tuple[Any, Any | None]:
    """Options for a serial trial, and the simulated hand behind the trial's own emulator
    (None on a plan's port). The emulator gets the trial's seed and sensor drift, so its
    physics is the one a simulated trial would have."""
    from dataclasses import replace as dc_replace

    from handctl.plugins import BackendOptions

    b = job.backend_options
    extra: dict[str, Any] = {}
    if b.get("pace") is not None:
        extra["pace"] = b["pace"] == "realtime"
    if not b.get("emulate"):
        extra.setdefault("pace", True)
        return (
            BackendOptions(
                seed=options.seed,
                port=b["port"],
                protocol=b.get("protocol", "firmware"),
                baudrate=int(b.get("baud", 115200)),
                calibration=b.get("calibration_path"),  # resolved against the plan file
                extra=extra,
            ),
            None,
        )
    from handctl.hardware.serial.emulator import Emulator

    extra.setdefault("pace", False)  # lock-step: the same trial as fast as the line allows
    tmp = stack.enter_context(tempfile.TemporaryDirectory(prefix="handctl-emu-"))
    link = Path(tmp) / "hand"
    emu = Emulator(
        job.profile,
        link,
        protocol=b.get("protocol", "firmware"),
        seed=options.seed,
        baudrate=int(b.get("baud", 115200)),
        line_timing=bool(b.get("line_timing", False)),
        zero_drift_v=float(options.extra.get("zero_drift_v", 0.0)),
    )
    stack.enter_context(emu)
    assert emu.hand is not None
    opts = dc_replace(
        options,
        port=str(link),
        protocol=b.get("protocol", "firmware"),
        baudrate=int(b.get("baud", 115200)),
        extra=extra,
    )
    return opts, emu.hand.sim


def _run_on(
    hand: Any,
    job: TrialJob,
    row: dict[str, Any],
    obj: ObjectSpec,
    mass: float | None,
    friction: float,
    t0: float,
    cpu0: float,
    physics: Any | None,
) -> dict[str, Any]:
    """The trial on ``hand`` (unopened); ``physics`` is the simulated hand behind an
    emulator, for sensor noise and the snapshot (None: ``hand`` is its own physics)."""
    from handctl.control.controllers import make_controller
    from handctl.control.plan import GraspPlan
    from handctl.control.runner import run_grasp
    from handctl.session import places_objects, snapshot_method
    from handctl.units import in_to_m

    trial, profile = job.trial, job.profile
    cond = trial.condition
    assert trial.targets is not None
    world = physics if physics is not None else hand
    try:
        try:
            hand.open()
        except HandctlError as exc:
            raise BatchStop(str(exc)) from None
        sensors = getattr(world, "sensors", None)
        if cond.noise_scale != 1.0 and sensors is not None and hasattr(sensors, "sigma_v"):
            sensors.sigma_v = sensors.sigma_v * cond.noise_scale
        hand.reset()
        if not places_objects(hand):
            loader = getattr(hand, "load_object", None)
            try:
                if loader is not None:
                    loader(obj, in_to_m(trial.height_in))  # a serial hand says why not
            except HandctlError as exc:
                raise BatchStop(f"{exc}; batch runs need a hand that does") from None
            raise BatchStop(f"backend {job.backend} cannot place objects; batch runs need one")
        try:
            # A snapshot() of the wrong shape stops the run before any trial moves, not
            # after each has run.
            shoot = snapshot_method(world) if job.snapshot else None
        except HandctlError as exc:
            raise BatchStop(str(exc)) from None
        hand.load_object(
            obj, in_to_m(trial.height_in), mass_kg=mass, friction=friction, offset_m=cond.offset_m
        )
        plan = GraspPlan.from_targets(
            profile, trial.targets, source=trial.predictor, active=trial.active
        )
        ctrl = make_controller(trial.controller, profile, plan, mass_kg=mass)
        result = run_grasp(
            hand,
            ctrl,
            plan,
            object_name=obj.id,
            height_in=trial.height_in,
            hold_s=job.hold_s,
            shake=job.shake,
        )
        if shoot is not None:
            with tempfile.TemporaryDirectory() as tmp:
                png = Path(tmp) / "final.png"
                # One camera for the hand (not zoomed to each grasp), so the report's tiles
                # of a small sphere and a tall bottle are at one scale.
                shoot(png, width=SNAPSHOT_SIZE[0], height=SNAPSHOT_SIZE[1], framing="fixed")
                row["snapshot"] = png.read_bytes()
    except BatchStop:
        raise
    except HandctlError as exc:
        row.update(
            success=False,
            firm=False,
            dropped=False,
            undergrasps=0,
            undergrasp_motors=[],
            undergrasps_sensed=0,
            faulty_activations=0,
            faulty_motors=[],
            displacement_mm=None,
            error=str(exc),
            final={},
            result={},
            sim_s=0.0,
            wall_s=time.perf_counter() - t0,
            cpu_s=time.process_time() - cpu0,
        )
        return row
    finally:
        hand.close()
    data = result.to_json()
    hold = result.hold
    # A faulty activation (the finger closed to its limit on nothing, and was opened again)
    # is counted as that, not also as an undergrasp (MotorOutcome.undergrasp says so).
    under = result.undergrasps
    row.update(
        success=result.success,
        firm=result.firm,
        dropped=bool(hold is not None and not hold.held),
        undergrasps=len(under),
        undergrasp_motors=under,
        # The fingers with current sensors: the ones the two-stage controller can correct
        # (the source's thumbs have none; their undergrasps are the plan's, not the control's).
        undergrasps_sensed=sum(1 for n in under if profile.motor(n).sensor is not None),
        faulty_activations=len(result.faulty_activations),
        faulty_motors=list(result.faulty_activations),
        displacement_mm=None if hold is None else round(hold.displacement_mm, 3),
        error=result.error,
        final={n: round(m.final_deg, 3) for n, m in result.motors.items()},
        result=data,
        trace=_trace(result),
        sim_s=round(result.duration_s, 4),
        wall_s=round(time.perf_counter() - t0, 4),
        # The worker's own CPU time for this trial: unlike wall time, not slowed by other
        # jobs on a shared machine.
        cpu_s=round(time.process_time() - cpu0, 4),
    )
    return row


# -- executors -------------------------------------------------------------------------------
class _Executor:
    """Runs ``fn(item)`` for many items with at most ``workers`` in flight; yields (item,
    result or exception) as each finishes."""

    workers: int

    def __enter__(self) -> _Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:  # pragma: no cover - overridden
        pass

    def run(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[tuple[Any, Any]]:
        raise NotImplementedError


class ProcessExecutor(_Executor):
    """A pool of spawned processes (not forked: the parent holds an SQLite connection and,
    under the CLI, a rich refresh thread, neither of which may be carried into a child)."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._pool = ProcessPoolExecutor(
            max_workers=workers, mp_context=multiprocessing.get_context("spawn")
        )

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)

    def run(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[tuple[Any, Any]]:
        queue = iter(items)
        pending: dict[Future[Any], Any] = {}

        def submit_next() -> None:
            item = next(queue, None)
            if item is not None:
                pending[self._pool.submit(fn, item)] = item

        for _ in range(self.workers):
            submit_next()
        try:
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in finished:
                    item = pending.pop(future)
                    submit_next()
                    try:
                        yield item, future.result()
                    except HandctlError as exc:
                        yield item, exc
        except BaseException:
            # Keep what was stored; do not wait for trials nobody will see.
            self._pool.shutdown(wait=False, cancel_futures=True)
            raise


class RayExecutor(_Executor):
    """Tasks on a Ray cluster (``address``), or on a local Ray instance started here with
    ``workers`` CPUs. One trial per task; each task asks for one CPU."""

    def __init__(self, workers: int, address: str | None) -> None:
        try:
            import ray
        except ImportError:
            raise HandctlError(
                "--executor ray needs Ray; install it with: pip install 'handctl[ray]'"
            ) from None
        self._ray = ray
        self._started = False
        if not ray.is_initialized():
            try:
                if address:
                    ray.init(address=address, log_to_driver=False)
                else:
                    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
            except (ConnectionError, ValueError, RuntimeError) as exc:
                where = address or "a local instance"
                raise HandctlError(f"cannot start Ray on {where}: {exc}") from None
            self._started = True
        cpus = int(ray.cluster_resources().get("CPU", workers))
        self.workers = max(1, min(workers, cpus)) if not address else max(1, cpus)
        self._remote: dict[Any, Any] = {}

    def close(self) -> None:
        if self._started:
            self._ray.shutdown()

    def run(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[tuple[Any, Any]]:
        ray = self._ray
        remote = self._remote.get(fn)
        if remote is None:
            remote = self._remote[fn] = ray.remote(num_cpus=1, max_retries=0)(fn)
        queue = iter(items)
        pending: dict[Any, Any] = {}

        def submit_next() -> None:
            item = next(queue, None)
            if item is not None:
                pending[remote.remote(item)] = item

        for _ in range(self.workers):
            submit_next()
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    item = pending.pop(ref)
                    submit_next()
                    try:
                        yield item, ray.get(ref)
                    except ray.exceptions.RayTaskError as exc:
                        cause = exc.as_instanceof_cause()
                        if isinstance(cause, HandctlError):
                            yield item, cause
                        else:
                            raise
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise


def make_executor(name: str, workers: int, address: str | None = None) -> _Executor:
    key = name.strip().lower()
    if key == "process":
        if address:
            raise HandctlError("--address is for --executor ray; the process pool is local")
        return ProcessExecutor(workers)
    if key == "ray":
        return RayExecutor(workers, address)
    raise HandctlError(f"unknown executor {name!r}; allowed: {', '.join(EXECUTORS)}")


# -- the batch -------------------------------------------------------------------------------
@dataclass
class BatchRun:
    """What one :func:`run_batch` call did. Times in seconds (wall clock)."""

    plan: BatchPlan
    results: Path
    trials: list[Trial]
    skips: list[Skip]
    new_trials: int = 0
    resumed: int = 0
    workers: int = 1
    executor: str = "process"
    seconds: float = 0.0
    phases: dict[str, float] = field(default_factory=dict)
    predictors: dict[str, dict[str, Any]] = field(default_factory=dict)
    stopped_early: bool = False
    not_in_plan: list[str] = field(default_factory=list)
    """Keys of trials stored in the results file that the plan no longer has (it was edited
    under its name: a trial set changed): left out of this run's summary, but reported and
    exported with the file."""
    notes: list[str] = field(default_factory=list)
    """What the run changed from what was asked, one line each (e.g. one worker per port)."""


def _children_cpu_s() -> float:
    """User + system CPU seconds of this process's reaped children (spawned workers)."""
    import resource

    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def default_results_path(plan_name: str) -> Path:
    """The results file a run of the plan named ``plan_name`` writes without ``--out``: that
    name in the working directory, ``.sqlite`` added.

    A plan's name is free text: a '/' in it ('arm/left') made a path into a folder that does
    not exist (an error about an --out never given), a leading one a file anywhere. Only a
    safe, short part of it names the file: runs of characters other than letters, digits,
    '_', '.' and '-' become '_', leading and trailing dots and '_' go (no hidden file, no
    '..'), and it is cut to 60 characters (file names take 255 bytes, and a letter may take 4
    of them in UTF-8; the WAL journal adds '-wal').
    """
    tag = re.sub(r"[^\w.-]+", "_", plan_name).strip("._")[:60].rstrip("._")
    return Path(f"{tag or 'batch'}.sqlite")


def default_cache_dir(results: Path) -> Path:
    return results.resolve().parent / ".handctl-cache"


def check_workers(workers: int | None) -> int:
    if workers is None:
        return (
            len(os.sched_getaffinity(0))
            if hasattr(os, "sched_getaffinity")
            else (os.cpu_count() or 1)
        )
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise HandctlError(f"--workers {workers!r} must be a whole number of processes, 1 or more")
    return workers


def run_batch(
    plan: BatchPlan,
    results: str | Path,
    *,
    workers: int | None = None,
    executor: str = "process",
    address: str | None = None,
    cache_dir: str | Path | None = None,
    limit: int | None = None,
    progress: Progress | None = None,
) -> BatchRun:
    """Run every trial of ``plan`` not yet in ``results`` (a results file, created if new).

    ``limit`` stops after that many new trials (a partial run, resumed by the next call);
    ``workers`` defaults to the CPUs this process may use. Raises HandctlError for bad
    arguments or a results file made by another plan, before any simulation.
    """
    from handctl.experiments.predictors import prepare, targets_for

    t_start = time.perf_counter()
    n_workers = check_workers(workers)
    if limit is not None and (isinstance(limit, bool) or limit < 0):
        raise HandctlError(f"--limit {limit!r} must be 0 or more trials")
    if executor.strip().lower() not in EXECUTORS:
        raise HandctlError(f"unknown executor {executor!r}; allowed: {', '.join(EXECUTORS)}")
    if address and executor.strip().lower() != "ray":
        raise HandctlError("--address is for --executor ray; the process pool is local")
    path = Path(results)
    if path.suffix.lower() not in RESULTS_SUFFIXES:
        # Name every suffix taken: the message said ".sqlite (or .db)" and left out .sqlite3.
        raise HandctlError(
            f"--out {str(path)!r}: a results file ends in "
            f"{', '.join(RESULTS_SUFFIXES[:-1])} or {RESULTS_SUFFIXES[-1]}"
        )
    check_parent_dir(path, what="--out")  # missing, or a file ("r.toml/x.sqlite")
    notes: list[str] = []
    port = plan.backend_options.get("port")
    if port:
        if executor.strip().lower() == "ray":
            raise HandctlError(
                f"the plan's hand is on port {port} of this machine; --executor ray runs "
                "trials elsewhere: use the process pool (or [backend] emulate = true)"
            )
        if n_workers != 1:
            # One hand on one port: two trials at once would both drive it.
            notes.append(f"one worker: the plan's hand on port {port} runs one trial at a time")
            n_workers = 1
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir(path)
    profile = plan.profile
    created = not path.exists()
    store = ResultStore(path)
    try:
        store.hold_for_run()  # before anything below can remove the file as its own
    except HandctlError:
        store.close()
        raise
    cpu0 = _children_cpu_s()
    try:
        store.claim(plan.name, profile.name, profile.digest)
        t = time.perf_counter()
        prepared = prepare(plan, cache, workers=n_workers, progress=progress)
        phases = {"predictors_s": time.perf_counter() - t}
        trials, skips = expand(plan, prepared.kinds)
        if not trials:
            # Every combination refused (objects too big for the hand, networks not for the
            # shapes): a results file of no trial would report "0 of 0 stored", exit 0.
            why = (
                f": all {len(skips)} combination(s) are left out, e.g. {skips[0].object} at "
                f"{skips[0].height_in:g} in: {skips[0].reason}"
                if skips
                else ""
            )
            raise HandctlError(f"plan {plan.path} has no trial to run{why}")
        run = BatchRun(
            plan=plan,
            results=path,
            trials=trials,
            skips=skips,
            executor=executor.strip().lower(),
            predictors=prepared.info,
            notes=notes,
        )
        pairs = sorted({(tr.object.id, tr.height_in): tr.object for tr in trials}.items())
        teach_jobs = [TeachJob(profile, obj, h, plan.seed) for (_oid, h), obj in pairs]
        taught = store.taught()
        todo = [j for j in teach_jobs if (j.object.id, j.height_in) not in taught]
        specs = {s.name: s for s in plan.predictors}
        cache_targets: dict[tuple[str, str, float], tuple[dict[str, float], tuple[str, ...]]]
        cache_targets = {}

        def fill(tr: Trial) -> Trial:
            """``tr`` with its predictor's stage-1 targets (from ``taught`` for the oracle)."""
            k = (tr.predictor, tr.object.id, tr.height_in)
            if k not in cache_targets:
                cache_targets[k] = targets_for(
                    prepared, plan, specs[tr.predictor], tr.object, tr.height_in, taught
                )
            angles, active = cache_targets[k]
            return replace(tr, targets=angles, active=active)

        def job_of(tr: Trial) -> TrialJob:
            return TrialJob(
                profile,
                plan.backend,
                tr,
                plan.hold_s,
                plan.shake,
                plan.snapshots,
                plan.backend_options,
            )

        # No more workers than jobs to run at once (objects to teach, then trials): a worker
        # with nothing to do still costs a Python start-up and its imports, or a Ray CPU.
        stored_now = store.done_keys()
        # The stored trials of an edited plan are refused before its new objects are taught
        # into the file (they were, and then the run was refused). A stored trial's pair was
        # taught before it ran; every trial is checked again once all are taught, below.
        check_stored_settings(
            store,
            (
                job_of(fill(tr))
                for tr in trials
                if tr.key in stored_now and (tr.object.id, tr.height_in) in taught
            ),
        )
        # Also before anything is written: a pattern taught for what the plan's object was
        # (other sizes, mass, friction or seed) was the oracle's targets, and the report's
        # reference, for what it has become, unchecked where none of its trials was stored.
        check_taught_settings(store, teach_jobs)
        # Which predictors are the oracle, for the report: the plan names it freely, and
        # the report left out the predictor *named* "oracle" from its angle errors, so an
        # oracle named otherwise was reported as a predictor with no error at all.
        sources = json.loads(store.meta().get(PREDICTOR_SOURCES_KEY) or "{}")
        sources.update({s.name: s.source for s in plan.predictors})
        store.set_meta({PREDICTOR_SOURCES_KEY: json.dumps(sources, sort_keys=True)})
        to_run = sum(tr.key not in stored_now for tr in trials)
        to_run = to_run if limit is None else min(to_run, limit)
        needed = max(1, len(todo), to_run)
        if n_workers > needed:
            if workers is not None:  # asked for: say why fewer started
                what = (
                    f"{to_run} trial(s) to run"
                    if to_run >= len(todo)
                    else f"{len(todo)} object x height pair(s) to teach"
                )
                notes.append(f"{needed} worker(s), not {n_workers}: the run has {what}")
            n_workers = needed
        with make_executor(executor, n_workers, address) as pool:
            run.workers = pool.workers
            # The simulated operator teaches every object x height once (nominal condition).
            t = time.perf_counter()
            done = len(pairs) - len(todo)
            for job, got in pool.run(run_teach, todo):
                if isinstance(got, Exception) or "error" in got:
                    reason = got if isinstance(got, Exception) else got["error"]
                    raise HandctlError(
                        f"teaching {job.object.id} at {job.height_in:g} in: {reason}"
                    )
                store.add_taught(
                    job.object.id,
                    job.height_in,
                    got["pattern"],
                    got["active"],
                    got["held"],
                    teach_settings(job),
                )
                done += 1
                if progress is not None:
                    progress("teaching the objects", done, len(pairs))
            taught.update(store.taught())
            phases["teach_s"] = time.perf_counter() - t

            run.trials = trials = [fill(tr) for tr in trials]
            check_stored_settings(store, (job_of(tr) for tr in trials))
            stored = store.done_keys()
            missing = [tr for tr in trials if tr.key not in stored]
            run.resumed = len(trials) - len(missing)
            planned = {tr.key for tr in trials}
            run.not_in_plan = sorted(k for k in stored if k not in planned)
            if limit is not None and limit < len(missing):
                missing = missing[:limit]
                run.stopped_early = True
            jobs = (job_of(tr) for tr in missing)
            t = time.perf_counter()
            finished = run.resumed
            if progress is not None:
                progress("trials", finished, len(trials))
            for _job, row in pool.run(run_trial, jobs):
                if isinstance(row, Exception):
                    raise row
                if store.add(row):
                    run.new_trials += 1
                finished += 1
                if progress is not None:
                    progress("trials", finished, len(trials))
            phases["trials_s"] = time.perf_counter() - t
        # CPU time of the reaped workers (pools are closed by now): unlike wall time, it does
        # not depend on what else runs on the machine, so runs on a shared one compare.
        phases["worker_cpu_s"] = _children_cpu_s() - cpu0
        run.phases = {k: round(v, 2) for k, v in phases.items()}
        run.seconds = time.perf_counter() - t_start
        return run
    except HandctlError:
        # A run that stops before its first trial (a model for another hand, a hand that
        # cannot place objects, a teaching failure) leaves no results file it made itself:
        # nothing half-written for the next run, or a report, to find.
        if created and store.count() == 0:
            store.discard()
        raise
    finally:
        store.close()


# -- summaries -------------------------------------------------------------------------------
def _rate(n_ok: int, n: int) -> float | None:
    return None if n == 0 else round(n_ok / n, 4)


def summarize(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per controller: trials, success_rate, undergrasps (motors over all trials that were
    active and touched nothing), faulty_activations, drops, errors."""
    out: dict[str, dict[str, Any]] = {}
    for r in rows:
        s = out.setdefault(
            r["controller"],
            {
                "trials": 0,
                "successes": 0,
                "success_rate": None,
                "firm": 0,
                "firm_rate": None,
                "undergrasps": 0,
                "undergrasps_sensed": 0,
                "faulty_activations": 0,
                "drops": 0,
                "errors": 0,
            },
        )
        s["trials"] += 1
        s["successes"] += int(r["success"])
        s["firm"] += int(r["firm"])
        s["undergrasps"] += int(r["undergrasps"])
        s["undergrasps_sensed"] += int(r["undergrasps_sensed"])
        s["faulty_activations"] += int(r["faulty_activations"])
        s["drops"] += int(r["dropped"])
        s["errors"] += int(bool(r["error"]))
    for s in out.values():
        s["success_rate"] = _rate(s["successes"], s["trials"])
        s["firm_rate"] = _rate(s["firm"], s["trials"])
    return out


def batch_json(run: BatchRun, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The ``batch run --json`` document (stable keys)."""
    keys = {tr.key for tr in run.trials}
    # In plan order (trial keys as expanded), not in the order workers finished them.
    order = {tr.key: i for i, tr in enumerate(run.trials)}
    mine = sorted((r for r in rows if r["key"] in keys), key=lambda r: order[r["key"]])
    conditions = sorted({r["condition"] for r in mine})
    return {
        "plan": run.plan.name,
        "hand": run.plan.profile.name,
        "summary": summarize(mine),
        "by_condition": {
            c: summarize([r for r in mine if r["condition"] == c]) for c in conditions
        },
        "breakdown": [
            {
                # key and seed: what `handctl grasp --seed` needs to rerun this very trial.
                "key": r["key"],
                "seed": r["seed"],
                "controller": r["controller"],
                "predictor": r["predictor"],
                "height_in": r["height_in"],
                "object": r["object"],
                "object_class": r["object_class"],
                "condition": r["condition"],
                "repeat": r["repeat"],
                "success": r["success"],
                "firm": r["firm"],
                "undergrasps": r["undergrasps"],
                "undergrasp_motors": r["undergrasp_motors"],
                "undergrasps_sensed": r["undergrasps_sensed"],
                "faulty_activations": r["faulty_activations"],
                "dropped": r["dropped"],
                "error": r["error"],
            }
            for r in mine
        ],
        "skipped": [s.to_json() for s in run.skips],
        "results": str(run.results),
        "run": {
            "trials": len(run.trials),
            "stored": len(mine),
            "new_trials": run.new_trials,
            "resumed": run.resumed,
            "complete": len(mine) == len(run.trials),
            "workers": run.workers,
            "executor": run.executor,
            "backend": run.plan.backend,
            "notes": list(run.notes),
            "not_in_plan": len(run.not_in_plan),
            "seconds": round(run.seconds, 2),
            "phases": run.phases,
            "trials_per_s": None
            if not run.phases.get("trials_s") or not run.new_trials
            else round(run.new_trials / run.phases["trials_s"], 3),
        },
        "predictors": run.predictors,
    }
