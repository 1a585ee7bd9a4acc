"""Atomic file writes: a result appears whole at its path or not at all, and never replaces a file unasked.

Every ``kornia-fn`` command that writes a file (``dump``, ``generate``, ``export``, ``evaluate``, ``match --out``)
goes through :func:`atomic_outputs`:

1. :func:`check_output_path`, before any work: the path is not a folder, its extension is one the writer knows,
   its folder exists or can be made and is writable, and it is not an existing file unless ``overwrite=True``;
2. the work writes a temporary file in the same folder, ``.STEM.XXXXXXXX.partial.EXT`` (the extension is kept for
   writers that pick the format by it: OpenCV, matplotlib);
3. the temporary file is flushed to disk (``fsync``) and renamed onto the path; without ``overwrite`` through a
   hard link, which fails if a file appeared at the path meanwhile; then the folder is synced;
4. if the work fails (any exception, Ctrl-C included) the temporary file and the folders made for it are removed:
   nothing is written, an existing file is left as it was. A ``kill -9`` may leave a ``.partial`` file behind,
   never a half-written file at the path.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Collection, Iterator, Sequence
from pathlib import Path
from typing import Optional, Union

from .errors import OutputPathError

__all__ = ["atomic_output", "atomic_outputs", "check_output_path"]

PathLike = Union[str, os.PathLike]

#: How the messages tell a user to allow replacing a file (the commands' flag, the functions' argument).
OVERWRITE_HINT = "pass --overwrite (in Python: overwrite=True) to replace it"


def _nearest_existing(folder: Path) -> Path:
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    return folder


def _same_file(path: Path, other: PathLike) -> bool:
    try:
        return os.path.samefile(path, other)
    except OSError:  # either is missing
        return False


def check_output_path(path: PathLike, overwrite: bool = False, suffixes: Optional[Collection[str]] = None,
                      inputs: Sequence[PathLike] = ()) -> Path:
    """Fails at once, before any work, when ``path`` cannot take a new file.

    Args:
        path: the file to write.
        overwrite: allow replacing an existing file.
        suffixes: the extensions the writer knows (e.g. ``{".hdf5", ".h5"}``), case-insensitive; ``None``: any.
        inputs: the files the work reads: ``path`` must be none of them, under any spelling (a symlink, a hard
            link, ``./a`` for ``a``), even with ``overwrite``: the result would replace what it is made from.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        OutputPathError: ``path`` is a folder, has another extension, is one of ``inputs``, exists (without
            ``overwrite``) or is not a regular file, or its folder is a file or not writable.

    Example:
        >>> import tempfile
        >>> folder = Path(tempfile.mkdtemp())
        >>> check_output_path(folder / "new" / "a.json").name
        'a.json'
        >>> check_output_path(folder)
        Traceback (most recent call last):
        ...
        kornia_fn.errors.OutputPathError: ... is a folder; give the path of the file to write
    """
    path = Path(path)
    if path.is_dir():
        raise OutputPathError(f"{path} is a folder; give the path of the file to write")
    if suffixes is not None and path.suffix.lower() not in {suffix.lower() for suffix in suffixes}:
        raise OutputPathError(f"{path}: unknown extension {path.suffix or '(none)'!r}, use one of {sorted(suffixes)}")
    for source in inputs:
        if _same_file(path, source):
            raise OutputPathError(f"{path} is the input {source}: writing it would replace the file it is made from; "
                                  "give another output path")
    if path.exists() or path.is_symlink():
        if not overwrite:
            raise OutputPathError(f"{path} exists; {OVERWRITE_HINT}")
        if not path.is_file():
            raise OutputPathError(f"{path} exists and is not a regular file; it cannot be replaced")
    folder = _nearest_existing(path.parent)
    if not folder.is_dir():
        raise OutputPathError(f"cannot write {path}: {folder} is a file, not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputPathError(f"cannot write {path}: no write permission in {folder}")
    return path


def _make_folders(folders: Collection[Path]) -> list[Path]:
    """Makes the missing folders; returns those it made, deepest first."""
    made: list[Path] = []
    for folder in folders:
        missing = []
        while not folder.exists():
            missing.append(folder)
            folder = folder.parent
        for new in reversed(missing):
            new.mkdir(exist_ok=True)
            made.append(new)
    return made[::-1]


def _temporary_beside(path: Path) -> Path:
    """A new, empty file in ``path``'s folder (permissions as any new file: 0o666 less the umask)."""
    while True:
        candidate = path.with_name(f".{path.stem}.{secrets.token_hex(4)}.partial{path.suffix}")
        try:
            os.close(os.open(candidate, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
            return candidate
        except FileExistsError:
            continue
        except OSError as error:  # e.g. /proc or a read-only mount: os.access said yes, the file system says no
            raise OutputPathError(f"cannot write {path}: no new file can be made in {path.parent} ({error.strerror}); "
                                  "give a path in a folder you can write") from None


def _fsync(path: Path) -> None:
    descriptor = os.open(path, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    except OSError:  # some platforms cannot sync a folder; the rename is still atomic
        if not path.is_dir():
            raise
    finally:
        os.close(descriptor)


def _commit(temporary: Path, path: Path, overwrite: bool) -> None:
    if overwrite:
        os.replace(temporary, path)
        return
    try:
        os.link(temporary, path)  # unlike a rename, fails if a file appeared at path since the check
    except FileExistsError:
        raise OutputPathError(f"{path} appeared while the result was being computed; {OVERWRITE_HINT}") from None
    except OSError:  # a filesystem without hard links
        if path.exists():
            raise OutputPathError(f"{path} appeared while the result was being computed; {OVERWRITE_HINT}") from None
        os.replace(temporary, path)
        return
    temporary.unlink()


@contextlib.contextmanager
def atomic_outputs(paths: Sequence[PathLike], overwrite: bool = False) -> Iterator[list[Path]]:
    """Checks ``paths``, gives temporary files to write instead, and moves them onto ``paths`` when the block ends.

    Each file appears whole or not at all (see the module's docstring); the files are moved one after the other
    once the block succeeded, so after a failure of the block none of them is written.

    Args:
        paths: the files to write.
        overwrite: allow replacing existing files.

    Yields:
        One temporary path per path, in the same folder and with the same extension, to write the result into.

    Raises:
        OutputPathError: see :func:`check_output_path`, checked before the block runs.

    Example:
        >>> import tempfile
        >>> out = Path(tempfile.mkdtemp()) / "a.txt"
        >>> with atomic_outputs([out]) as (temporary,):
        ...     _ = temporary.write_text("done")
        >>> out.read_text(), sorted(p.name for p in out.parent.iterdir())
        ('done', ['a.txt'])
    """
    targets = [check_output_path(path, overwrite) for path in paths]
    made = _make_folders({target.parent for target in targets})
    temporaries: list[Path] = []
    try:
        temporaries += [_temporary_beside(target) for target in targets]
        yield list(temporaries)
        for temporary in temporaries:
            _fsync(temporary)
        for temporary, target in zip(temporaries, targets):
            _commit(temporary, target, overwrite)
        for folder in {target.parent for target in targets}:
            _fsync(folder)
    except BaseException:
        for temporary in temporaries:
            temporary.unlink(missing_ok=True)
        for folder in made:
            with contextlib.suppress(OSError):  # not empty: something else was written there meanwhile
                folder.rmdir()
        raise


@contextlib.contextmanager
def atomic_output(path: PathLike, overwrite: bool = False) -> Iterator[Path]:
    """:func:`atomic_outputs` for one file.

    Example:
        >>> import tempfile
        >>> out = Path(tempfile.mkdtemp()) / "a.txt"
        >>> with atomic_output(out) as temporary:
        ...     _ = temporary.write_text("first")
        >>> with atomic_output(out) as temporary:
        ...     pass
        Traceback (most recent call last):
        ...
        kornia_fn.errors.OutputPathError: ... exists; pass --overwrite (in Python: overwrite=True) to replace it
    """
    with atomic_outputs([path], overwrite) as (temporary,):
        yield temporary
