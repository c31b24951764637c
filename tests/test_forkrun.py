"""The CLI tests' runner (tests/forkrun.py) gives what a fresh ``python -m handctl`` gives."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests import forkrun
from tests.cli import _env as cli_env


def _env(tmp_path: Path, **extra: str) -> dict[str, str]:
    """The environment tests.cli.run gives a command run in ``tmp_path``."""
    return cli_env(tmp_path, extra)


@pytest.fixture(autouse=True)
def _forked(monkeypatch: pytest.MonkeyPatch) -> None:
    """These tests are of the fork itself, even in a run with HANDCTL_TEST_FRESH=1."""
    monkeypatch.delenv("HANDCTL_TEST_FRESH", raising=False)


def test_a_forked_command_prints_and_exits_as_a_fresh_one(tmp_path: Path) -> None:
    env = _env(tmp_path, COLUMNS="123")
    cases = (
        ["--version"],
        ["objects", "list", "--json"],
        ["grasp", "--object", "C22", "--height", "-1"],  # one line, exit 2
        ["grasp", "--no-such-option"],  # the parser's usage error
        ["profile", "show", "H2"],  # COLUMNS reaches the table's width
    )
    for args in cases:
        forked = forkrun.run_handctl(args, cwd=tmp_path, env=env, timeout=120)
        fresh = subprocess.run(
            [sys.executable, "-m", "handctl", *args],
            capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120,
        )  # fmt: skip
        assert (forked.returncode, forked.stdout, forked.stderr) == (
            fresh.returncode,
            fresh.stdout,
            fresh.stderr,
        ), args
    assert forkrun._zygote is not None and forkrun._zygote[0].poll() is None


def test_an_environment_only_a_fresh_start_reads_runs_fresh(tmp_path: Path) -> None:
    assert not forkrun._fresh_needed(_env(tmp_path, HANDCTL_DEBUG="1"))
    assert forkrun._fresh_needed(_env(tmp_path, PYTHONPATH=str(tmp_path)))
    assert forkrun._fresh_needed(_env(tmp_path, OMP_NUM_THREADS="1"))
    without = {k: v for k, v in _env(tmp_path).items() if k != "PATH"}
    assert not forkrun._fresh_needed(without)  # PATH is read when a program is looked up


def test_a_command_killed_for_its_timeout_is_reported_as_subprocess_does(tmp_path: Path) -> None:
    args = ["grasp", "--object", "C22", "--height", "2.5", "--hold", "30"]
    with pytest.raises(subprocess.TimeoutExpired):
        forkrun.run_handctl(args, cwd=tmp_path, env=_env(tmp_path), timeout=0.5)
    # the zygote survives its child's death and serves the next command
    again = forkrun.run_handctl(["--version"], cwd=tmp_path, env=_env(tmp_path), timeout=60)
    assert again.returncode == 0 and again.stdout.startswith("handctl ")
