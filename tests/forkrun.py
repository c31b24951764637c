"""``python -m handctl ARGS`` as a fork of a warm interpreter, for the CLI tests.

Most CLI tests run a command as a user runs it, in a process of its own: its exit code, its
stdout and its stderr are what the test checks. A fresh interpreter spends most of a short
command's time importing third-party libraries (torch alone takes about 1.3 s of a 2.5 s
``predict``), and the suite runs a few hundred such commands. So each pytest worker keeps one
*zygote*: a plain interpreter (never pytest's) that has imported those libraries and nothing
of handctl, and forks a child per command. The child takes the test's stdin, stdout and
stderr file descriptors, working directory and environment, then runs handctl exactly as
``python -m handctl`` does (``runpy``), so every handctl module, plugin discovery included,
is imported fresh under the test's environment.

What a fork cannot give is redone or avoided:

* an environment that changes interpreter start-up (``PYTHONPATH``, ``PYTHONHASHSEED``, any
  ``PYTHON*``, ``LD_*``, or a thread-count variable the preloaded libraries read when they
  load) runs in a fresh interpreter instead;
* ``.pth`` files installed since the zygote started are read again in the child;
* numpy's and torch's global generators are reseeded from the OS in the child (Python's
  ``random`` reseeds itself after a fork), so unseeded runs differ as fresh ones do.

``HANDCTL_TEST_FRESH=1`` runs every command in a fresh interpreter (to check that a failure
is not the zygote's doing).
"""

from __future__ import annotations

import atexit
import contextlib
import json
import locale
import os
import selectors
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import NoReturn

# Imported once by the zygote: the libraries handctl loads lazily and that dominate a short
# command's start-up. Never a handctl module: handctl.cli.app discovers plugins when it is
# imported, which depends on each test's environment.
PRELOAD = (
    "numpy",
    "scipy.signal",
    "torch",
    "sklearn.svm",
    "sklearn.neighbors",
    "sklearn.neural_network",
    "sklearn.model_selection",
    "matplotlib",
    "typer",
    "rich.console",
    "pydantic",
    "serial",
)

# Environment read when the interpreter or a preloaded library starts, not later.
_STARTUP_PREFIXES = ("PYTHON", "LD_", "OMP_", "MKL_", "OPENBLAS_", "TORCH_", "MPL", "KMP_")

_ZYGOTE = "import sys; from tests.forkrun import serve; serve(*sys.argv[1:])"


def serve(path: str, preload: str, root: str) -> None:
    """The zygote's loop: import ``preload`` (comma-separated modules), listen on the Unix
    socket ``path`` and fork a child per connection; exit when the pytest worker is gone.
    ``root``, the repository, was put first on ``PYTHONPATH`` to import this module; a
    fresh ``python -m handctl`` would not have it on ``sys.path``."""
    import importlib

    sys.path.remove(root)

    for name in preload.split(","):
        with contextlib.suppress(Exception):  # a library missing here is imported fresh
            importlib.import_module(name)
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    srv.bind(path)
    srv.listen(64)
    srv.settimeout(1.0)
    parent = os.getppid()
    sys.stdout.write("ready\n")
    sys.stdout.flush()
    while True:
        with contextlib.suppress(ChildProcessError):
            while os.waitpid(-1, os.WNOHANG)[0]:  # reap the children that have ended
                pass
        if os.getppid() != parent:
            os._exit(0)
        try:
            conn, _ = srv.accept()
        except TimeoutError:
            continue
        if os.fork() == 0:
            srv.close()
            _child(conn)
        conn.close()


_lock = threading.Lock()
_zygote: tuple[subprocess.Popen[str], str] | None = None


def _start_zygote() -> str | None:
    """The socket path of this process's zygote, started on first use (None if it fails)."""
    global _zygote
    with _lock:
        if _zygote is not None and _zygote[0].poll() is None:
            return _zygote[1]
        folder = tempfile.mkdtemp(prefix="handctl-zygote-")
        path = os.path.join(folder, "sock")
        root = str(Path(__file__).resolve().parents[1])
        env = {k: v for k, v in os.environ.items() if k != "HANDCTL_DEBUG"}
        # The repository for tests.forkrun only: serve() takes it off sys.path again.
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [root, env.get("PYTHONPATH")]))
        proc = subprocess.Popen(
            [sys.executable, "-c", _ZYGOTE, path, ",".join(PRELOAD), root],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            cwd=root,
            env=env,
        )
        assert proc.stdout is not None
        if proc.stdout.readline().strip() != "ready":
            proc.kill()
            return None
        _zygote = (proc, path)
        atexit.register(_stop_zygote, proc, folder)
        return path


def _stop_zygote(proc: subprocess.Popen[str], folder: str) -> None:
    """At the worker's exit: the zygote killed and its socket's folder removed."""
    import shutil

    proc.kill()
    proc.wait(timeout=30)
    shutil.rmtree(folder, ignore_errors=True)


def _fresh_needed(env: dict[str, str]) -> bool:
    """Whether ``env`` differs from the zygote's in what only a fresh start reads."""
    if os.environ.get("HANDCTL_TEST_FRESH") == "1":
        return True
    keys = {k for k in (*env, *os.environ) if k.startswith(_STARTUP_PREFIXES)}
    return any(env.get(k) != os.environ.get(k) for k in keys)


def run_handctl(
    args: list[str], *, cwd: Path | None, env: dict[str, str], timeout: float
) -> subprocess.CompletedProcess[str]:
    """``python -m handctl *args`` with output captured as text, like ``subprocess.run(...,
    capture_output=True, text=True, cwd=cwd, env=env, timeout=timeout)``."""
    argv = [sys.executable, "-m", "handctl", *args]
    path = None if _fresh_needed(env) else _start_zygote()
    if path is None:
        return subprocess.run(
            argv, capture_output=True, text=True, cwd=cwd, env=env, timeout=timeout
        )
    out_r, out_w = os.pipe()
    err_r, err_w = os.pipe()
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.connect(path)
        request = json.dumps(
            {"args": list(args), "cwd": str(cwd or os.getcwd()), "env": env}
        ).encode()
        socket.send_fds(sock, [struct.pack("!I", len(request)) + request], [0, out_w, err_w])
    finally:
        os.close(out_w)
        os.close(err_w)
    return _collect(sock, out_r, err_r, argv, timeout)


def _collect(
    sock: socket.socket, out_r: int, err_r: int, argv: list[str], timeout: float
) -> subprocess.CompletedProcess[str]:
    """Read the child's output to its end and its exit status, as ``communicate`` does."""
    chunks: dict[int, list[bytes]] = {out_r: [], err_r: []}
    status = b""
    deadline = time.monotonic() + timeout
    with selectors.DefaultSelector() as sel:
        for fd in (out_r, err_r):
            sel.register(fd, selectors.EVENT_READ)
        sel.register(sock, selectors.EVENT_READ)
        open_fds = 3
        pid = None
        while open_fds:
            left = deadline - time.monotonic()
            if left <= 0:
                if pid is not None:
                    os.kill(pid, signal.SIGKILL)
                for fd in (out_r, err_r):
                    os.close(fd)
                sock.close()
                raise subprocess.TimeoutExpired(argv, timeout)
            for key, _ in sel.select(left):
                if key.fileobj is sock:
                    data = sock.recv(64)
                    if not data:
                        sel.unregister(sock)
                        open_fds -= 1
                        continue
                    status += data
                    if pid is None and len(status) >= 4:
                        pid = struct.unpack("!i", status[:4])[0]
                    continue
                fd = key.fd
                data = os.read(fd, 65536)
                if data:
                    chunks[fd].append(data)
                else:
                    sel.unregister(fd)
                    os.close(fd)
                    open_fds -= 1
    sock.close()
    # No status: it died of a signal before saying (the zygote reaps it: which is unknown).
    code = struct.unpack("!i", status[4:8])[0] if len(status) >= 8 else -signal.SIGKILL
    encoding = locale.getpreferredencoding(False)
    stdout, stderr = (_text(b"".join(chunks[fd]), encoding) for fd in (out_r, err_r))
    return subprocess.CompletedProcess(argv, code, stdout, stderr)


def _text(data: bytes, encoding: str) -> str:
    """``data`` decoded as ``text=True`` decodes it (universal newlines)."""
    return data.decode(encoding).replace("\r\n", "\n").replace("\r", "\n")


def _child(conn: socket.socket) -> NoReturn:
    """In the forked child: take the request's descriptors, directory and environment, run
    ``python -m handctl`` and send the exit status. Never returns."""
    code = 1
    try:
        header, fds, _, _ = socket.recv_fds(conn, 4, 3)
        size = struct.unpack("!I", header)[0]
        body = b""
        while len(body) < size:
            part = conn.recv(size - len(body))
            if not part:
                os._exit(1)
            body += part
        request = json.loads(body)
        for target, fd in zip((0, 1, 2), fds, strict=True):
            os.dup2(fd, target)
            os.close(fd)
        conn.sendall(struct.pack("!i", os.getpid()))
        code = _run_module(request["args"], request["cwd"], request["env"])
    finally:
        try:
            conn.sendall(struct.pack("!i", code))
        finally:
            os._exit(code)


def _run_module(args: list[str], cwd: str, env: dict[str, str]) -> int:
    """``python -m handctl *args`` in this process; its exit status."""
    import runpy
    import site
    import traceback

    os.chdir(cwd)
    os.environ.clear()
    os.environ.update(env)
    sys.path[0] = cwd  # as -m puts the working directory first
    for folder in site.getsitepackages():  # .pth files installed since the zygote started
        site.addsitedir(folder)
    _reseed()
    sys.argv = ["-m", *args]
    code = 0
    try:
        try:
            runpy.run_module("handctl", run_name="__main__", alter_sys=True)
        except SystemExit as exc:
            code = _exit_code(exc)
        except KeyboardInterrupt:
            traceback.print_exc()
            _flush()
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            os.kill(os.getpid(), signal.SIGINT)
        except BaseException:
            traceback.print_exc()
            code = 1
        _finalize()
    finally:
        _flush()
    return code


def _finalize() -> None:
    """What the interpreter does at the end of a fresh ``python -m handctl`` before it tears
    its modules down, in its order: wait for non-daemon threads and run threading's exit
    hooks (a ProcessPoolExecutor's shutdown: without it, its workers' semaphores were left to
    the resource tracker, which warned on stderr), then the atexit handlers. The module
    teardown is skipped (os._exit): it would unload the preloaded libraries, about a second."""
    threading._shutdown()  # type: ignore[attr-defined]
    atexit._run_exitfuncs()


def _exit_code(exc: SystemExit) -> int:
    """The process status ``sys.exit(value)`` gives: None 0, an int modulo 256, anything
    else printed on stderr and 1."""
    if exc.code is None:
        return 0
    if isinstance(exc.code, int):
        return exc.code & 0xFF
    print(exc.code, file=sys.stderr)
    return 1


def _reseed() -> None:
    """Fresh seeds for the global generators a fork would share with its siblings."""
    numpy = sys.modules.get("numpy")
    if numpy is not None:
        numpy.random.seed()
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.seed()


def _flush() -> None:
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):  # a closed or broken stream: nothing to save
            stream.flush()
