"""Output files: a write the system refuses is one line naming the file, nothing half-way."""

from __future__ import annotations

import errno
from pathlib import Path

import pytest

from handctl.errors import HandctlError
from handctl.outfiles import atomic_write


def test_a_write_the_disk_refuses_is_one_error_naming_the_file(tmp_path: Path) -> None:
    """A full disk while a result is written (ENOSPC from the write) was an OSError that
    `grasp` reported as "lost the hand during the grasp" (or a traceback elsewhere): it is a
    HandctlError naming the file, the old file is kept and no temporary file is left."""
    out = tmp_path / "trace.png"
    out.write_bytes(b"old")
    refused = pytest.raises(HandctlError, match=r"cannot write '.*trace\.png': No space left")
    with refused, atomic_write(out) as tmp:
        tmp.write_bytes(b"new, half")
        raise OSError(errno.ENOSPC, "No space left on device")
    assert out.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["trace.png"]


def test_a_folder_that_cannot_be_written_is_one_error(read_only_dir: Path) -> None:
    from tests.media import make_read_only

    make_read_only(read_only_dir)
    refused = pytest.raises(HandctlError, match=r"cannot write .*: (Read-only|Permission)")
    with refused, atomic_write(read_only_dir / "x.png") as tmp:
        tmp.write_bytes(b"never")


def test_an_oserror_outside_the_hardware_is_not_the_hand_lost() -> None:
    """backend_failures called every OSError "lost the hand"; only one raised in handctl's
    own backends (a serial port gone) is, anything else keeps its own report."""
    from handctl.plugins import backend_failures

    kept = pytest.raises(OSError, match="unrelated")
    with kept, backend_failures("sim", object(), "during the grasp"):  # type: ignore[arg-type]
        raise OSError("unrelated")


def test_an_output_under_a_file_says_the_file_is_no_directory(tmp_path: Path) -> None:
    """--trace g.sqlite/trace.png, the parent a file: it said "directory 'g.sqlite' does not
    exist", though it does, as a file."""
    from handctl.outfiles import check_output_path

    (tmp_path / "g.sqlite").write_bytes(b"")
    where = tmp_path / "g.sqlite" / "trace.png"
    with pytest.raises(HandctlError) as refused:
        check_output_path(where, (".png",), what="--trace")
    assert str(refused.value) == f"--trace '{where}': '{where.parent}' is a file, not a directory"


def test_replacing_a_file_keeps_its_permissions(tmp_path: Path) -> None:
    """Replacing a user's 0600 file gave it the umask's 0644: anyone could read what the
    user had made private. An existing file keeps its mode; a new one gets a plain open()'s."""
    import os

    kept, new = tmp_path / "private.csv", tmp_path / "new.csv"
    kept.write_text("old")
    kept.chmod(0o600)
    umask = os.umask(0o022)
    try:
        for out in (kept, new):
            with atomic_write(out) as tmp:
                tmp.write_text("new")
    finally:
        os.umask(umask)
    assert kept.read_text() == "new"
    assert kept.stat().st_mode & 0o777 == 0o600
    assert new.stat().st_mode & 0o777 == 0o644


def test_the_file_is_on_disk_before_it_takes_the_name(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Nothing was fsynced before the rename, so a power cut could leave an empty file
    under the final name: the temporary file is synced before os.replace, its folder after."""
    import os
    import stat

    events: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        events.append("fsync dir" if stat.S_ISDIR(os.fstat(fd).st_mode) else "fsync file")
        real_fsync(fd)

    def replace(src: str | Path, dst: str | Path) -> None:
        events.append("replace")
        real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    with atomic_write(tmp_path / "x.csv") as tmp:
        tmp.write_text("rows")
    assert events == ["fsync file", "replace", "fsync dir"]
    assert (tmp_path / "x.csv").read_text() == "rows"
