"""The folder of a ``kornia-fn reconstruct`` run (``--out``): what it holds, its state, its lock, and the checks
that keep a rerun honest.

``OUT/reconstruct.json`` holds the settings that decide the database and the mapper's last run; ``OUT/features.pt``
every image's features with its file's SHA-256; ``OUT/.reconstruct.lock`` is held for a run's whole length. A rerun
resumes only a folder of its own settings and of unchanged images; anything else is refused, naming it, before a
file is touched (``--overwrite`` starts afresh).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = ["FEATURES_FILE", "LOCK_FILE", "OUTPUTS", "PICTURE_FILE", "STATE_FILE", "ReconstructError",
           "check_out_can_be_made", "file_sha256", "locked", "make_out", "open_database", "open_state",
           "refuse_changed_images", "refuse_foreign_outputs", "remove_outputs", "remove_path", "write_state"]

#: What ``OUT`` holds for a rerun: the settings and progress, the features of every image.
STATE_FILE, FEATURES_FILE = "reconstruct.json", "features.pt"
#: The picture of the registered cameras (:func:`kornia_fn.sfm.pictures.draw_cameras`).
PICTURE_FILE = "cameras.png"
#: Every file a run writes into ``OUT`` (``--overwrite`` removes them; COLMAP's SQLite adds -wal / -shm files).
OUTPUTS = ("database.db", "database.db-wal", "database.db-shm", STATE_FILE, FEATURES_FILE, "summary.json",
           "pairs.txt", "sparse", ".sparse.new", PICTURE_FILE)
#: The file in ``OUT`` a run holds an exclusive lock on (``fcntl``), so that two runs never write one ``OUT``.
LOCK_FILE = ".reconstruct.lock"
_FORMAT = "kornia-fn reconstruct"


class ReconstructError(SystemExit):
    """A user error of ``kornia-fn reconstruct`` (a missing folder, an existing database, ...): exits with it."""

    def __init__(self, message: str) -> None:
        super().__init__(f"kornia-fn reconstruct: {message}")


def check_out_can_be_made(out: Path) -> None:
    """Fails when the folder ``--out`` is missing and cannot be made: a parent is a file, or not writable."""
    if out.is_dir():
        return
    parent = out.absolute().parent
    while not parent.exists() and not parent.is_symlink() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise ReconstructError(f"--out {out} cannot be made: {parent} is a file, not a folder; give another --out")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ReconstructError(f"--out {out} cannot be made: no write permission in {parent}; give another --out")


def make_out(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:  # /proc/nope, a read-only file system, ...
        raise ReconstructError(f"--out {out}: the folder cannot be made ({error.strerror or error}); give another "
                               "--out") from None


def refuse_foreign_outputs(out: Path) -> None:
    """Refuses an ``OUT`` that holds any of :data:`OUTPUTS` but no state file: they are not a run's of ours, and
    a run would delete or write over them."""
    if (out / STATE_FILE).exists():
        return
    present = [name + ("/" if (out / name).is_dir() else "") for name in OUTPUTS
               if (out / name).exists() or (out / name).is_symlink()]
    if present:
        raise ReconstructError(f"{out} holds {', '.join(present)} but no {STATE_FILE} (not a kornia-fn reconstruct "
                               "run's, or one of an older version): a run would delete or write over them. Pass "
                               "--overwrite to replace them, or give another --out")


def write_state(out: Path, state: Mapping[str, Any]) -> None:
    from kornia_fn.atomic import atomic_output

    with atomic_output(out / STATE_FILE, overwrite=True) as temporary:
        temporary.write_text(json.dumps(state, indent=1) + "\n")


def remove_path(path: Path) -> None:
    """A file, a link or a whole folder of ``OUT`` removed; nothing when it is not there."""
    import shutil

    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def remove_outputs(out: Path) -> None:
    """Every file of :data:`OUTPUTS` in ``out`` removed (``--overwrite``)."""
    for name in OUTPUTS:
        remove_path(out / name)


def open_state(args: argparse.Namespace, settings: dict[str, Any]) -> dict[str, Any]:
    """The state of ``OUT`` for this run: a new one (nothing there, or ``--overwrite``), or the stored one when its
    settings are these.

    Raises:
        ReconstructError: ``OUT`` holds any of :data:`OUTPUTS` without a state file, a damaged state file, or
            other settings.
    """
    out, path = args.out, args.out / STATE_FILE
    fresh = {"format": _FORMAT, "settings": settings, "model": None}
    if args.overwrite:
        remove_outputs(out)
        return fresh
    if not path.exists():
        refuse_foreign_outputs(out)
        return fresh
    try:
        state = json.loads(path.read_text())
        stored = state["settings"]
        if state.get("format") != _FORMAT or not isinstance(stored, dict):
            raise ValueError("not a kornia-fn reconstruct state")
    except (ValueError, KeyError, TypeError) as error:
        raise ReconstructError(f"{path} is damaged or not ours ({error}); pass --overwrite to start afresh") from None
    settings = json.loads(json.dumps(settings))  # as it reads back
    differences = [f"{key}: {stored.get(key)!r} stored, {settings.get(key)!r} now"
                   for key in (*stored, *(k for k in settings if k not in stored)) if stored.get(key) != settings.get(key)]
    if differences:
        raise ReconstructError(f"{out} holds a run of other settings ({'; '.join(differences)}); its database and "
                               "features are not mixed with new ones: pass --overwrite to start afresh, or give "
                               "another --out")
    return state


def file_sha256(path: Path) -> str:
    """The SHA-256 of a file's bytes (an image's: a file replaced under the same name is noticed on a rerun).

    Raises:
        ReconstructError: the file cannot be read.
    """
    from kornia_fn.tools.common import files_sha256

    try:
        return files_sha256([path])
    except OSError as error:
        raise ReconstructError(f"image {path} cannot be read ({error.strerror or error})") from None


def refuse_changed_images(args: argparse.Namespace, path: Path, stored: Mapping[str, Mapping[str, Any]],
                           hashes: Mapping[str, str]) -> None:
    """Refuses stored features of an image whose file changed since (or of unknown file: an older features file).

    Their keypoints are in the database and its pairs' matches index them: they are not replaced one by one.
    """
    def listed(names: Sequence[str]) -> str:
        return ", ".join(names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "")

    changed = [name for name, entry in stored.items() if entry.get("sha256") not in (None, hashes[name])]
    if changed:
        raise ReconstructError(f"image(s) {listed(changed)} of {args.images} changed since {args.out}'s run (the "
                               f"file's SHA-256 is not the one of the features in {path}; its pairs and the model "
                               "are of the old file): pass --overwrite to start afresh, or give another --out")
    unknown = [name for name, entry in stored.items() if entry.get("sha256") is None]
    if unknown:
        raise ReconstructError(f"{path} holds no file hashes of {listed(unknown)} (a run of an older version): "
                               "whether those images changed since cannot be told: pass --overwrite to start afresh, "
                               "or give another --out")


@contextlib.contextmanager
def locked(out: Path, lock_name: str = LOCK_FILE, tool: str = _FORMAT,
           error: type[SystemExit] = ReconstructError) -> Iterator[None]:
    """Holds an exclusive lock on ``OUT/.reconstruct.lock`` (``fcntl``, not waiting): one run per ``OUT``.

    Args:
        out: the run's folder.
        lock_name: the lock file's name in ``out`` (another tool's own).
        tool: the tool named in the refusal.
        error: the tool's error type, raised with the message.
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows: no lock
        yield
        return
    lock = out / lock_name
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as reason:
        raise error(f"--out {out}: cannot write {lock} ({reason.strerror or reason}); give another --out") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise error(f"another {tool} is using {out} (it holds the lock on {lock}); wait for it to end, or give "
                        "another --out") from None
        yield
    finally:
        os.close(fd)


def open_database(database: Path) -> Any:
    """:class:`~kornia_fn.sfm.database.ColmapDatabase` of ``OUT`` opened for adding to; a file that is not a
    database (damaged, truncated, another file) is a :class:`ReconstructError` advising ``--overwrite``."""
    from kornia_fn.errors import OutputPathError
    from kornia_fn.sfm.database import ColmapDatabase

    try:
        return ColmapDatabase(database, append=True)
    except OutputPathError as error:  # its advice ("give another file") is of --database: ours follows
        reason = str(error).split("; give another file")[0]
        raise ReconstructError(f"{reason}: it is damaged, or another file. Pass --overwrite to start afresh "
                               "(features, pairs and model made again), or give another --out") from None
