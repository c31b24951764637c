"""The grasp network in torch: batched training, the architecture sweep, model files.

This is the only handctl module that imports torch.

The network is the source's three-layer perceptron: scaled inputs, one tanh hidden layer,
linear outputs (one angle per motor), trained by full-batch gradient descent with
back-propagation on the mean squared error (``optimizer="gd"``, as the source), or by Adam
(``"adam"``). Back-propagation is written out by hand rather than through autograd: the
whole sweep is a few dozen tensor operations per iteration, and autograd's bookkeeping would
cost more than the arithmetic.

**Batching.** :func:`fit_batched` trains many networks at once as one tensor computation
with a leading batch axis ``[folds x architectures]``. Architectures with fewer hidden units
are zero-padded to the largest; a mask zeroes the gradient of every padded unit, so a padded
unit stays exactly zero and contributes nothing: each network follows the same trajectory as
if trained alone (to float rounding). Each architecture's initial weights come from its own
generator seeded with ``seed``, drawn exactly as a separate run draws them. Iteration counts
are checkpoints of one run: the outputs are recorded after 200, 400, ... updates. Folds
(leave-one-object-out cross-validation) are a further batch axis, each with its own
training rows and its own scaling.
"""

from __future__ import annotations

import datetime as _dt
import errno
import math
import pickle
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import torch

from handctl.errors import HandctlError
from handctl.learn.features import (
    INPUT_NAMES,
    GraspArrays,
    closing_motors,
    dataset_sha256,
)
from handctl.learn.model import (
    ACTIVATION_KEYS,
    REGRESSION_KEYS,
    GraspModel,
    ModelError,
    Scaling,
    mlp_forward,
)

if TYPE_CHECKING:
    from handctl.profile import HandProfile

Optimizer = Literal["gd", "adam"]
OPTIMIZERS: tuple[str, ...] = ("gd", "adam")
DEFAULT_OPTIMIZER: Optimizer = "adam"
"""The trainer's default (:func:`fit_batched`); a network kind's is :func:`default_optimizer`."""

DEFAULT_OPTIMIZERS: dict[str, Optimizer] = {"Cy": "adam", "CySp": "adam", "Sp": "gd"}
"""Per kind, what the sweeps of docs/network.md showed better: Adam on the cylinder and the
combined data sets (chosen on the data set of 2026-12-14, where its cross-validated AD was
0.2 to 0.4 deg lower; on today's it leads on Cy and ties on CySp), gradient descent on the
sphere grasps (15 to 19), where Adam overfits within a few hundred iterations."""

ACTIVATION_OPTIMIZER: Optimizer = "gd"
"""The activation head trains by gradient descent whatever the regression uses: fewer false
and missed activations than Adam, left out one object at a time (docs/network.md)."""

LEARNING_RATES: dict[str, float] = {"gd": 0.5, "adam": 0.01}
"""Step size per optimizer, on the scaled problem (inputs and angles in [-1, 1])."""

ADAM_BETAS = (0.9, 0.999)
ADAM_EPS = 1e-8

DTYPE = torch.float32
"""Training precision. Single precision halves the sweep's time against double, and a
network trained in a batch still follows its separate run to ~1e-6 of the angle range
(5e-5 deg; measured on every hidden size 1..15, both optimizers, three seeds). Initial
weights are drawn in double and rounded; models are stored in double."""

_ON = 40.0
"""Pre-activation of the constant hidden column that carries the output bias (tanh = 1)."""

_THREADED_ELEMENTS = 400_000
"""Below this many hidden activations per iteration, train on one thread."""


def default_optimizer(kind: str) -> Optimizer:
    """The optimizer a network of ``kind`` trains with unless told otherwise."""
    return DEFAULT_OPTIMIZERS.get(kind, DEFAULT_OPTIMIZER)


def check_optimizer(name: str) -> Optimizer:
    """The optimizer name (``gd`` or ``adam``, case-insensitive), or HandctlError."""
    key = name.strip().lower()
    if key not in OPTIMIZERS:
        raise HandctlError(f"unknown optimizer {name!r}; allowed: {', '.join(OPTIMIZERS)}")
    return key  # type: ignore[return-value]


# -- initial weights ---------------------------------------------------------------------
def init_weights(
    n_in: int, hidden: int, n_out: int, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Initial (W1 [n_in, hidden], b1 [hidden], W2 [hidden, n_out], b2 [n_out]).

    Uniform in +-1/sqrt(fan_in), like ``torch.nn.Linear``, from a generator seeded with
    ``seed`` alone: a network's start depends only on its shape and seed, whether it trains
    alone or in a batch.
    """
    g = torch.Generator().manual_seed(int(seed))
    lim1, lim2 = 1.0 / math.sqrt(n_in), 1.0 / math.sqrt(hidden)

    def draw(shape: tuple[int, ...], lim: float) -> np.ndarray:
        return ((torch.rand(shape, generator=g, dtype=torch.float64) * 2 - 1) * lim).numpy()

    return (
        draw((n_in, hidden), lim1),
        draw((hidden,), lim1),
        draw((hidden, n_out), lim2),
        draw((n_out,), lim2),
    )


# -- the batched trainer -----------------------------------------------------------------
@dataclass
class BatchedRun:
    """What :func:`fit_batched` returns (numpy, float64).

    ``outputs[c, f, a]`` are the network outputs (scaled space: angles for ``loss="mse"``,
    logits for ``"bce"``) on every row of fold ``f``'s inputs after ``checkpoints[c]``
    updates, for architecture ``a`` (``hidden[a]`` units); shape [C, F, A, N, n_out].
    ``weights`` are the final W1 [F, A, n_in, H], b1 [F, A, H], W2 [F, A, H, n_out],
    b2 [F, A, n_out] (padded units zero).
    """

    hidden: list[int]
    checkpoints: list[int]
    outputs: np.ndarray
    weights: dict[str, np.ndarray]
    seconds: float = 0.0


def fit_batched(
    x: np.ndarray,
    y: np.ndarray,
    train_mask: np.ndarray,
    hidden: Sequence[int],
    iterations: int,
    *,
    checkpoints: Sequence[int] | None = None,
    seed: int = 0,
    optimizer: str = DEFAULT_OPTIMIZER,
    learning_rate: float | None = None,
    loss: Literal["mse", "bce"] = "mse",
    progress: Callable[[float], None] | None = None,
) -> BatchedRun:
    """Train ``len(hidden)`` architectures on each of F folds as one batched computation.

    ``x`` [F, N, n_in] scaled inputs, ``y`` [F, N, n_out] scaled targets (``"mse"``) or 0/1
    labels (``"bce"``), ``train_mask`` [F, N] rows each fold trains on (the others are only
    predicted). Full-batch: every update uses all of a fold's training rows. ``checkpoints``
    (update counts, default ``[iterations]``) say when outputs are recorded; ``progress`` is
    called with the fraction done at each of them and every 1/200 of the updates between
    (a single long run would otherwise report nothing until it ended).
    """
    import time

    t0 = time.perf_counter()
    opt = check_optimizer(optimizer)
    lr = LEARNING_RATES[opt] if learning_rate is None else float(learning_rate)
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    mask_rows = np.asarray(train_mask, bool)
    if x.ndim != 3 or y.ndim != 3 or mask_rows.shape != x.shape[:2]:
        raise ValueError("x [F, N, in], y [F, N, out] and train_mask [F, N] expected")
    n_folds, n_rows, n_in = x.shape
    n_out = y.shape[2]
    hidden = [int(h) for h in hidden]
    if not hidden or min(hidden) < 1:
        raise ValueError(f"hidden sizes must be positive, got {hidden}")
    checks = sorted({int(c) for c in (checkpoints or [iterations])})
    if checks[0] < 0 or checks[-1] > iterations:
        raise ValueError(f"checkpoints {checks} outside 0..{iterations}")
    n_arch, h_max = len(hidden), max(hidden)
    batch = n_folds * n_arch

    # Initial weights per architecture, padded with zeros; the same for every fold.
    w1 = np.zeros((n_arch, n_in, h_max))
    b1 = np.zeros((n_arch, 1, h_max))
    w2 = np.zeros((n_arch, h_max, n_out))
    b2 = np.zeros((n_arch, 1, n_out))
    unit_mask = np.zeros((n_arch, h_max))
    for a, h in enumerate(hidden):
        iw1, ib1, iw2, ib2 = init_weights(n_in, h, n_out, seed)
        w1[a, :, :h], b1[a, 0, :h], w2[a, :h, :], b2[a, 0, :] = iw1, ib1, iw2, ib2
        unit_mask[a, :h] = 1.0

    def per_fold(arr: np.ndarray) -> torch.Tensor:
        """[A, ...] -> [F*A, ...] tensor (the fold axis outermost)."""
        rep = np.broadcast_to(arr, (n_folds, *arr.shape)).reshape(batch, *arr.shape[1:])
        return torch.tensor(rep, dtype=DTYPE)

    def per_arch(arr: np.ndarray) -> torch.Tensor:
        """[F, ...] -> [F*A, ...] tensor."""
        rep = np.broadcast_to(arr[:, None], (n_folds, n_arch, *arr.shape[1:]))
        return torch.tensor(rep.reshape(batch, *arr.shape[1:]), dtype=DTYPE)

    # Parameters and gradients live in one flat buffer each, so an update is one tensor
    # operation whatever the number of parameter tensors (per-op overhead dominates here).
    # Biases ride along as weights, so each layer is one matrix product forward and one
    # backward: the inputs carry a constant 1 column (the first layer's bias is its last
    # input row), and the hidden layer one more column held at exactly 1 (the second
    # layer's bias is its last row): a unit whose pre-activation is _ON, since tanh(_ON) is
    # 1.0 in double precision, so its slope 1 - 1^2 is 0 and it never learns or moves.
    h_cols = h_max + 1
    shapes = [(batch, n_in + 1, h_cols), (batch, h_cols, n_out)]
    sizes = [math.prod(s) for s in shapes]
    flat = torch.zeros(sum(sizes), dtype=DTYPE)
    grad = torch.zeros(sum(sizes), dtype=DTYPE)
    w1a, w2a = flat[: sizes[0]].view(shapes[0]), flat[sizes[0] :].view(shapes[1])
    g_w1a, g_w2a = grad[: sizes[0]].view(shapes[0]), grad[sizes[0] :].view(shapes[1])
    w1a[:, :n_in, :h_max].copy_(per_fold(w1))
    w1a[:, n_in, :h_max].copy_(per_fold(b1[:, 0]))
    w1a[:, n_in, h_max] = _ON
    w2a[:, :h_max].copy_(per_fold(w2))
    w2a[:, h_max].copy_(per_fold(b2[:, 0]))
    # [B, 1, H + 1]: 1 for a real unit (and the bias column), 0 for padding.
    unit = per_fold(np.concatenate([unit_mask, np.ones((n_arch, 1))], axis=1))[:, None, :]
    unit = unit.contiguous()
    n_train = mask_rows.sum(axis=1).astype(np.float64)
    if (n_train == 0).any():
        raise ValueError("a fold has no training rows")
    # Rows no fold trains on (the test grasps of the source's split) are only predicted:
    # they join the computation at the checkpoints, not at every update.
    live = mask_rows.any(axis=0)
    n_live = int(live.sum())
    x1 = np.concatenate([x, np.ones((n_folds, n_rows, 1))], axis=2)
    xt = per_arch(x1[:, live])  # [B, N_live, in + 1]
    xt_t = xt.transpose(1, 2).contiguous()
    x_dead = per_arch(x1[:, ~live]) if n_live < n_rows else None
    # dE/dP for E = mean over training rows and outputs: 2 (P - Y) / (n_train * n_out) for
    # the squared error, (sigmoid(P) - Y) / (n_train * n_out) for the cross-entropy.
    row_w = mask_rows / (n_train[:, None] * n_out) * (2.0 if loss == "mse" else 1.0)
    wt = per_arch(row_w[:, live, None]).expand(batch, n_live, n_out).contiguous()
    neg_yw = (-per_arch(y[:, live]) * wt).contiguous()  # so that d = P * w - Y * w is one op
    w2_t = w2a.transpose(1, 2)
    act = torch.empty((batch, n_live, h_cols), dtype=DTYPE)
    act_t = act.transpose(1, 2)
    slope = torch.empty_like(act)
    dact = torch.empty_like(act)
    out = torch.empty((batch, n_live, n_out), dtype=DTYPE)
    d = torch.empty_like(out)

    if opt == "adam":
        m_state = torch.zeros_like(flat)
        v_state = torch.zeros_like(flat)
        denom = torch.empty_like(flat)
        beta1, beta2 = ADAM_BETAS

    outputs = np.empty((len(checks), n_folds, n_arch, n_rows, n_out))
    check_at = {c: i for i, c in enumerate(checks)}
    tick = max(1, iterations // 200)

    def record(i: int) -> None:
        outputs[i][:, :, live] = out.numpy().reshape(n_folds, n_arch, n_live, n_out)
        if x_dead is not None:
            dead = torch.bmm(torch.bmm(x_dead, w1a).tanh_(), w2a).numpy()
            outputs[i][:, :, ~live] = dead.reshape(n_folds, n_arch, -1, n_out)

    threads = torch.get_num_threads()
    # These tensors are far below the size where a second thread pays for its start-up;
    # on a shared 2-core machine it is slower still (measured: docs/BENCHMARKS.md).
    if batch * n_rows * h_max < _THREADED_ELEMENTS:
        torch.set_num_threads(1)
    try:
        with torch.no_grad():
            for it in range(iterations + 1):
                torch.bmm(xt, w1a, out=act)
                act.tanh_()
                torch.bmm(act, w2a, out=out)
                if it in check_at:
                    record(check_at[it])
                if progress is not None and (it in check_at or it % tick == 0):
                    progress(it / max(iterations, 1))
                if it == iterations:
                    break
                if loss == "mse":
                    torch.addcmul(neg_yw, out, wt, out=d)
                else:
                    torch.sigmoid(out, out=d)
                    d.mul_(wt).add_(neg_yw)
                torch.bmm(act_t, d, out=g_w2a)
                torch.bmm(d, w2_t, out=dact)
                # tanh' = 1 - tanh^2 on real units, 0 on padded ones: unit - act^2 is both,
                # since a padded unit's activation is exactly 0. This is the mask: padded
                # units get no gradient (W1 and b1 here, W2 through their zero activation).
                torch.addcmul(unit, act, act, value=-1.0, out=slope)
                dact.mul_(slope)
                torch.bmm(xt_t, dact, out=g_w1a)
                if opt == "gd":
                    flat.add_(grad, alpha=-lr)
                else:
                    # torch.optim.Adam's update, with the bias corrections folded into two
                    # scalars: p -= lr/c1 * m / (sqrt(v/c2) + eps)
                    #           = p - (lr sqrt(c2)/c1) * m / (sqrt(v) + eps sqrt(c2))
                    t = it + 1
                    c1, c2 = 1.0 - beta1**t, math.sqrt(1.0 - beta2**t)
                    m_state.lerp_(grad, 1.0 - beta1)
                    v_state.mul_(beta2).addcmul_(grad, grad, value=1.0 - beta2)
                    torch.sqrt(v_state, out=denom).add_(ADAM_EPS * c2)
                    flat.addcdiv_(m_state, denom, value=-lr * c2 / c1)
    finally:
        torch.set_num_threads(threads)

    shape = (n_folds, n_arch)
    weights = {
        "W1": w1a[:, :n_in, :h_max].numpy().astype(np.float64).reshape(*shape, n_in, h_max),
        "b1": w1a[:, n_in, :h_max].numpy().astype(np.float64).reshape(*shape, h_max),
        "W2": w2a[:, :h_max].numpy().astype(np.float64).reshape(*shape, h_max, n_out),
        "b2": w2a[:, h_max].numpy().astype(np.float64).reshape(*shape, n_out),
    }
    return BatchedRun(hidden, checks, outputs, weights, time.perf_counter() - t0)


# -- training one model ------------------------------------------------------------------
ACTIVATION_HIDDEN = 8
"""Hidden units of the activation head (see docs/network.md)."""


def min_train_rows(n_inputs: int = 3) -> int:
    """Fewest training grasps accepted: twice the inputs (fewer and the fit is a guess)."""
    return 2 * n_inputs


def check_training_set(data: GraspArrays, *, what: str = "training set") -> None:
    """Refuse an empty or too-small training set with one line."""
    need = min_train_rows()
    if len(data) < need:
        raise HandctlError(
            f"{what} for a {data.kind} network has {len(data)} grasp(s); at least {need} are "
            f"needed (twice the {len(INPUT_NAMES[data.kind])} inputs); teach or generate more "
            "with `handctl dataset generate`"
        )


def train_model(
    train: GraspArrays,
    profile: HandProfile,
    *,
    hidden: int,
    iterations: int,
    seed: int = 0,
    optimizer: str | None = None,
    learning_rate: float | None = None,
    test: GraspArrays | None = None,
    activation_hidden: int = ACTIVATION_HIDDEN,
    progress: Callable[[float], None] | None = None,
    profile_digest: str | None = None,
) -> GraspModel:
    """Train the regression and the activation head on ``train``; score on ``test``.

    ``hidden`` tanh units, ``iterations`` full-batch updates, deterministic for ``seed``;
    ``optimizer`` None is the kind's default. The activation head (``activation_hidden``
    units, logistic outputs, cross-entropy, gradient descent) is trained for the same number
    of updates on the taught ``active`` labels of the closing motors. ``progress`` is called
    with the fraction of both trainings done (the regression is the first half).
    ``profile_digest`` the model is tied to (default the profile's full digest; a model of
    a physical hand's grasps alone takes its hardware digest).
    """
    from handctl import __version__

    check_training_set(train)
    opt = check_optimizer(optimizer or default_optimizer(train.kind))
    lr = LEARNING_RATES[opt] if learning_rate is None else float(learning_rate)
    scaling = Scaling.fit(train.x, train.y)
    xs = scaling.scale_x(train.x)[None]
    ys = scaling.scale_y(train.y)[None]
    rows = np.ones((1, len(train)), bool)
    run = fit_batched(
        xs, ys, rows, [hidden], iterations, seed=seed, optimizer=opt, learning_rate=lr,
        progress=None if progress is None else lambda f: progress(f / 2),
    )  # fmt: skip
    weights = {k: run.weights[k][0, 0] for k in REGRESSION_KEYS}

    closing = closing_motors(profile)
    cols = [train.motors.index(m) for m in closing]
    labels = train.active[:, cols].astype(np.float64)[None]
    head = fit_batched(
        xs,
        labels,
        rows,
        [activation_hidden],
        iterations,
        seed=seed + 1,
        optimizer=ACTIVATION_OPTIMIZER,
        loss="bce",
        progress=None if progress is None else lambda f: progress(0.5 + f / 2),
    )
    for key, src in zip(ACTIVATION_KEYS, REGRESSION_KEYS, strict=True):
        weights[key] = head.weights[src][0, 0]

    model = GraspModel(
        hand=profile.name,
        profile_digest=profile.digest if profile_digest is None else profile_digest,
        kind=train.kind,
        hidden=int(hidden),
        iterations=int(iterations),
        optimizer=opt,
        learning_rate=lr,
        seed=int(seed),
        inputs=INPUT_NAMES[train.kind],
        motors=train.motors,
        scaling=scaling,
        weights=weights,
        activation_motors=tuple(closing),
        activation_hidden=int(activation_hidden),
        activation_iterations=int(iterations),
        activation_optimizer=ACTIVATION_OPTIMIZER,
        training_sha256=dataset_sha256(train),
        n_train=len(train),
        train_objects=tuple(sorted(set(train.objects))),
        handctl_version=__version__,
        created_at=_dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat(),
    )
    metrics: dict[str, Any] = {"train": score(model, train, profile)}
    if test is not None and len(test):
        metrics["test"] = score(model, test, profile)
    return _with_metrics(model, metrics)


def _with_metrics(model: GraspModel, metrics: dict[str, Any]) -> GraspModel:
    from dataclasses import replace

    return replace(model, metrics=metrics)


def score(model: GraspModel, data: GraspArrays, profile: HandProfile) -> dict[str, Any]:
    """The model's metrics on ``data``: MSE, APD, RPD, AD of the raw regression, AD of the
    final prediction (clamped, inactive motors open), and activation counts for both the
    activation head and plain regression."""
    from handctl.learn import metrics as mt

    raw = model.predict_angles(data.x)
    final, head_active = final_angles(model, profile, data.x)
    margin_active = margin_activity(profile, raw, data.motors)
    counted = np.array([m in model.activation_motors for m in data.motors])
    spans = mt.motor_spans(profile)
    return {
        "n": len(data),
        "objects": sorted(set(data.objects)),
        "mse": mt.mse(raw, data.y),
        "apd": mt.apd(raw, data.y),
        "rpd": mt.rpd(raw, data.y, spans),
        "ad_deg": mt.ad(raw, data.y),
        "final_ad_deg": mt.ad(final, data.y),
        "per_motor": mt.per_motor_error(raw, data.y, data.motors),
        "activation_head": mt.activation_counts(head_active, data.active, counted),
        "activation_margin": mt.activation_counts(margin_active, data.active, counted),
    }


def margin_activity(profile: HandProfile, angles: np.ndarray, motors: Sequence[str]) -> Any:
    """Plain regression's activity: a closing motor is active when its predicted angle is at
    least ACTIVE_MARGIN_DEG past its open angle (the rule of GraspPlan)."""
    from handctl.control.plan import ACTIVE_MARGIN_DEG

    rest = np.array([profile.motor(m).rest_deg for m in motors])
    closing = np.array([not profile.motor(m).teach_aim for m in motors])
    return (np.asarray(angles) - rest >= ACTIVE_MARGIN_DEG) & closing


def final_angles(model: GraspModel, profile: HandProfile, x: np.ndarray) -> tuple[Any, Any]:
    """(angles [n, m] clamped to the motor limits with inactive motors open, active [n, m])
    as the predictor gives them, for unscaled inputs ``x`` [n, 3]."""
    raw = model.predict_angles(x)
    logits = model.activation_logits(x)
    motors = [profile.motor(m) for m in model.motors]
    lo = np.array([m.min_deg for m in motors])
    hi = np.array([m.max_deg for m in motors])
    rest = np.array([m.rest_deg for m in motors])
    active = np.zeros(raw.shape, bool)
    for j, name in enumerate(model.activation_motors):
        active[:, model.motors.index(name)] = logits[:, j] > 0.0
    closing = np.array([name in model.activation_motors for name in model.motors])
    angles = np.clip(raw, lo, hi)
    angles = np.where(closing & ~active, rest, angles)
    return angles, active


# -- the sweep ---------------------------------------------------------------------------
@dataclass
class SweepResult:
    """Every architecture's predictions at every checkpoint, and the metrics from them.

    Axes: ``hidden`` (A sizes) x ``checkpoints`` (C iteration counts). ``test_*`` [A, C]
    score the source's split (trained on role train, tested on role test); ``cv_*`` [A, C]
    the leave-one-object-out folds (None without ``cv``). ``test_pred`` [C, A, n_test, m] are
    the raw regression angles (deg) on the test grasps.
    """

    hand: str
    kind: str
    hidden: list[int]
    checkpoints: list[int]
    motors: tuple[str, ...]
    optimizer: str
    seed: int
    test: GraspArrays
    test_pred: np.ndarray
    test_mse: np.ndarray
    test_apd: np.ndarray
    test_rpd: np.ndarray
    test_ad: np.ndarray
    cv_mse: np.ndarray | None = None
    cv_rpd: np.ndarray | None = None
    cv_ad: np.ndarray | None = None
    cv_folds: list[str] = field(default_factory=list)
    seconds: float = 0.0
    n_train: int = 0


MAX_SWEEP_BYTES = 2 * 2**30
"""Memory a sweep may take: more is refused in one line before training. An allowed but
huge request (``--iterations 1-1000000:1``: 93 GiB of recorded outputs) ended in numpy's
allocation traceback, or, a little smaller, in the kernel's OOM kill of a shared machine.
The source's sweep with ``--cv`` needs about 0.15 GiB."""


def sweep_bytes(
    n_rows: int, n_folds: int, hidden: Sequence[int], n_checkpoints: int, n_out: int
) -> int:
    """Memory a sweep holds at once (bytes): its outputs at every checkpoint in double, twice
    (scaled and in degrees), and the trainer's three float32 activation tensors."""
    n_arch, h_max = len(hidden), max(hidden)
    outputs = n_checkpoints * n_folds * n_arch * n_rows * n_out * 8
    trainer = 3 * n_folds * n_arch * n_rows * (h_max + 1) * 4
    return 2 * outputs + trainer


def check_sweep_size(
    train: GraspArrays,
    test: GraspArrays,
    *,
    hidden: Sequence[int],
    checkpoints: Sequence[int],
    cv: bool,
) -> None:
    """Refuse, in one line, a sweep that would need more than MAX_SWEEP_BYTES."""
    n_rows = len(train) + len(test)
    n_folds = 1 + (len(set(train.objects) | set(test.objects)) if cv else 0)
    need = sweep_bytes(n_rows, n_folds, hidden, len(set(checkpoints)), len(train.motors))
    if need > MAX_SWEEP_BYTES:
        raise HandctlError(
            f"a sweep of {len(hidden)} hidden size(s) x {len(set(checkpoints))} iteration "
            f"checkpoint(s) x {n_folds} fold(s) on {n_rows} grasps needs about "
            f"{need / 2**30:.3g} GiB of memory, more than the {MAX_SWEEP_BYTES / 2**30:g} GiB "
            "a sweep may take; give fewer --iterations checkpoints (a larger STEP) or --hidden "
            "sizes" + (", or leave out --cv" if cv else "")
        )


def check_sweep_data(train: GraspArrays, test: GraspArrays, *, db: str | None = None) -> None:
    """Refuse, in one line, a sweep with too few training grasps or no test grasps; ``db``
    names the store they came from (the user's --db or the default one) in the message."""
    check_training_set(train, what=f"{db}: the training set (role train)" if db else "training set")
    if len(test) == 0:
        raise HandctlError(
            f"the sweep needs test grasps (role 'test', the source's C22, S1, S6) for a "
            f"{train.kind} network; none are in {db or 'the data set'} (generate them with "
            "`handctl dataset generate`)"
        )


def sweep(
    train: GraspArrays,
    test: GraspArrays,
    profile: HandProfile,
    *,
    hidden: Sequence[int],
    checkpoints: Sequence[int],
    seed: int = 0,
    optimizer: str | None = None,
    learning_rate: float | None = None,
    cv: bool = False,
    progress: Callable[[float], None] | None = None,
) -> SweepResult:
    """Score every hidden size x checkpoint in one batched run (see the module docstring).

    Fold 0 trains on ``train`` and predicts ``test`` (the source's split). With ``cv``,
    one more fold per object of ``train`` + ``test`` trains on every other object and
    predicts that object's grasps; all folds run in the same batch.
    """
    import time

    from handctl.learn import metrics as mt

    t0 = time.perf_counter()
    check_sweep_data(train, test)
    check_sweep_size(train, test, hidden=hidden, checkpoints=checkpoints, cv=cv)
    opt = check_optimizer(optimizer or default_optimizer(train.kind))
    iterations = max(checkpoints)
    spans = mt.motor_spans(profile)
    n_train = len(train)
    x_all = np.concatenate([train.x, test.x])
    y_all = np.concatenate([train.y, test.y])
    objects = list(train.objects) + list(test.objects)
    masks = [np.arange(len(x_all)) < n_train]
    folds: list[str] = []
    if cv:
        folds = sorted(set(objects), key=objects.index)
        for obj in folds:
            masks.append(np.array([o != obj for o in objects]))
    xs, ys = [], []
    scalings = []
    for mk in masks:
        sc = Scaling.fit(x_all[mk], y_all[mk])
        scalings.append(sc)
        xs.append(sc.scale_x(x_all))
        ys.append(sc.scale_y(y_all))
    train_mask = np.stack(masks)
    run = fit_batched(
        np.stack(xs),
        np.stack(ys),
        train_mask,
        hidden,
        iterations,
        checkpoints=checkpoints,
        seed=seed,
        optimizer=opt,
        learning_rate=learning_rate,
        progress=progress,
    )
    # Back to degrees, fold by fold: [C, F, A, N, m].
    pred = np.empty_like(run.outputs)
    for f, sc in enumerate(scalings):
        pred[:, f] = sc.unscale_y(run.outputs[:, f])
    test_rows = ~masks[0]
    test_pred = pred[:, 0][:, :, test_rows]  # [C, A, n_test, m]
    y_test = y_all[test_rows]
    res = SweepResult(
        hand=profile.name,
        kind=train.kind,
        hidden=list(run.hidden),
        checkpoints=list(run.checkpoints),
        motors=train.motors,
        optimizer=opt,
        seed=seed,
        test=test,
        test_pred=test_pred,
        test_mse=mt.mse(test_pred, y_test).T,
        test_apd=mt.apd(test_pred, y_test).T,
        test_rpd=mt.rpd(test_pred, y_test, spans).T,
        test_ad=mt.ad(test_pred, y_test).T,
        cv_folds=folds,
        n_train=n_train,
    )
    if cv:
        # Each held-out grasp is predicted by the fold that left its object out.
        held = ~train_mask[1:]  # [F-1, N]; exactly one fold per row
        cv_pred = np.einsum("cfanm,fn->canm", pred[:, 1:], held.astype(np.float64))
        res.cv_mse = mt.mse(cv_pred, y_all).T
        res.cv_rpd = mt.rpd(cv_pred, y_all, spans).T
        res.cv_ad = mt.ad(cv_pred, y_all).T
    res.seconds = time.perf_counter() - t0
    return res


def leave_one_object_out(
    data: GraspArrays,
    profile: HandProfile,
    *,
    hidden: int,
    iterations: int,
    seed: int = 0,
    optimizer: str | None = None,
    learning_rate: float | None = None,
    activation_hidden: int = ACTIVATION_HIDDEN,
) -> dict[str, np.ndarray]:
    """Cross-validated predictions for one architecture, every object held out in turn
    (the folds batched): raw angles, final angles, and activity by the head and by margin,
    each [n, m], for the rows of ``data``."""
    objects = list(data.objects)
    folds = sorted(set(objects), key=objects.index)
    closing = closing_motors(profile)
    cols = [data.motors.index(m) for m in closing]
    masks, scalings = [], []
    for obj in folds:
        mk = np.array([o != obj for o in objects])
        masks.append(mk)
        scalings.append(Scaling.fit(data.x[mk], data.y[mk]))
    train_mask = np.stack(masks)
    xs = np.stack([sc.scale_x(data.x) for sc in scalings])
    ys = np.stack([sc.scale_y(data.y) for sc in scalings])
    labels = np.broadcast_to(
        data.active[:, cols].astype(np.float64), (len(folds), *data.active[:, cols].shape)
    )
    opt = check_optimizer(optimizer or default_optimizer(data.kind))
    reg = fit_batched(
        xs, ys, train_mask, [hidden], iterations, seed=seed, optimizer=opt,
        learning_rate=learning_rate,
    )  # fmt: skip
    head = fit_batched(
        xs, labels, train_mask, [activation_hidden], iterations, seed=seed + 1,
        optimizer=ACTIVATION_OPTIMIZER, loss="bce",
    )  # fmt: skip
    raw = np.zeros(data.y.shape)
    logits = np.zeros((len(data), len(cols)))
    for f, sc in enumerate(scalings):
        held = ~masks[f]
        raw[held] = sc.unscale_y(reg.outputs[-1, f, 0][held])
        logits[held] = head.outputs[-1, f, 0][held]
    head_active = np.zeros(data.y.shape, bool)
    head_active[:, cols] = logits > 0
    return {
        "raw": raw,
        "head_active": head_active,
        "margin_active": margin_activity(profile, raw, data.motors),
    }


# -- model files -------------------------------------------------------------------------
def save_model(model: GraspModel, path: str | Path) -> Path:
    """Write ``model`` to ``path`` (atomically; plain tensors, dicts, lists, str, numbers)."""
    from handctl.outfiles import atomic_write

    state = model.to_state()
    state["weights"] = {
        k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in state["weights"].items()
    }
    path = Path(path)
    with atomic_write(path) as tmp:
        torch.save(state, tmp)
    return path


def load_model(path: str | Path, profile: HandProfile | None = None) -> GraspModel:
    """Read a model file; with ``profile``, also refuse it for another hand.

    A missing, corrupt or foreign file raises :class:`ModelError` (one line).
    """
    if not str(path).strip():  # Path("") is ".": said "model file '.' is a directory"
        raise ModelError(
            f"model file {str(path)!r} is empty; give a .pt file (handctl train --out)"
        )
    path = Path(path)
    source = f"model file {str(path)!r}"
    if not path.exists():
        raise ModelError(f"{source} does not exist")
    if path.is_dir():
        raise ModelError(f"{source} is a directory, not a model file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a damaged or foreign file
        # Torch's own messages run to paragraphs of advice about weights_only; the first
        # sentence is the reason, and HANDCTL_DEBUG=1 shows the rest.
        first = " ".join(str(exc).split()).split(". ")[0][:120] or type(exc).__name__
        reason = "not a torch file" if first.startswith("Weights only load failed") else first
        if isinstance(exc, (KeyError, EOFError, pickle.UnpicklingError)):
            # A text or empty file read as a legacy pickle: KeyError '174812789' (its first
            # bytes taken as a pickle key) or a bare EOFError says nothing to a user.
            reason = "not a torch file" if path.stat().st_size else "an empty file"
        elif (isinstance(exc, OSError) and exc.errno == errno.EINVAL) or (
            "central directory" in first
        ):
            # A torch file cut short (a copy or download that stopped) fails seeking in its
            # zip index: "[Errno 22] Invalid argument" read as if the path were wrong.
            reason = "truncated or damaged torch file"
        raise ModelError(f"{source} is not a readable handctl model ({reason})") from None
    if isinstance(state, dict) and isinstance(state.get("weights"), dict):
        state = dict(state)
        weights = {}
        for k, v in state["weights"].items():
            if isinstance(v, torch.Tensor):
                # numpy has no bfloat16: .numpy() of one raised a TypeError traceback. A
                # complex tensor stays complex, for GraspModel.from_state to refuse by name.
                v = v.detach().cpu()
                v = (v if v.is_complex() else v.to(torch.float64)).numpy()
            weights[k] = v
        state["weights"] = weights
    model = GraspModel.from_state(state, source=source)
    if profile is not None:
        model.check_profile(profile, source=f"model {model.name} ({str(path)!r})")
    return model


__all__ = [
    "ACTIVATION_OPTIMIZER",
    "DEFAULT_OPTIMIZER",
    "DEFAULT_OPTIMIZERS",
    "LEARNING_RATES",
    "OPTIMIZERS",
    "BatchedRun",
    "ModelError",
    "SweepResult",
    "fit_batched",
    "init_weights",
    "leave_one_object_out",
    "load_model",
    "mlp_forward",
    "save_model",
    "sweep",
    "train_model",
]
