"""kornia_fn.atomic: whole files or nothing, no overwrite unless asked, checks before the work."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from kornia_fn.atomic import atomic_output, atomic_outputs, check_output_path
from kornia_fn.errors import InputError, OutputPathError


def _listing(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def test_the_file_appears_whole_with_the_permissions_of_a_new_file(tmp_path: Path) -> None:
    out = tmp_path / "deep" / "er" / "result.txt"
    with atomic_output(out) as temporary:
        assert temporary.parent == out.parent and temporary.suffix == ".txt" and temporary != out
        temporary.write_text("payload")
        assert not out.exists()  # nothing at the path until the block ends
    assert out.read_text() == "payload"
    assert _listing(tmp_path) == ["deep", "deep/er", "deep/er/result.txt"]
    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    assert out.stat().st_mode & 0o777 == plain.stat().st_mode & 0o777


def test_an_existing_file_is_kept_unless_overwrite(tmp_path: Path) -> None:
    out = tmp_path / "result.txt"
    out.write_text("old")
    with pytest.raises(OutputPathError, match=r"result\.txt exists; pass --overwrite"):
        with atomic_output(out) as temporary:
            raise AssertionError("the block must not run")  # pragma: no cover
    assert out.read_text() == "old" and _listing(tmp_path) == ["result.txt"]
    with atomic_output(out, overwrite=True) as temporary:
        temporary.write_text("new")
    assert out.read_text() == "new" and _listing(tmp_path) == ["result.txt"]


@pytest.mark.parametrize("failure", [RuntimeError("the work failed"), KeyboardInterrupt()])
def test_a_failed_block_writes_nothing(tmp_path: Path, failure: BaseException) -> None:
    kept = tmp_path / "kept.txt"
    kept.write_text("old")
    new = tmp_path / "made" / "for" / "it.txt"
    with pytest.raises(type(failure)):
        with atomic_outputs([kept, new], overwrite=True) as temporaries:
            for temporary in temporaries:
                temporary.write_text("half")
            raise failure
    assert kept.read_text() == "old"
    assert _listing(tmp_path) == ["kept.txt"]  # no temporary file, no folder made for the new file


def test_bad_paths_fail_before_the_work(tmp_path: Path) -> None:
    (tmp_path / "a_file").write_text("x")
    with pytest.raises(OutputPathError, match="is a folder"):
        check_output_path(tmp_path)
    with pytest.raises(OutputPathError, match="a_file is a file, not a folder"):
        check_output_path(tmp_path / "a_file" / "below.txt")
    with pytest.raises(OutputPathError, match=r"unknown extension '\.xyz', use one of \['\.png'\]"):
        check_output_path(tmp_path / "x.xyz", suffixes={".png"})
    assert check_output_path(tmp_path / "X.PNG", suffixes={".png"}).name == "X.PNG"
    assert issubclass(OutputPathError, InputError) and issubclass(OutputPathError, ValueError)


def test_a_read_only_folder_is_refused(tmp_path: Path, monkeypatch) -> None:
    folder = tmp_path / "read-only"
    folder.mkdir()
    folder.chmod(0o500)
    if os.geteuid() == 0:  # root may write anywhere: let the permission check see what a user would
        real_access = os.access
        monkeypatch.setattr(os, "access", lambda path, mode: False if Path(path) == folder else real_access(path, mode))
    try:
        with pytest.raises(OutputPathError, match="no write permission"):
            check_output_path(folder / "sub" / "x.txt")
    finally:
        folder.chmod(0o700)


def test_a_file_that_appears_meanwhile_is_not_replaced(tmp_path: Path) -> None:
    out = tmp_path / "race.txt"
    with pytest.raises(OutputPathError, match="appeared while the result was being computed"):
        with atomic_output(out) as temporary:
            temporary.write_text("mine")
            out.write_text("theirs")
    assert out.read_text() == "theirs" and _listing(tmp_path) == ["race.txt"]


def test_the_file_and_its_folder_are_synced(tmp_path: Path, monkeypatch) -> None:
    synced = []
    real_fsync = os.fsync

    def record(descriptor: int) -> None:
        synced.append(Path(os.readlink(f"/proc/self/fd/{descriptor}")))
        real_fsync(descriptor)

    if not Path("/proc/self/fd").is_dir():
        pytest.skip("needs /proc to name the synced descriptors")
    monkeypatch.setattr(os, "fsync", record)
    out = tmp_path / "synced.txt"
    with atomic_output(out) as temporary:
        temporary.write_text("x")
    assert synced[0].name.endswith(".partial.txt") and synced[0].parent == tmp_path
    assert synced[-1] == tmp_path


def test_an_output_that_is_an_input_is_refused_under_any_spelling(tmp_path: Path) -> None:
    source = tmp_path / "run" / "last.ckpt"
    source.parent.mkdir()
    source.write_bytes(b"resumable")
    (tmp_path / "link.ckpt").symlink_to(source)
    os.link(source, tmp_path / "hard.ckpt")
    spellings = (source, tmp_path / "run" / ".." / "run" / "last.ckpt", tmp_path / "link.ckpt", tmp_path / "hard.ckpt")
    for spelling in spellings:
        with pytest.raises(OutputPathError, match=r"is the input .*last\.ckpt: writing it would replace"):
            check_output_path(spelling, overwrite=True, inputs=[source])
    with pytest.raises(OutputPathError, match="is the input"):  # the input given through the link
        check_output_path(source, overwrite=True, inputs=[tmp_path / "link.ckpt"])
    assert source.read_bytes() == b"resumable"
    other = tmp_path / "other.ckpt"
    other.write_bytes(b"x")
    assert check_output_path(other, overwrite=True, inputs=[source, tmp_path / "missing"]) == other
    assert check_output_path(tmp_path / "new.pt", inputs=[source]) == tmp_path / "new.pt"
