r"""Image collections: pair lists (hloc / COLMAP style), all pairs of a folder, pairs of a calibrated folder, and a
resumable results file.

- :func:`list_images`: the images of a folder, sorted by name; :func:`exhaustive_pairs`: every unordered pair of
  them (``a b`` with ``a < b``), as COLMAP's exhaustive matcher and hloc's ``pairs_from_exhaustive``.
- :func:`read_pairs`: a pair list, one ``name0 name1`` per line (names relative to the image folder), blank lines
  and ``#`` comments allowed (a UTF-8 byte order mark too): hloc's ``pairs-*.txt`` and COLMAP's ``match_list.txt``
  format. A malformed line, a pair repeated (``b a`` after ``a b`` too), an image missing from the folder or an
  empty list raise :class:`PairListError`, naming the file and the line.
- :func:`select_pairs_by_rotation` / :func:`select_pairs_by_covisibility`: the pairs of a calibrated folder
  (:mod:`kornia_fn.io`'s cameras) by relative rotation, or by the 3D points two COLMAP images share
  (:class:`ImagePair`); a pair without a baseline is never selected.
- :class:`ResultsFile`: JSON lines, a header record with the settings of the run, then one record per finished
  pair. Each record is appended and flushed to disk (``fsync``) as soon as its pair is done, so a killed run loses
  at most the pairs in flight; reopening the file resumes: finished pairs are known (:attr:`ResultsFile.done`), a
  half-written last line (a ``kill -9`` mid-write, a power cut) is dropped, and a file written with other settings
  is refused unless it is started afresh (``overwrite=True``). A file that is not one of ours is never touched.
  :func:`read_results` reads such a file back (e.g. into pandas).
- :func:`encode_indices` / :func:`decode_indices`: the match indices of a record (``inlier_idxs``), compact:
  base64 of little-endian ``uint16`` (``uint32`` when an index passes 65535), rows ``[index in image 0's
  keypoints, index in image 1's]``; :func:`record_inlier_idxs` gives them back from a record.

Example:
    >>> import tempfile
    >>> folder = Path(tempfile.mkdtemp())
    >>> _ = (folder / "pairs.txt").write_text("# hloc-style pairs\na.jpg b.jpg\n\nb.jpg c.jpg\n")
    >>> read_pairs(folder / "pairs.txt")
    [('a.jpg', 'b.jpg'), ('b.jpg', 'c.jpg')]
    >>> with ResultsFile(folder / "r.jsonl", {"features": "opencv-sift"}) as results:
    ...     results.append({"name0": "a.jpg", "name1": "b.jpg", "num_inliers": 12})
    >>> with ResultsFile(folder / "r.jsonl", {"features": "opencv-sift"}) as results:
    ...     sorted(results.done)
    [('a.jpg', 'b.jpg')]
"""

from __future__ import annotations

import base64
import json
import os
import posixpath
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Union

from .atomic import atomic_output, check_output_path
from .errors import InputError
from .geometry import ground_truth_motion
from .io import CalibrationFormatError, CameraPose, ColmapImage, check_image_name
from .io.images import IMAGE_EXTENSIONS, image_files
from .metrics import rotation_angle

__all__ = [
    "IMAGE_EXTENSIONS",
    "MIN_RELATIVE_BASELINE",
    "RESULTS_FORMAT",
    "ImagePair",
    "PairListError",
    "ResultsFile",
    "ResultsFileError",
    "decode_indices",
    "encode_indices",
    "exhaustive_pairs",
    "list_images",
    "read_pairs",
    "read_results",
    "record_inlier_idxs",
    "select_pairs_by_covisibility",
    "select_pairs_by_rotation",
]

PathLike = Union[str, os.PathLike]
Pair = tuple[str, str]


#: The key of the header record (line 1) of a results file, and its format version.
RESULTS_FORMAT = "kornia_fn.match_results"
RESULTS_VERSION = 1


class PairListError(InputError):
    """A pair list or image folder cannot be used: the message names the file and the line."""


class ResultsFileError(InputError):
    """A results file is not one of ours, is damaged before its last line, or holds other settings."""


def list_images(folder: PathLike) -> list[str]:
    """The image files directly inside ``folder`` (by extension, :data:`IMAGE_EXTENSIONS`), sorted by name
    (:func:`kornia_fn.io.images.image_files`, once the folder is there).

    Args:
        folder: the image folder.

    Returns:
        File names relative to ``folder``.

    Raises:
        PairListError: ``folder`` is not a folder.

    Example:
        >>> list_images("no/such/folder")
        Traceback (most recent call last):
        ...
        kornia_fn.collection.PairListError: --images: no folder no/such/folder
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise PairListError(f"--images: no folder {folder}")
    return image_files(folder)


def exhaustive_pairs(names: Sequence[str], source: PathLike = "the image folder") -> list[Pair]:
    """Every unordered pair of ``names``, ``(a, b)`` with ``a`` before ``b`` in sorted order: ``n (n - 1) / 2`` pairs.

    Args:
        names: image names (sorted here; duplicates are an error).
        source: where the names come from, for the message.

    Returns:
        The pairs, in order ``(0, 1), (0, 2), ..., (1, 2), ...`` of the sorted names.

    Raises:
        PairListError: fewer than 2 images, or a name given twice.

    Example:
        >>> exhaustive_pairs(["c.jpg", "a.jpg", "b.jpg"])
        [('a.jpg', 'b.jpg'), ('a.jpg', 'c.jpg'), ('b.jpg', 'c.jpg')]
    """
    ordered = sorted(names)
    if len(ordered) < 2:
        raise PairListError(f"{source} holds {len(ordered)} image(s) ({', '.join(ordered) or 'none'}); pairs need "
                            f"at least 2 (images are files ending in {', '.join(IMAGE_EXTENSIONS)})")
    repeated = sorted({name for name in ordered if ordered.count(name) > 1})
    if repeated:
        raise PairListError(f"{source}: image(s) {repeated[:4]} given more than once")
    return [(a, b) for i, a in enumerate(ordered) for b in ordered[i + 1:]]


def read_pairs(path: PathLike, images: Optional[PathLike] = None) -> list[Pair]:
    """A pair list: one ``name0 name1`` per line, names relative to the image folder; blank lines and ``#`` comments.

    The order of a pair is kept: image 0 is the first name (the motion is ``X1 = R X0 + t``). The same two images
    may appear once: ``b a`` after ``a b`` is a repetition too. Names are normalised (``posixpath.normpath``:
    ``./a.jpg`` and ``sub//a.jpg`` are ``a.jpg`` and ``sub/a.jpg``) before these checks and in the pairs returned.
    Names with spaces cannot be written (a line is split on whitespace).

    Args:
        path: the pair list (e.g. hloc's ``pairs-netvlad.txt``).
        images: the image folder; when given, every named image must be a file in it.

    Returns:
        The pairs in file order.

    Raises:
        PairListError: the file is missing or not text, a line does not hold exactly two names, pairs an image with
            itself, repeats a pair, names an image outside or missing from ``images``, or the list holds no pair;
            the message names the file and the line.

    Example:
        >>> import tempfile
        >>> path = Path(tempfile.mkdtemp()) / "pairs.txt"
        >>> _ = path.write_text("a.jpg b.jpg\\nb.jpg a.jpg\\n")
        >>> read_pairs(path)
        Traceback (most recent call last):
        ...
        kornia_fn.collection.PairListError: ...pairs.txt, line 2: pair 'b.jpg a.jpg' repeats line 1 ('a.jpg b.jpg')...
    """
    path = Path(path)
    if not path.is_file():
        raise PairListError(f"--pairs: no file {path}")
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()  # a byte order mark (Windows' editors) is none
    except UnicodeDecodeError as error:
        raise PairListError(f"{path}: not a text file of image pairs ({error.reason} at byte {error.start})") from None
    seen: dict[frozenset[str], tuple[int, str]] = {}
    pairs: list[Pair] = []
    for line_no, line in enumerate(lines, 1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        fields = text.split()
        if len(fields) != 2:
            spaces = ("; a name with spaces? names with spaces are not supported in a pair list: rename the images, "
                      "or match every pair of the folder with --exhaustive" if len(fields) > 2 else "")
            raise PairListError(f"{path}, line {line_no}: expected two image names 'name0 name1', got {len(fields)} "
                                f"field(s): {text[:80]!r} (one pair a line, names separated by whitespace{spaces})")
        for name in fields:
            try:
                check_image_name(name, path, line_no)
            except CalibrationFormatError as error:
                raise PairListError(str(error)) from None
        # './a.jpg', 'a.jpg' and 'sub//a.jpg' are one file: one name (before the self-pair and repetition checks)
        name0, name1 = fields = [posixpath.normpath(name) for name in fields]
        if name0 == name1:
            raise PairListError(f"{path}, line {line_no}: pairs image {name0!r} with itself ({text[:80]!r})")
        for name in fields:
            if images is not None and not (Path(images) / name).is_file():
                raise PairListError(f"{path}, line {line_no}: no image {name!r} in {images}")
        key = frozenset(fields)
        if key in seen:
            first_no, first = seen[key]
            raise PairListError(f"{path}, line {line_no}: pair '{name0} {name1}' repeats line {first_no} ({first!r}); "
                                "each pair of images may appear once (in either order)")
        seen[key] = (line_no, f"{name0} {name1}")
        pairs.append((name0, name1))
    if not pairs:
        raise PairListError(f"{path} lists no pair (expected lines 'name0 name1'; blank lines and '#' comments are "
                            "skipped)")
    return pairs


#: A pair whose camera centres are closer than this share of their mean distance to the world origin has no
#: usable baseline (the essential matrix is undefined) and is never selected.
MIN_RELATIVE_BASELINE = 1e-6


@dataclass(frozen=True)
class ImagePair:
    """A selected pair: image names (relative to the image folder) and why it was selected.

    Attributes:
        name0: image 0 (OANet's image 1).
        name1: image 1 (OANet's image 2).
        angle_deg: relative rotation angle in degrees.
        shared_points: 3D points seen by both (COLMAP covisibility), or ``None``.
    """

    name0: str
    name1: str
    angle_deg: float
    shared_points: Optional[int] = None


def _rotation_angle(pose_a: CameraPose, pose_b: CameraPose) -> float:
    """Relative rotation angle of two cameras in degrees."""
    R, _ = ground_truth_motion(pose_a.R, pose_a.t, pose_b.R, pose_b.t)
    return float(rotation_angle(R[None])[0])


def _baseline_ok(pose_a: CameraPose, pose_b: CameraPose) -> bool:
    """Whether the camera centres are apart (see :data:`MIN_RELATIVE_BASELINE`)."""
    centre_a, centre_b = -pose_a.R.T @ pose_a.t, -pose_b.R.T @ pose_b.t
    scale = max(float(centre_a.norm() + centre_b.norm()) / 2, 1e-12)
    return float((centre_a - centre_b).norm()) > MIN_RELATIVE_BASELINE * scale


def select_pairs_by_rotation(
    poses: Mapping[str, CameraPose], min_angle: float = 5.0, max_angle: float = 40.0
) -> list[ImagePair]:
    """Every pair of images whose relative rotation lies in ``[min_angle, max_angle]`` degrees, in file order.

    Args:
        poses: cameras by image name.
        min_angle: smallest relative rotation in degrees (near-identical views teach nothing).
        max_angle: largest relative rotation in degrees (SIFT rarely matches beyond ~40 degrees).

    Returns:
        The pairs ``(a, b)`` with ``a`` before ``b`` in ``poses``; pairs without a baseline are left out.
    """
    if not 0 <= min_angle <= max_angle:
        raise ValueError(f"need 0 <= min_angle <= max_angle, got {min_angle}, {max_angle}")
    names = list(poses)
    pairs = []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            angle = _rotation_angle(poses[a], poses[b])
            if min_angle <= angle <= max_angle and _baseline_ok(poses[a], poses[b]):
                pairs.append(ImagePair(a, b, angle))
    return pairs


def select_pairs_by_covisibility(
    images: Mapping[str, ColmapImage], poses: Mapping[str, CameraPose], min_shared: int = 100,
    min_angle: float = 0.0, max_angle: float = 180.0,
) -> list[ImagePair]:
    """Pairs of a COLMAP model that observe at least ``min_shared`` common 3D points, most shared first.

    Args:
        images: ``images.txt`` by name (:func:`kornia_fn.io.read_colmap_images`), for the observed point ids.
        poses: cameras by name (:func:`kornia_fn.io.read_colmap_model`).
        min_shared: the least number of shared 3D points.
        min_angle: also require this relative rotation at least (degrees).
        max_angle: and at most this.

    Returns:
        The pairs, sorted by decreasing number of shared points (ties in file order).
    """
    names = [name for name in images if name in poses]
    pairs = []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            shared = len(images[a].point3d_ids & images[b].point3d_ids)
            if shared < min_shared or not _baseline_ok(poses[a], poses[b]):
                continue
            angle = _rotation_angle(poses[a], poses[b])
            if min_angle <= angle <= max_angle:
                pairs.append(ImagePair(a, b, angle, shared))
    pairs.sort(key=lambda pair: -(pair.shared_points or 0))
    return pairs


def encode_indices(idxs: Any) -> dict[str, Any]:
    r"""Match indices as a small JSON object: ``{"dtype", "count", "base64"}``.

    ``base64`` holds the rows ``[index in image 0, index in image 1]`` one after the other (row-major), each index
    a little-endian ``uint16`` (``dtype`` ``"uint16"``) or, when one passes 65535, ``uint32``; ``count`` is the
    number of rows. 4 bytes a match (about 5.3 characters), against about 12 for two JSON lists.

    Args:
        idxs: the indices, a tensor or array (non-negative integers).

    Returns:
        The object, JSON values only.

    Raises:
        InputError: a negative index, or not :math:`(M, 2)`.

    Shape:
        - idxs: :math:`(M, 2)`

    Example:
        >>> encode_indices([[0, 3], [5, 1]])
        {'dtype': 'uint16', 'count': 2, 'base64': 'AAADAAUAAQA='}
        >>> decode_indices(encode_indices([[0, 3], [5, 70000]])).tolist()
        [[0, 3], [5, 70000]]
    """
    import numpy as np

    if hasattr(idxs, "detach"):
        idxs = idxs.detach().cpu().numpy()
    array = np.asarray(idxs, dtype=np.int64)
    if array.size == 0:
        array = array.reshape(0, 2)
    if array.ndim != 2 or array.shape[1] != 2:
        raise InputError(f"encode_indices: expected (M, 2) indices, got shape {tuple(array.shape)}")
    if array.size and array.min() < 0:
        raise InputError("encode_indices: negative index")
    dtype = "uint16" if not array.size or array.max() <= 0xFFFF else "uint32"
    data = array.astype("<u2" if dtype == "uint16" else "<u4").tobytes()
    return {"dtype": dtype, "count": int(array.shape[0]), "base64": base64.b64encode(data).decode("ascii")}


def decode_indices(obj: Mapping[str, Any]) -> Any:
    r"""The :math:`(M, 2)` int64 numpy array of :func:`encode_indices`' object.

    Raises:
        InputError: not such an object (unknown ``dtype``, a length that does not match ``count``).
    """
    import numpy as np

    dtypes = {"uint16": "<u2", "uint32": "<u4"}
    try:
        dtype, count, data = dtypes[obj["dtype"]], int(obj["count"]), base64.b64decode(obj["base64"], validate=True)
    except (KeyError, TypeError, ValueError):
        raise InputError(f"decode_indices: not an index object of encode_indices ({str(obj)[:60]})") from None
    array = np.frombuffer(data, dtype=dtype)
    if array.size != 2 * count:
        raise InputError(f"decode_indices: {array.size} indices for count {count} (expected {2 * count})")
    return array.reshape(count, 2).astype(np.int64)


def record_inlier_idxs(record: Mapping[str, Any]) -> Any:
    r"""The inlier matches of a results record of ``kornia-fn match --images``: :math:`(M, 2)` int64 rows
    ``[index in image 0's keypoints, index in image 1's]`` (FNFilter's robust inliers), or ``None`` for a record
    without them (``--no-inlier-indices``, or written before they were recorded)."""
    if record.get("inlier_idxs") is None:
        return None
    return decode_indices(record["inlier_idxs"])


def _header(settings: Mapping[str, Any], info: Mapping[str, Any]) -> dict[str, Any]:
    return {RESULTS_FORMAT: RESULTS_VERSION, "settings": dict(settings), "info": dict(info)}


def _encode(record: Mapping[str, Any]) -> bytes:
    return (json.dumps(record, separators=(", ", ": "), allow_nan=False) + "\n").encode("utf-8")


def _field_problem(record: Mapping[str, Any]) -> Optional[str]:
    """What is wrong with the fields of a record that the summaries read, or None: counts are integers, flags
    booleans, timings and pose errors numbers (a record edited by hand failed only after a whole run)."""
    def number(value: Any) -> bool:
        return isinstance(value, (int, float)) and not isinstance(value, bool)

    for key in ("num_inliers", "num_matches"):
        if key in record and not (isinstance(record[key], int) and not isinstance(record[key], bool)):
            return f"{key!r} is {record[key]!r}, not a whole number"
    for key in ("valid", "verified"):
        if key in record and not isinstance(record[key], bool):
            return f"{key!r} is {record[key]!r}, not true or false"
    timings = record.get("timings", {})
    if not isinstance(timings, dict) or not all(number(value) for value in timings.values()):
        return f"'timings' is {str(timings)[:60]}, not seconds by stage"
    truth = record.get("ground_truth")
    if truth is not None and not (isinstance(truth, dict) and number(truth.get("pose_error_deg", 0.0))):
        return f"'ground_truth' is {str(truth)[:60]}, without a pose error in degrees"
    return None


def _parse(path: Path, data: bytes) -> tuple[dict[str, Any], dict[Pair, dict[str, Any]], int, Optional[str]]:
    """Header, records by pair, the byte length of the whole lines to keep, and a note on a dropped last line."""
    lines = data.split(b"\n")
    # ``lines[-1]`` is what follows the last newline: empty for a whole file, else a half-written record.
    complete, tail = lines[:-1], lines[-1]
    not_ours = (f"{path} is not a results file of kornia-fn match (line 1 is not its header); it is left as it "
                f"was: give another --results file, or pass --overwrite to replace it")
    if not complete:
        raise ResultsFileError(not_ours)
    try:
        header = json.loads(complete[0])
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise ResultsFileError(not_ours) from None
    if not isinstance(header, dict) or RESULTS_FORMAT not in header or not isinstance(header.get("settings"), dict):
        raise ResultsFileError(not_ours)
    if header[RESULTS_FORMAT] != RESULTS_VERSION:
        raise ResultsFileError(f"{path}: results format version {header[RESULTS_FORMAT]!r}, this kornia_fn reads "
                               f"version {RESULTS_VERSION}; give another --results file or pass --overwrite")
    records: dict[Pair, dict[str, Any]] = {}
    lines_at: dict[Pair, int] = {}
    keep = len(complete[0]) + 1
    dropped: Optional[str] = None
    for index, raw in enumerate(complete[1:], 2):
        last = index == len(complete) and not tail
        try:
            record = json.loads(raw)
            pair = (record["name0"], record["name1"])
            if not all(isinstance(name, str) for name in pair):
                raise TypeError
        except (json.JSONDecodeError, UnicodeDecodeError, TypeError, KeyError):
            if last:  # a damaged last line (a power cut can leave zeros): dropped and redone, like a half line
                dropped = f"line {index} ({len(raw)} bytes) is not a whole record"
                break
            raise ResultsFileError(f"{path}, line {index}: not a record of kornia-fn match ({raw[:60]!r}); the file "
                                   "is damaged before its last line and left as it was") from None
        problem = _field_problem(record)
        if problem is not None:
            raise ResultsFileError(f"{path}, line {index}: pair '{pair[0]} {pair[1]}': {problem}; the file was edited "
                                   "by hand or damaged: mend the line or pass --overwrite")
        if pair in records:
            raise ResultsFileError(f"{path}, line {index}: pair '{pair[0]} {pair[1]}' is recorded twice (first on line "
                                   f"{lines_at[pair]}); the file was written by two runs at once or edited by hand")
        records[pair], lines_at[pair] = record, index
        keep += len(raw) + 1
    if tail and dropped is None:
        dropped = f"its last line ({len(tail)} bytes) was cut short"
    return header, records, keep, dropped


def read_results(path: PathLike) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The header and the pair records of a results file of ``kornia-fn match``, without changing it.

    Args:
        path: the ``.jsonl`` file.

    Returns:
        The header (``settings`` and ``info``) and the records in file order (a cut-short last line left out).

    Raises:
        ResultsFileError: the file is not one of ours, or damaged before its last line.
        FileNotFoundError: no file at ``path``.
    """
    path = Path(path)
    header, records, _, _ = _parse(path, path.read_bytes())
    return header, list(records.values())


def _differences(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    keys = [key for key in (*old, *(k for k in new if k not in old)) if old.get(key) != new.get(key)]
    return [f"{key}: {old.get(key)!r} in the file, {new.get(key)!r} now" for key in keys]


class ResultsFile:
    """A results file of JSON lines, opened for appending one record per finished pair; resumable.

    Opening it creates the file with its header (atomically, :mod:`kornia_fn.atomic`), or reads an existing one:
    its records become :attr:`done`, a half-written last line is cut off (:attr:`dropped` says what was dropped)
    and its settings must equal ``settings``. While open, the file is locked against a second writer (on systems
    with ``fcntl``).

    Args:
        path: the ``.jsonl`` file.
        settings: what decides the results (weights, features, calibration, ...), JSON values; stored in the
            header and compared on resume.
        overwrite: start the file afresh, replacing an existing one (its records are lost).
        info: stored in the header, never compared (paths, device, versions).

    Raises:
        OutputPathError: ``path`` is a folder or cannot be written.
        ResultsFileError: the file is not one of ours, is damaged before its last line, is being written by another
            process, or was written with other settings (the message lists them), and ``overwrite`` is False.
    """

    def __init__(self, path: PathLike, settings: Mapping[str, Any], overwrite: bool = False,
                 info: Optional[Mapping[str, Any]] = None) -> None:
        self.path = Path(path)
        self.settings = json.loads(json.dumps(dict(settings)))  # as it reads back: tuples become lists
        self.done: dict[Pair, dict[str, Any]] = {}
        self.dropped: Optional[str] = None
        self.created = False
        self._fd: Optional[int] = None
        header = _header(self.settings, info or {})
        if overwrite or not (self.path.exists() or self.path.is_symlink()):
            check_output_path(self.path, overwrite=overwrite)
            if self.path.is_file():  # never replace a file another run is appending to
                self._fd = os.open(self.path, os.O_RDONLY)
                try:
                    self._lock()
                finally:
                    self.close()
            with atomic_output(self.path, overwrite=overwrite) as temporary:
                temporary.write_bytes(_encode(header))
            self.created = True
        elif not self.path.is_file():
            check_output_path(self.path)  # a folder or a special file: OutputPathError names it
        self._fd = os.open(self.path, os.O_RDWR)
        try:
            self._lock()
            self._load()
        except BaseException:
            self.close()
            raise

    def _lock(self) -> None:
        try:
            import fcntl
        except ImportError:  # pragma: no cover - Windows: no lock
            return
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ResultsFileError(f"{self.path} is being written by another kornia-fn match; wait for it to end, "
                                   "or give another --results file") from None

    def _load(self) -> None:
        size = os.fstat(self._fd).st_size
        data = os.pread(self._fd, size, 0) if size else b""
        header, self.done, keep, self.dropped = _parse(self.path, data)
        differences = _differences(header["settings"], self.settings)
        if differences:
            raise ResultsFileError(
                f"{self.path} holds results of other settings ({'; '.join(differences)}); its {len(self.done)} "
                "record(s) are not mixed with new ones: pass --overwrite to start it afresh, or give another "
                "--results file"
            )
        if keep < size:  # the half-written last line goes, so that the next record starts on a line of its own
            os.ftruncate(self._fd, keep)
            os.fsync(self._fd)
        os.lseek(self._fd, 0, os.SEEK_END)

    def append(self, record: Mapping[str, Any]) -> None:
        """Appends one pair's record (``name0``, ``name1`` and any JSON values) and syncs it to disk.

        Raises:
            ResultsFileError: the pair is recorded already.
            ValueError: the record holds NaN or inf (write ``None`` instead).
        """
        pair = (record["name0"], record["name1"])
        if pair in self.done:
            raise ResultsFileError(f"{self.path}: pair '{pair[0]} {pair[1]}' is recorded already")
        data = _encode(record)
        view = memoryview(data)
        while view:
            written = os.write(self._fd, view)
            view = view[written:]
        os.fsync(self._fd)
        self.done[pair] = json.loads(data)

    def pending(self, pairs: Iterable[Pair]) -> list[Pair]:
        """The ``pairs`` not recorded yet, in their order."""
        return [pair for pair in pairs if pair not in self.done]

    def discard(self) -> None:
        """Closes the file and, when this object created it and it holds no record, removes it: what a run refused
        after opening the file (before its first pair) calls, so that no header-only file is left behind."""
        created_empty = self.created and not self.done and self._fd is not None
        self.close()
        if created_empty:
            self.path.unlink(missing_ok=True)

    def close(self) -> None:
        """Releases the lock and closes the file (records are on disk already)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "ResultsFile":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - a forgotten close
        if getattr(self, "_fd", None) is not None:
            self.close()
