"""Plugin discovery: hand backends and input modalities found through entry points.

Two entry-point groups, read with :mod:`importlib.metadata` (the standard library does what
pluggy's loader does for us here, and handctl needs no hook calling):

``handctl.backends``
    ``name = "package.module:factory"``, where ``factory(profile, options)`` returns an
    unopened :class:`~handctl.hardware.base.HandBackend` (see :class:`BackendOptions`).
``handctl.modalities``
    ``name = "package.module:ModalityClass"``, a subclass of
    :class:`handctl.modality.Modality`.

handctl's own backends are registered in its own ``pyproject.toml`` in the same groups, and
the first-party modalities in ``plugins/`` are separate distributions: nothing is special-
cased. ``HANDCTL_DISABLE_PLUGIN_AUTOLOAD=1`` keeps only the entry points of the ``handctl``
distribution itself (as pytest's ``PYTEST_DISABLE_PLUGIN_AUTOLOAD`` keeps its built-ins).

A plugin that fails to import, or whose object is not of the kind its group promises, is
reported (``handctl plugins list`` shows the error as its status) and skipped: a broken
third-party package never stops the CLI.
"""

from __future__ import annotations

import contextlib
import functools
import os
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from importlib import metadata
from typing import TYPE_CHECKING, Any

from handctl.errors import HandctlError

if TYPE_CHECKING:
    from handctl.hardware.base import HandBackend
    from handctl.profile import HandProfile

BACKEND_GROUP = "handctl.backends"
MODALITY_GROUP = "handctl.modalities"
GROUPS = {"backend": BACKEND_GROUP, "modality": MODALITY_GROUP}
AUTOLOAD_ENV = "HANDCTL_DISABLE_PLUGIN_AUTOLOAD"
HOST_DISTRIBUTION = "handctl"


@dataclass(frozen=True)
class BackendOptions:
    """What a user may say about the hand to connect to; each backend takes what it needs.

    ``port`` is a device path or a pyserial URL (``socket://host:port``, ``loop://``);
    ``protocol`` names the wire protocol of a serial hand; ``baudrate`` in bit/s; ``extra``
    carries backend-specific settings from plan files or plugin options.
    """

    seed: int = 0
    gui: bool = False
    port: str | None = None
    protocol: str | None = None
    baudrate: int = 115200
    calibration: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def refuse_unknown_options(backend: str, given: Iterable[str], takes: Iterable[str]) -> None:
    """One line naming the first of the ``given`` ``--backend-option`` keys that
    ``backend`` does not take (``takes``): a misspelt one (``reply_timout_ms``) did nothing,
    without a word."""
    allowed = tuple(takes)
    unknown = sorted(k for k in given if k not in allowed)
    if unknown:
        raise HandctlError(
            f"backend option {unknown[0]!r}: backend {backend!r} does not take it; allowed: "
            + (", ".join(allowed) or "none")
        )


BackendFactory = Callable[["HandProfile", BackendOptions], "HandBackend"]


@dataclass
class PluginInfo:
    """One entry point as found: where it comes from and whether it loaded.

    ``status`` is ``"ok"`` or the one-line reason it was skipped.
    """

    name: str
    kind: str
    distribution: str
    version: str
    value: str
    status: str = "ok"
    obj: Any = field(default=None, repr=False)

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "kind": self.kind,
            "distribution": self.distribution,
            "version": self.version,
            "status": self.status,
        }


_cache: dict[str, list[PluginInfo]] = {}


def autoload_enabled() -> bool:
    """False when ``HANDCTL_DISABLE_PLUGIN_AUTOLOAD`` is set to anything but empty/0."""
    return os.environ.get(AUTOLOAD_ENV, "").strip() in ("", "0")


def clear_cache() -> None:
    """Forget what was discovered (tests that install or break a plugin call this)."""
    _cache.clear()


def discover(kind: str) -> list[PluginInfo]:
    """Every entry point of ``kind`` ("backend" or "modality"), loaded, in name order.

    Loading is done once per process and cached; a failing entry point is kept with its
    error as ``status`` and ``obj`` None.
    """
    if kind not in GROUPS:
        raise ValueError(f"unknown plugin kind {kind!r}")
    if kind in _cache:
        return _cache[kind]
    found: dict[str, PluginInfo] = {}

    def host_first(ep: metadata.EntryPoint) -> bool:
        # handctl's own entry points first: a third party's `sim` must not take the name of
        # the simulated hand (sys.path order decided which came first, and a broken one left
        # no `sim` at all); it is the one reported as the duplicate.
        return ep.dist is None or _canonical(ep.dist.name) != HOST_DISTRIBUTION

    for ep in sorted(metadata.entry_points(group=GROUPS[kind]), key=host_first):
        dist = ep.dist.name if ep.dist is not None else "?"
        version = ep.dist.version if ep.dist is not None else "?"
        if not autoload_enabled() and _canonical(dist) != HOST_DISTRIBUTION:
            continue
        info = PluginInfo(ep.name, kind, dist, version, ep.value)
        if ep.name in found:
            # Two distributions claim one name: keep the first (handctl's own, else the
            # first on sys.path), report the second.
            info.status = f"name {ep.name!r} already taken by {found[ep.name].distribution}"
            found[f"{ep.name} ({dist})"] = info
            continue
        try:
            obj = ep.load()
            _check_kind(kind, obj)
        except (Exception, SystemExit) as exc:  # a plugin's import may raise (or exit): report
            info.status = one_line(exc)
        else:
            info.obj = obj
        found[ep.name] = info
    _cache[kind] = sorted(found.values(), key=lambda p: (p.name, p.distribution))
    return _cache[kind]


def mark_broken(kind: str, name: str, exc: BaseException, where: str = "") -> None:
    """Record that plugin ``name`` failed after loading (``where``: e.g. ``commands()``): it is
    listed with the error and no longer offered, like one that failed to import."""
    for info in discover(kind):
        if info.name == name and info.status == "ok":
            info.status = f"{where}: {one_line(exc)}" if where else one_line(exc)
            info.obj = None


def available(kind: str) -> dict[str, Any]:
    """Name -> loaded object for the entry points of ``kind`` that loaded."""
    return {p.name: p.obj for p in discover(kind) if p.status == "ok"}


def backend_factory(name: str) -> BackendFactory:
    """The factory of backend ``name``; HandctlError naming the allowed ones otherwise.

    What it makes is checked before anyone can open it (:func:`check_guarded`): a plugin
    backend that would let commands reach its motors around the profile's safety guard is
    one HandctlError naming it, whoever asked for it (``open_backend``, a batch run).
    """
    factory = _lookup("backend", name)
    key = name.strip().lower()

    @functools.wraps(factory)
    def guarded(profile: HandProfile, options: BackendOptions) -> HandBackend:
        backend = factory(profile, options)
        check_guarded(key, backend, profile)
        return backend

    return guarded


# Where HandBackend runs the safety guard: a plugin class overriding one of these would send
# commands (or ramp, or skip the stall watch) without it.
GUARDED_METHODS = ("command", "step")


def check_guarded(name: str, backend: object, profile: HandProfile) -> None:
    """Refuse (HandctlError naming backend ``name``) a made backend whose commands could
    reach a motor around the safety guard of ``profile``, the hand the host asked for: not a
    :class:`~handctl.hardware.base.HandBackend`; a plugin class overriding ``command`` or
    ``step`` (where the guard runs); or a guard other than the profile's own (a backend made
    on another profile, with wider joint ranges or a higher torque cut-off, with calibrate
    jog's wider ranges, or a replaced ``safety``). handctl's own classes may refine these
    methods (the serial hand's ``open`` and ``reset`` report a silent board), and ``calibrate
    jog`` makes its serial hand directly, not through a factory."""
    from handctl.hardware.base import HandBackend
    from handctl.hardware.safety import SafetyGuard
    from handctl.units import lbin_to_nm

    label = describe("backend", name=name)
    if not isinstance(backend, HandBackend):
        raise HandctlError(
            f"{label}: its factory returned {type(backend).__name__}, not a "
            "handctl.hardware.base.HandBackend (see docs/plugins.md)"
        )
    plugin_modules = _plugin_modules(backend)
    for method in GUARDED_METHODS:
        owner = next(c for c in type(backend).__mro__ if method in vars(c))
        if owner.__module__ in plugin_modules:
            raise HandctlError(
                f"{label} overrides HandBackend.{method}(), where the safety guard runs: "
                "implement _send and _step instead (docs/plugins.md, 'The safety guarantee')"
            )
    guard = getattr(backend, "safety", None)
    limits = {m.name: (m.min_deg, m.max_deg) for m in profile.motors}
    if (
        type(guard) is not SafetyGuard
        or guard.profile != profile
        or guard.limits != limits
        or guard.cutoff_nm != lbin_to_nm(profile.safety.torque_cutoff_lbin)
        or backend.profile != profile
    ):
        raise HandctlError(
            f"{label} does not guard its motors with hand {profile.name}'s safety limits "
            "(it was made on another profile, or changed its safety guard): pass the "
            "factory's profile to HandBackend.__init__ unchanged (docs/plugins.md)"
        )


def modality_class(name: str) -> Any:
    """The :class:`~handctl.modality.Modality` subclass registered as ``name``."""
    return _lookup("modality", name)


def open_backend(
    name: str,
    profile: HandProfile,
    options: BackendOptions | None = None,
    *,
    before_open: Callable[[HandBackend], object] | None = None,
) -> HandBackend:
    """Make backend ``name`` for ``profile`` and open it (the caller closes it).

    ``before_open`` checks the made backend before it opens (what it can do: a snapshot);
    a backend touches nothing until opened, so a refusal there leaves nothing behind.

    A third-party backend whose factory or ``open()`` raises anything but a HandctlError (a
    record file it cannot write, a device library's own exception) is one HandctlError naming
    the backend, its distribution and the error, as a failing modality is: the user learns
    which plugin to blame instead of reading a traceback (``HANDCTL_DEBUG=1`` shows it).
    handctl's own backends keep their tracebacks: an exception there is handctl's bug.
    """
    factory = backend_factory(name)
    key = name.strip().lower()
    try:
        backend = factory(profile, options or BackendOptions())
        if before_open is not None:
            before_open(backend)
        try:
            backend.open()
            # open() runs the plugin's _open: a guard it changed there is refused too.
            check_guarded(key, backend, profile)
        except BaseException:
            backend.close()  # whatever the backend opened before failing (safe if nothing)
            raise
    except HandctlError:
        raise
    except Exception as exc:
        info = next(p for p in discover("backend") if p.name == key)
        if _canonical(info.distribution) == HOST_DISTRIBUTION:
            raise
        # Named as a failure mid-session names it (backend_failures), by the one helper.
        raise HandctlError(
            f"{describe('backend', name=key)} failed to open: {one_line(exc)}"
        ) from exc
    return backend


def describe(kind: str, obj: Any = None, *, name: str | None = None) -> str:
    """How a message names plugin ``obj`` (or the one registered as ``name``): ``modality
    'probe' (from handctl-probe 0.3.1)``; without its distribution when it was not found
    through an entry point (a class a program or test runs itself). Every message about an
    installed plugin (a backend or a modality, handctl's own too) names it through this, so
    the user reads one form: its options, its failures, what it cannot do."""
    for info in discover(kind):
        if (obj is not None and info.obj is obj) or (name is not None and info.name == name):
            return f"{kind} {info.name!r} (from {info.distribution} {info.version})"
    shown = name if name is not None else getattr(obj, "name", None) or repr(obj)
    return f"{kind} {shown!r}"


@contextlib.contextmanager
def backend_failures(name: str, backend: HandBackend, when: str) -> Iterator[None]:
    """Within (code that commands and steps ``backend``, opened as ``name``): an exception
    whose traceback runs through a plugin backend's own code is one HandctlError naming the
    backend and its distribution (``backend 'x' (from D V) failed <when>: ...``), whoever
    called it; an OSError from handctl's own backends is the link to the hand lost (a serial
    hand unplugged, its watchdog tripped: HandLinkError). Anything else is handctl's own bug
    and keeps its traceback. A HandctlError passes unchanged."""
    try:
        yield
    except HandctlError:
        raise
    except Exception as exc:
        if _raised_in(exc, _plugin_modules(backend)):
            raise HandctlError(
                f"{describe('backend', name=name)} failed {when}: {one_line(exc)}"
            ) from exc
        if isinstance(exc, OSError) and _raised_under(exc, "handctl.hardware"):
            # A serial hand unplugged, its port gone; an OSError elsewhere (a snapshot that
            # could not be written) is not the hand, and keeps its own report.
            raise HandctlError(f"lost the hand {when}: {exc}") from exc
        raise


def _plugin_modules(backend: HandBackend) -> set[str]:
    """The modules of the backend's classes that are not handctl's own (nor the standard
    library's ABC machinery): where a plugin backend's code lives."""
    return {
        module
        for cls in type(backend).__mro__
        if (module := cls.__module__) not in ("builtins", "abc")
        and module != HOST_DISTRIBUTION
        and not module.startswith(HOST_DISTRIBUTION + ".")
    }


def _raised_under(exc: BaseException, package: str) -> bool:
    """Whether a frame of ``exc``'s traceback runs code of ``package`` or a module in it."""
    tb = exc.__traceback__
    while tb is not None:
        name = tb.tb_frame.f_globals.get("__name__") or ""
        if name == package or name.startswith(package + "."):
            return True
        tb = tb.tb_next
    return False


def _raised_in(exc: BaseException, modules: set[str]) -> bool:
    """Whether a frame of ``exc``'s traceback runs code of one of ``modules``."""
    tb = exc.__traceback__
    while tb is not None:
        if tb.tb_frame.f_globals.get("__name__") in modules:
            return True
        tb = tb.tb_next
    return False


def _lookup(kind: str, name: str) -> Any:
    key = name.strip().lower()
    infos = {p.name: p for p in discover(kind)}
    info = infos.get(key)
    if info is not None and info.status == "ok":
        return info.obj
    allowed = ", ".join(sorted(n for n, p in infos.items() if p.status == "ok")) or "none"
    if info is not None:
        raise HandctlError(
            f"{describe(kind, name=key)} is installed but broken ({info.status}); "
            f"working: {allowed}"
        )
    # An installed plugin is "unknown" with autoload off: say why, or it looks uninstalled.
    why = "" if autoload_enabled() else f" ({AUTOLOAD_ENV} is set: only handctl's own plugins load)"
    raise HandctlError(f"unknown {kind} {name!r}; allowed: {allowed}{why}")


def _check_kind(kind: str, obj: Any) -> None:
    if kind == "modality":
        from handctl.modality import Modality, ModalityOption

        if not (isinstance(obj, type) and issubclass(obj, Modality)):
            raise TypeError(f"{obj!r} is not a handctl.modality.Modality subclass")
        # Caught here, each was a traceback when the modality ran (or was shown), not a status.
        missing = sorted(getattr(obj, "__abstractmethods__", ()))
        if missing:
            raise TypeError(f"{obj.__name__} does not implement {', '.join(missing)}")
        specs = obj.option_specs
        if specs is not None:
            if not isinstance(specs, Mapping):
                raise TypeError(f"{obj.__name__}.option_specs is not a dict of ModalityOption")
            for key, spec in specs.items():
                if not (isinstance(key, str) and isinstance(spec, ModalityOption)):
                    raise TypeError(
                        f"{obj.__name__}.option_specs[{key!r}] is {spec!r}, not a ModalityOption"
                    )
    elif not callable(obj):
        raise TypeError(f"{obj!r} is not callable (a backend factory)")


def _canonical(dist: str) -> str:
    return dist.lower().replace("_", "-").replace(".", "-")


def one_line(exc: BaseException) -> str:
    """``Type: message`` of ``exc`` on one line (a plugin's error in a one-line message)."""
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
