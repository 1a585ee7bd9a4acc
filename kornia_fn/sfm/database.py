r"""A COLMAP database written through :class:`pycolmap.Database`: cameras, images, keypoints, matches, geometries.

What ``colmap mapper`` and :func:`pycolmap.incremental_mapping` read: one camera, rig and frame per image (as
COLMAP's own feature extraction writes them), each image's keypoints, the raw matches of every pair, and, for the
pairs the verifier accepts, a two-view geometry with its inlier matches. Each image and each pair is written in
one transaction (:class:`pycolmap.DatabaseTransaction`), so a run killed midway leaves whole images and pairs: a
database opened with ``append=True`` is added to, its images found by name (:meth:`ColmapDatabase.image_id`,
:meth:`ColmapDatabase.check_image`) and its pairs skipped (:meth:`ColmapDatabase.has_pair`).

Coordinates: kornia_fn puts pixel centres at integers (OpenCV); COLMAP puts them at ``+0.5`` (the image's corner
is ``(0, 0)``). :class:`ColmapDatabase` shifts keypoints, principal points and fundamental matrices by half a
pixel on the way in, so the caller passes everything in kornia_fn's convention. Relative poses are those of
:class:`~kornia_fn.filter.FNFilter`, :math:`X_1 = R X_0 + t`, which is COLMAP's ``cam2_from_cam1``.

Before anything is written or deleted, an existing file is checked through SQLite (:func:`check_database_path`):
one that another process is writing (COLMAP, a second run) is refused as in use, and one to add to must be a
COLMAP database, not another SQLite file. Given the SHA-256 of the image files (``image_sha256``), the database
keeps them in a table of its own (:data:`SHA256_TABLE`, which COLMAP ignores), and an image it holds whose file
changed since is refused (:class:`~kornia_fn.errors.ChangedImagesError`).

pycolmap is imported here only (the ``sfm`` extra): ``pip install kornia_fn[sfm]``.
"""

from __future__ import annotations

import contextlib
import os
import sqlite3
import urllib.request
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, Optional, Union

import numpy as np
import torch

from kornia_fn.errors import ChangedImagesError, InputError, OutputPathError

__all__ = ["COLMAP_PIXEL_OFFSET", "SHA256_TABLE", "ColmapDatabase", "camera_parameters", "check_database_path", "colmap_log", "import_pycolmap"]

PathLike = Union[str, os.PathLike]

#: COLMAP's pixel coordinates minus kornia_fn's (OpenCV's): pixel centres at 0.5 instead of 0.
COLMAP_PIXEL_OFFSET = 0.5

#: The table kornia_fn adds to a COLMAP database: ``(name, sha256)``, the SHA-256 of each image file whose
#: keypoints it wrote (COLMAP ignores the table).
SHA256_TABLE = "kornia_fn_image_sha256"

#: The tables that make an SQLite file a COLMAP database one may add to.
_COLMAP_TABLES = frozenset({"cameras", "images", "keypoints", "matches", "two_view_geometries"})

#: SQLite's files of a database beside the file itself (WAL mode, rollback journal).
_SIDE_FILES = ("-wal", "-shm", "-journal")


def import_pycolmap() -> Any:
    """``import pycolmap``, or an error that says how to install it.

    Raises:
        ImportError: pycolmap is not installed.
    """
    import signal
    import threading

    import cv2  # noqa: F401  first: loaded after pycolmap (and before torch), its PNG writer aborts the process

    handler = signal.getsignal(signal.SIGTERM)
    try:
        import pycolmap
    except ImportError as error:
        raise ImportError("kornia_fn.sfm needs pycolmap: pip install 'kornia_fn[sfm]' (or pip install pycolmap)") \
            from error
    if callable(handler) and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, handler)  # pycolmap's first import installs glog's handler over Python's
    return pycolmap


@contextlib.contextmanager
def colmap_log(verbose: bool = False) -> Iterator[None]:
    """COLMAP's log (glog, on stderr) inside the block: errors only, or with ``verbose`` everything (INFO and up);
    the level before restored after. Without pycolmap nothing is changed.

    The level is glog's ``minloglevel`` (:attr:`pycolmap.logging.minloglevel`), which is the process's: COLMAP's
    INFO lines (the mapper's every step) and WARNING lines (Ceres' solver failures it recovers from) are what a
    run prints without it.

    Example:
        >>> with colmap_log(verbose=False):
        ...     pass
    """
    try:
        import pycolmap
    except ImportError:
        yield
        return
    before = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = int(pycolmap.logging.INFO if verbose else pycolmap.logging.ERROR)
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = before


def check_database_path(path: PathLike, overwrite: bool = False, append: bool = False,
                        image_sha256: Optional[Mapping[str, Optional[str]]] = None) -> Path:
    """Fails before any work when ``path`` cannot take the database :class:`ColmapDatabase` would write.

    Nothing is written: an existing file is only read, through SQLite, to tell whether another process is writing
    it and (``append``) whether it is a COLMAP database and holds images whose files changed.

    Args:
        path: the database file.
        overwrite: an existing file is to be replaced.
        append: an existing file is to be added to.
        image_sha256: the SHA-256 of this run's image files by name (``None`` values: unknown), compared with the
            ones the database stores (``append``).

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        OutputPathError: ``path`` is a folder or not a regular file, its folder is missing or not writable, it
            exists and neither ``overwrite`` nor ``append`` is given (the message names both flags), another
            process is writing it, or (``append``) it is not a COLMAP database.
        ChangedImagesError: (``append``) an image the database holds changed since (its stored SHA-256 differs).
    """
    path = Path(path)
    if path.is_dir():
        raise OutputPathError(f"the database {path} is a folder; give a file name such as database.db")
    if not path.parent.is_dir():
        raise OutputPathError(f"the database {path}: no folder {path.parent}")
    if not os.access(path.parent, os.W_OK | os.X_OK):
        raise OutputPathError(f"the database {path}: no write permission in {path.parent}")
    if not (path.exists() or path.is_symlink()):
        return path
    if not path.is_file():
        raise OutputPathError(f"the database {path} exists and is not a regular file")
    if not (overwrite or append):
        raise OutputPathError(f"the database {path} exists; pass --overwrite to replace it or --append to add "
                              "to it (resume)")
    if append and not os.access(path, os.R_OK | os.W_OK):
        raise OutputPathError(f"the database {path}: no permission to read and write it")
    if not path.stat().st_size or not os.access(path, os.R_OK):
        return path
    with open(path, "rb") as file:
        sqlite = file.read(16) == b"SQLite format 3\x00"
    if not sqlite:
        if append:
            raise OutputPathError(f"the database {path} is not a COLMAP database (not an SQLite file); give "
                                  "another file or pass --overwrite to replace it")
        return path
    tables, stored = _read_sqlite(path)
    if append:
        _check_colmap_tables(path, tables)
        if image_sha256 is not None:
            changed = [name for name, sha in stored.items()
                       if name in image_sha256 and image_sha256[name] not in (None, sha)]
            if changed:
                raise ChangedImagesError(f"the database {path}", changed, "pass --overwrite to replace it, or give "
                                         "another --database")
    return path


def _connect(path: Path, create: bool = False) -> sqlite3.Connection:
    """An SQLite connection to the file ``path`` (an existing one unless ``create``) that never waits for a lock."""
    uri = "file:" + urllib.request.pathname2url(str(path.absolute())) + ("?mode=rwc" if create else "?mode=rw")
    return sqlite3.connect(uri, uri=True, timeout=0, isolation_level=None)


def _begin(connection: sqlite3.Connection, path: Path) -> None:
    """Starts a write transaction, or fails when another process is writing the file (without waiting)."""
    try:
        connection.execute("BEGIN IMMEDIATE")
    except sqlite3.OperationalError as error:
        if "locked" in str(error) or "busy" in str(error):
            raise OutputPathError(f"the database {path} is in use: another process is writing it (SQLite reports "
                                  "it locked: COLMAP, another kornia-fn run, ...); nothing was changed: wait for it "
                                  "to end, or give another --database") from None
        raise OutputPathError(f"the database {path} cannot be opened ({error}); give another file") from None
    except sqlite3.DatabaseError as error:
        raise OutputPathError(f"the database {path} is not a COLMAP database ({error}; damaged?); give another "
                              "file or pass --overwrite to replace it") from None


def _read_sqlite(path: Path) -> tuple[set[str], dict[str, str]]:
    """The tables of the SQLite file and the SHA-256 it stores of the images it holds, read in a write transaction
    (so that a file another process is writing is refused) that writes nothing."""
    connection = _connect(path)
    try:
        _begin(connection, path)
        try:
            tables = {row[0] for row in connection.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            stored: dict[str, str] = {}
            if {SHA256_TABLE, "images"} <= tables:
                stored = dict(connection.execute(f"SELECT s.name, s.sha256 FROM {SHA256_TABLE} AS s JOIN images AS i "
                                                 "ON i.name = s.name"))
        except sqlite3.DatabaseError as error:
            raise OutputPathError(f"the database {path} is not a COLMAP database ({error}; damaged?); give another "
                                  "file or pass --overwrite to replace it") from None
        return tables, stored
    finally:
        if connection.in_transaction:
            connection.execute("ROLLBACK")
        connection.close()


def _check_colmap_tables(path: Path, tables: set[str]) -> None:
    """Refuses an SQLite file of other tables than COLMAP's (one of no table, or only kornia_fn's, is new)."""
    own = {table for table in tables if not table.startswith("sqlite_")} - {SHA256_TABLE}
    if own and not _COLMAP_TABLES <= own:
        listed = ", ".join(sorted(own)[:6]) + (" ..." if len(own) > 6 else "")
        raise OutputPathError(f"the database {path} is an SQLite file but not a COLMAP database (its tables: "
                              f"{listed}; a COLMAP database has {', '.join(sorted(_COLMAP_TABLES))}); --append would "
                              "write COLMAP's tables into it: give another --database, or pass --overwrite to "
                              "replace it")


def _store_sha256(path: Path, image_sha256: Mapping[str, Optional[str]]) -> None:
    """The SHA-256 of the run's images into :data:`SHA256_TABLE` (the file made if missing), before pycolmap opens
    it; an image the database holds without a stored hash (a database of another tool) gets none. Nothing is
    written when the table holds them all already."""
    connection = _connect(path, create=True)
    try:
        _begin(connection, path)
        tables = {row[0] for row in connection.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        stored = dict(connection.execute(f"SELECT name, sha256 FROM {SHA256_TABLE}")) if SHA256_TABLE in tables else {}
        held = {row[0] for row in connection.execute("SELECT name FROM images")} if "images" in tables else set()
        rows = [(name, sha) for name, sha in image_sha256.items()
                if sha is not None and stored.get(name) != sha and (name in stored or name not in held)]
        if rows:
            connection.execute(f"CREATE TABLE IF NOT EXISTS {SHA256_TABLE} (name TEXT PRIMARY KEY NOT NULL, "
                               "sha256 TEXT NOT NULL)")
            connection.executemany(f"INSERT OR REPLACE INTO {SHA256_TABLE} (name, sha256) VALUES (?, ?)", rows)
            connection.execute("COMMIT")
    finally:
        if connection.in_transaction:
            connection.execute("ROLLBACK")
        connection.close()


def _numpy(x: Union[torch.Tensor, np.ndarray], dtype: Any) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.ascontiguousarray(np.asarray(x, dtype=dtype))


def _fundamental_to_colmap(F: np.ndarray) -> np.ndarray:
    """F of pixel centres at integers to F of COLMAP's pixel centres at 0.5: :math:`S^\top F S`, S the shift."""
    shift = np.array([[1.0, 0.0, -COLMAP_PIXEL_OFFSET], [0.0, 1.0, -COLMAP_PIXEL_OFFSET], [0.0, 0.0, 1.0]])
    out = shift.T @ F @ shift
    return out / np.linalg.norm(out)


def _matches(idxs: Union[torch.Tensor, np.ndarray], num0: int, num1: int, what: str) -> np.ndarray:
    array = _numpy(idxs, np.int64).reshape(-1, 2)
    if array.size and (array.min() < 0 or array[:, 0].max() >= num0 or array[:, 1].max() >= num1):
        raise InputError(f"ColmapDatabase: {what} point outside the keypoints ({num0} and {num1} keypoints)")
    return array.astype(np.uint32)


def camera_parameters(K: Union[torch.Tensor, np.ndarray], refined: bool) -> tuple[str, np.ndarray]:
    r"""The COLMAP camera of pixel intrinsics ``K`` (kornia_fn's pixel centres): its model and parameters.

    A calibration (``refined=False``, held fixed by the mapper) is ``PINHOLE`` (fx, fy, cx, cy). Intrinsics the
    mapper refines (EXIF or guessed) are ``SIMPLE_PINHOLE`` (f, cx, cy; f the mean of fx and fy), one focal length
    as in COLMAP's own cameras: bundle adjustment on ``PINHOLE`` refines fx and fy apart, and on weakly
    constrained collections drives them to nonsense (fx / fy of 0.06 to 1.5, a negative fx).

    Example:
        >>> K = torch.tensor([[500., 0., 320.], [0., 500., 240.], [0., 0., 1.]])
        >>> camera_parameters(K, refined=True)[0], camera_parameters(K, refined=True)[1].tolist()
        ('SIMPLE_PINHOLE', [500.0, 320.5, 240.5])
        >>> camera_parameters(K, refined=False)[0]
        'PINHOLE'
    """
    K = _numpy(K, np.float64)
    cx, cy = K[0, 2] + COLMAP_PIXEL_OFFSET, K[1, 2] + COLMAP_PIXEL_OFFSET
    if refined:
        return "SIMPLE_PINHOLE", np.array([(K[0, 0] + K[1, 1]) / 2, cx, cy])
    return "PINHOLE", np.array([K[0, 0], K[1, 1], cx, cy])


class ColmapDatabase:
    r"""A COLMAP database file, written through :class:`pycolmap.Database`: a new one, or an existing one added to.

    Args:
        path: the database file (``*.db``).
        overwrite: replace an existing file; without it (and without ``append``) an existing file is refused
            (before anything is written).
        append: open an existing file and add to it (a new file is created when there is none); its images and
            pairs are kept.
        image_sha256: the SHA-256 of the image files by name (``None`` values: unknown): an image the database
            holds whose stored hash differs is refused; the others are stored (:data:`SHA256_TABLE`).

    Raises:
        OutputPathError: ``path`` exists (and neither ``overwrite`` nor ``append`` is given), is a folder, its
            folder does not exist or is not writable, another process is writing it, or (``append``) it is not a
            COLMAP database.
        ChangedImagesError: (``append``) an image it holds changed since (see ``image_sha256``).
        InputError: both ``overwrite`` and ``append``.
        ImportError: pycolmap is not installed.

    Example:
        >>> import tempfile
        >>> folder = Path(tempfile.mkdtemp())
        >>> K = torch.tensor([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])
        >>> with ColmapDatabase(folder / "a.db") as db:
        ...     a = db.add_image("a.jpg", K, (480, 640), torch.rand(20, 2) * 400)
        ...     b = db.add_image("b.jpg", K, (480, 640), torch.rand(30, 2) * 400)
        ...     db.add_matches(a, b, torch.stack([torch.arange(20), torch.arange(20)], 1))
        ...     db.add_two_view_geometry(a, b, torch.stack([torch.arange(16), torch.arange(16)], 1), F=torch.eye(3))
        >>> ColmapDatabase.counts(folder / "a.db")
        {'cameras': 2, 'images': 2, 'keypoints': 50, 'matched_pairs': 1, 'matches': 20, 'verified_pairs': 1, 'inlier_matches': 16}
    """

    def __init__(self, path: PathLike, overwrite: bool = False, append: bool = False,
                 image_sha256: Optional[Mapping[str, Optional[str]]] = None) -> None:
        self.pycolmap = import_pycolmap()
        self.path = Path(path)
        self.db = None
        if overwrite and append:
            raise InputError("ColmapDatabase: overwrite (replace the database) and append (add to it) exclude "
                             "each other")
        check_database_path(self.path, overwrite=overwrite, append=append, image_sha256=image_sha256)
        existing = self.path.exists()
        if existing and overwrite:  # the old file's WAL and journal too: SQLite would apply them to the new file
            for suffix in ("", *_SIDE_FILES):
                Path(f"{self.path}{suffix}").unlink(missing_ok=True)
        if image_sha256 is not None:
            _store_sha256(self.path, image_sha256)
        try:
            self.db = self.pycolmap.Database.open(str(self.path))
            images = self.db.read_all_images() if existing and append else []
        except RuntimeError as error:  # SQLite: damaged, or locked since the check
            self.db = None
            raise OutputPathError(f"the database {self.path} is not a COLMAP database or is in use "
                                  f"({str(error).strip()}); give another file or pass --overwrite to replace it") \
                from None
        self.num_keypoints: dict[int, int] = {}
        self.ids: dict[str, int] = {}
        for image in images:
            self.ids[image.name] = image.image_id
            self.num_keypoints[image.image_id] = (self.db.num_keypoints_for_image(image.image_id)
                                                  if self.db.exists_keypoints(image.image_id) else 0)

    def __enter__(self) -> "ColmapDatabase":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        """Closes the file (what :func:`pycolmap.incremental_mapping` then opens)."""
        if self.db is not None:
            self.db.close()
            self.db = None

    def image_id(self, name: str) -> Optional[int]:
        """COLMAP's id of the image ``name``, or ``None`` when the database does not hold it."""
        return self.ids.get(name)

    def check_image(self, name: str, K: torch.Tensor, size: tuple[int, int], keypoints: torch.Tensor,
                    refined: bool = False) -> int:
        r"""The id of an image the database holds already, once its camera and keypoints are those given.

        What a resumed run (``append``) does for an image it finds in the database: the raw matches of new pairs
        index its stored keypoints, so they must be the keypoints this run found.

        Args:
            name: the image's path relative to the image folder.
            K: its pixel intrinsics (as for :meth:`add_image`).
            size: ``(height, width)``.
            keypoints: pixels, pixel centres at integers.
            refined: as for :meth:`add_image` (the camera model it writes).

        Returns:
            COLMAP's image id.

        Raises:
            KeyError: the database does not hold ``name``.
            InputError: its camera (size, intrinsics) or keypoints differ from those given (another
                ``--features``, ``--num-features``, ``--max-size`` or calibration, or features of another tool);
                the message names the image and what differs.

        Shape:
            - K: :math:`(3, 3)`
            - keypoints: :math:`(N, 2)`
        """
        image_id = self.ids[name]
        image = self.db.read_image(image_id)
        camera = self.db.read_camera(image.camera_id)
        K = _numpy(K, np.float64)
        points = _numpy(keypoints, np.float32).reshape(-1, 2) + COLMAP_PIXEL_OFFSET
        conflict = ("other --features, --num-features, --max-size or --calib, an image file changed since, or "
                    "features of another tool")
        hint = f"({conflict}): pass --overwrite to replace the database, or give another --database"
        if (int(camera.height), int(camera.width)) != (int(size[0]), int(size[1])):
            raise InputError(f"the database {self.path}: image {name!r} is {camera.width}x{camera.height} pixels "
                             f"there, {int(size[1])}x{int(size[0])} now {hint}")
        model, params = camera_parameters(K, refined)
        stored = np.asarray(camera.params, dtype=np.float64)
        if camera.model_name != model or stored.shape != params.shape \
                or not np.allclose(stored, params, rtol=1e-6, atol=1e-6):
            raise InputError(f"the database {self.path}: image {name!r} has camera {camera.model_name} "
                             f"{np.round(stored, 3).tolist()} there, {model} {np.round(params, 3).tolist()} now {hint}")
        held = (self.db.read_keypoints(image_id)[:, :2] if self.db.exists_keypoints(image_id)
                else np.zeros((0, 2), np.float32))
        if held.shape != points.shape or (held.size and np.abs(held - points).max() > 1e-3):
            raise InputError(f"the database {self.path}: image {name!r} holds {held.shape[0]} keypoints there, "
                             f"{points.shape[0]} {'other ' if held.shape == points.shape else ''}keypoints now {hint}")
        return image_id

    def _same_camera(self, model: str, width: int, height: int, params: np.ndarray,
                     prior_focal_length: bool) -> Optional[tuple[int, int]]:
        """The camera id and rig id of a camera the database holds with these model, size and parameters."""
        for camera in self.db.read_all_cameras():
            if camera.model_name == model and (int(camera.width), int(camera.height)) == (width, height) \
                    and bool(camera.has_prior_focal_length) == bool(prior_focal_length) \
                    and np.allclose(np.asarray(camera.params, dtype=np.float64), params, rtol=1e-9, atol=1e-9):
                rig = self.db.read_rig_with_sensor(self.pycolmap.sensor_t(self.pycolmap.SensorType.CAMERA,
                                                                          camera.camera_id))
                return int(camera.camera_id), int(rig.rig_id)
        return None

    def image_ids(self) -> dict[str, int]:
        """The images the database holds: ``{name: image id}``."""
        return dict(self.ids)

    def transaction(self) -> Any:
        """A context in which the writes are one SQLite transaction: a process killed inside it leaves none of them
        in the file (an exception inside it still commits what was written). Not around :meth:`add_image` or
        :meth:`add_pair`, which are one transaction each already."""
        return self.pycolmap.DatabaseTransaction(self.db)

    def has_pair(self, image_id0: int, image_id1: int) -> bool:
        """Whether the database holds the raw matches of the pair (in either order): :meth:`add_pair` wrote it."""
        return bool(self.db.exists_matches(image_id0, image_id1))

    def add_image(self, name: str, K: torch.Tensor, size: tuple[int, int], keypoints: torch.Tensor,
                  prior_focal_length: bool = True, refined: bool = False, shared: bool = False) -> int:
        r"""One image: its camera (:func:`camera_parameters`), rig and frame, the image and its keypoints (one
        transaction).

        Args:
            name: the image's path relative to the image folder.
            K: its pixel intrinsics at the resolution of ``keypoints`` (pixel centres at integers).
            size: ``(height, width)`` at that resolution.
            keypoints: pixels, pixel centres at integers.
            prior_focal_length: COLMAP's ``has_prior_focal_length``: the focal length is known (a calibration or
                EXIF); False for a guess, as COLMAP's own extractor marks it.
            refined: the mapper refines the intrinsics (EXIF or guessed ones): a ``SIMPLE_PINHOLE`` camera, one
                focal length; False (a calibration, held fixed): ``PINHOLE``.
            shared: the image takes the camera (and rig) of an image added before with the same camera model,
                size and parameters, if any, so the mapper refines one camera for them (COLMAP's
                ``single_camera`` for the images of one device); a frame of its own either way.

        Returns:
            COLMAP's image id.

        Raises:
            InputError: the database holds an image of that name already.

        Shape:
            - K: :math:`(3, 3)`
            - keypoints: :math:`(N, 2)`
        """
        if name in self.ids:
            raise InputError(f"the database {self.path} holds image {name!r} already")
        with self.pycolmap.DatabaseTransaction(self.db):
            return self._add_image(name, K, size, keypoints, prior_focal_length, refined, shared)

    def _add_image(self, name: str, K: torch.Tensor, size: tuple[int, int], keypoints: torch.Tensor,
                   prior_focal_length: bool, refined: bool, shared: bool) -> int:
        pycolmap = self.pycolmap
        height, width = int(size[0]), int(size[1])
        model, params = camera_parameters(K, refined)
        found = self._same_camera(model, width, height, params, prior_focal_length) if shared else None
        if found is None:
            camera = pycolmap.Camera.create_from_model_name(0, model, float(params[0]), width, height)
            camera.params = params
            camera.has_prior_focal_length = bool(prior_focal_length)
            camera_id = self.db.write_camera(camera)
            rig = pycolmap.Rig()
            rig.add_ref_sensor(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, camera_id))
            rig_id = self.db.write_rig(rig)
        else:
            camera_id, rig_id = found
        frame = pycolmap.Frame()
        frame.rig_id = rig_id
        image_id = self.db.write_image(pycolmap.Image(name=name, camera_id=camera_id))
        frame.add_data_id(pycolmap.data_t(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, camera_id), image_id))
        frame_id = self.db.write_frame(frame)
        image = self.db.read_image(image_id)
        image.frame_id = frame_id
        self.db.update_image(image)
        points = _numpy(keypoints, np.float32).reshape(-1, 2) + COLMAP_PIXEL_OFFSET
        self.db.write_keypoints(image_id, points)
        self.num_keypoints[image_id] = points.shape[0]
        self.ids[name] = image_id
        return image_id

    def add_pair(self, image_id0: int, image_id1: int, result: Any, calibrated: bool = True) -> None:
        r"""One pair's verdict in one transaction: its raw matches and, when verified, its two-view geometry.

        What ``kornia-fn reconstruct`` and ``kornia-fn match --database`` write per pair.

        Args:
            image_id0: image 0's id.
            image_id1: image 1's id.
            result: a :class:`~kornia_fn.sfm.pairs.PairResult` (or anything with its ``idxs``, ``inliers``,
                ``verified``, ``F``, ``E``, ``R``, ``t``): the raw matches ``idxs``, and for a verified pair the
                inlier matches ``idxs[inliers]`` with the geometry.
            calibrated: write a verified pair CALIBRATED (``E``, ``F``, ``cam2_from_cam1``); False: UNCALIBRATED
                with ``F`` only (intrinsics guessed). A ``panoramic`` pair (without parallax: its ``R``, its
                ``inliers`` the matches the rotation explains) is written PANORAMIC
                (:meth:`add_panoramic_geometry`), either way.
        """
        with self.pycolmap.DatabaseTransaction(self.db):
            self.add_matches(image_id0, image_id1, result.idxs)
            if result.verified:
                pose = (result.E, result.R, result.t) if calibrated else (None, None, None)
                self.add_two_view_geometry(image_id0, image_id1, result.idxs[result.inliers], result.F, *pose)
            elif getattr(result, "panoramic", False):
                self.add_panoramic_geometry(image_id0, image_id1, result.idxs[result.inliers], result.R)

    def add_panoramic_geometry(self, image_id0: int, image_id1: int, inlier_idxs: Union[torch.Tensor, np.ndarray],
                               R: torch.Tensor) -> None:
        r"""A pair without parallax (a rotation alone explains its matches): COLMAP's PANORAMIC geometry, its
        homography :math:`H = K_1 R K_0^{-1}` of the two images' cameras in this database, ``cam2_from_cam1`` the
        rotation with a zero translation, the inlier matches. Their matches join COLMAP's tracks; no initial pair
        is made of it (no triangulation angle).

        Args:
            image_id0: image 0's id.
            image_id1: image 1's id.
            inlier_idxs: the matches the rotation explains, ``[index in image 0, index in image 1]``.
            R: the rotation, :math:`X_1 = R X_0`.

        Shape:
            - inlier_idxs: :math:`(M, 2)`
            - R: :math:`(3, 3)`
        """
        pycolmap = self.pycolmap
        R = _numpy(R, np.float64)
        if not np.isfinite(R).all():
            raise InputError(f"ColmapDatabase.add_panoramic_geometry: the rotation of images {image_id0} and "
                             f"{image_id1} is not finite")
        K0, K1 = (self.db.read_camera(self.db.read_image(i).camera_id).calibration_matrix()
                  for i in (image_id0, image_id1))
        geometry = pycolmap.TwoViewGeometry()
        geometry.inlier_matches = _matches(inlier_idxs, self.num_keypoints[image_id0], self.num_keypoints[image_id1],
                                           "inlier matches")
        geometry.H = K1 @ R @ np.linalg.inv(K0)
        geometry.cam2_from_cam1 = pycolmap.Rigid3d(pycolmap.Rotation3d(R), np.zeros(3))
        geometry.config = pycolmap.TwoViewGeometryConfiguration.PANORAMIC
        self.db.write_two_view_geometry(image_id0, image_id1, geometry)

    def add_matches(self, image_id0: int, image_id1: int, idxs: Union[torch.Tensor, np.ndarray]) -> None:
        r"""The raw (putative) matches of a pair, ``[index in image 0, index in image 1]``.

        Shape:
            - idxs: :math:`(M, 2)`
        """
        self.db.write_matches(image_id0, image_id1, _matches(idxs, self.num_keypoints[image_id0],
                                                            self.num_keypoints[image_id1], "matches"))

    def add_two_view_geometry(
        self,
        image_id0: int,
        image_id1: int,
        inlier_idxs: Union[torch.Tensor, np.ndarray],
        F: torch.Tensor,
        E: Optional[torch.Tensor] = None,
        R: Optional[torch.Tensor] = None,
        t: Optional[torch.Tensor] = None,
    ) -> None:
        r"""A verified pair: CALIBRATED with ``E``, ``F`` and ``cam2_from_cam1 = (R, t)``, else UNCALIBRATED with F.

        Args:
            image_id0: image 0's id.
            image_id1: image 1's id.
            inlier_idxs: the verified matches, ``[index in image 0, index in image 1]``.
            F: pixel fundamental matrix, :math:`u_1^\top F u_0 = 0`, pixel centres at integers.
            E: essential matrix of normalized coordinates, :math:`x_1^\top E x_0 = 0`.
            R: rotation of :math:`X_1 = R X_0 + t`.
            t: its translation.

        Shape:
            - inlier_idxs: :math:`(M, 2)`
            - F, E, R: :math:`(3, 3)`
            - t: :math:`(3,)` or :math:`(3, 1)`
        """
        pycolmap = self.pycolmap
        geometry = pycolmap.TwoViewGeometry()
        geometry.inlier_matches = _matches(inlier_idxs, self.num_keypoints[image_id0], self.num_keypoints[image_id1],
                                           "inlier matches")
        geometry.F = _fundamental_to_colmap(_numpy(F, np.float64))
        calibrated = E is not None and R is not None and t is not None
        if calibrated and not all(np.isfinite(_numpy(x, np.float64)).all() for x in (E, R, t)):
            calibrated = False  # no pose (FNFilter's fit was not valid): F only
        if calibrated:
            geometry.E = _numpy(E, np.float64)
            geometry.cam2_from_cam1 = pycolmap.Rigid3d(pycolmap.Rotation3d(_numpy(R, np.float64)),
                                                       _numpy(t, np.float64).reshape(3))
        geometry.config = (pycolmap.TwoViewGeometryConfiguration.CALIBRATED if calibrated
                           else pycolmap.TwoViewGeometryConfiguration.UNCALIBRATED)
        self.db.write_two_view_geometry(image_id0, image_id1, geometry)

    @staticmethod
    def counts(path: PathLike) -> dict[str, int]:
        """What a database holds, read back by pycolmap: cameras, images, keypoints, matched pairs, matches,
        verified pairs and inlier matches."""
        pycolmap = import_pycolmap()
        db = pycolmap.Database.open(str(path))
        try:
            return {"cameras": db.num_cameras(), "images": db.num_images(), "keypoints": db.num_keypoints(),
                    "matched_pairs": db.num_matched_image_pairs(), "matches": db.num_matches(),
                    "verified_pairs": db.num_verified_image_pairs(), "inlier_matches": db.num_inlier_matches()}
        finally:
            db.close()
