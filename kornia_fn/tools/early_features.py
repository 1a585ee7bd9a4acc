"""OpenCV SIFT of a fresh ``kornia-fn reconstruct`` run's images, begun before torch is imported.

Importing torch takes over a second on one core while the other idles. :func:`start` reads the command line for the
few options that decide the features (a hint: a line it cannot read starts nothing), and where the run will compute
every image's OpenCV SIFT (``--exhaustive``, ``--features opencv-sift``, no ``OUT/features.pt`` or ``--overwrite``)
it reads and describes the images one at a time in a thread, OpenCV on one thread, while the main thread imports
torch and loads the filter. :func:`kornia_fn.tools.reconstruct.load_images` then takes each image it finds done or
under way (:meth:`EarlyFeatures.take`), the same arrays the run computes itself (:func:`kornia_fn.io.images.read_gray`,
:func:`kornia_fn.opencv_sift.detect_sift`), and computes the others as before. An image is taken only where the
parsed arguments give the same folder, image size and number of keypoints and the file is unchanged since it was
read (its size and modification time); a failure here (an unreadable file) is left for the run to meet and report.

Nothing here imports torch (tests/tools/test_early_features.py checks it).
"""

from __future__ import annotations

import argparse
import os
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any, NamedTuple, Optional, Sequence

from kornia_fn.tools import DEFAULT_MAX_SIZE, DEFAULT_NUM_FEATURES, max_size_argument, positive_int

__all__ = ["EarlyFeatures", "EarlyImage", "start"]


class EarlyImage(NamedTuple):
    """One image read and described early: the ``(height, width)`` of the grayscale image the features are found
    in (the image itself is not kept), its scale factors, and OpenCV SIFT's keypoints :math:`(N, 2)` and
    descriptors :math:`(N, 128)`, float32 arrays."""

    size: tuple[int, int]
    scale: tuple[float, float]
    keypoints: Any
    descriptors: Any


class _Settings(NamedTuple):
    folder: Path
    max_size: Optional[int]
    num_features: int


def _file_state(path: Path) -> tuple[int, int]:
    status = os.stat(path)
    return status.st_size, status.st_mtime_ns


def _described(path: Path, max_size: Optional[int], num_features: int) -> tuple[EarlyImage, tuple[int, int]]:
    from kornia_fn.io.images import read_gray
    from kornia_fn.opencv_sift import detect_sift

    state = _file_state(path)
    gray, sx, sy = read_gray(path, max_size)
    keypoints, descriptors = detect_sift(gray, num_features)
    return EarlyImage(gray.shape[:2], (sx, sy), keypoints, descriptors), state


class EarlyFeatures:
    """The images of ``names`` in ``folder`` read (at most ``max_size``) and described by OpenCV's SIFT
    (``num_features``) one after the other in a thread, OpenCV on one thread of its own meanwhile."""

    def __init__(self, folder: Path, names: Sequence[str], max_size: Optional[int], num_features: int) -> None:
        import cv2

        self.settings = _Settings(Path(folder), max_size, num_features)
        self._cv2_threads = cv2.getNumThreads()
        cv2.setNumThreads(1)  # the other core is importing torch; the keypoints are the same at any count
        self._lock = threading.Lock()
        self._released = False
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="kornia-fn-early-sift")
        self._futures: dict[str, Future] = {
            name: self._pool.submit(_described, self.settings.folder / name, max_size, num_features) for name in names}

    def take(self, folder: Path, name: str, max_size: Optional[int], num_features: int) -> Optional[EarlyImage]:
        """Image ``name``'s early features, waiting for them if under way; ``None`` where they were not begun (each
        call first cancels every image not begun, so that the caller computes those), are of other settings, failed,
        or the file changed since."""
        self.release()
        with self._lock:
            future = self._futures.pop(name, None)
        if future is None or future.cancelled() or _Settings(Path(folder), max_size, num_features) != self.settings:
            return None
        try:
            image, state = future.result()
            return image if _file_state(self.settings.folder / name) == state else None
        except Exception:  # the run reads the file itself and reports what is wrong with it
            return None

    def release(self) -> None:
        """Cancels the images not begun and gives OpenCV its threads back (the run's own image threads take over)."""
        import cv2

        with self._lock:
            if self._released:
                return
            self._released = True
            for future in self._futures.values():
                future.cancel()
            cv2.setNumThreads(self._cv2_threads)

    def close(self) -> None:
        """:meth:`release`, then waits for the image under way and the thread's end: none is left (the pair stage
        forks). What is done can still be taken."""
        self.release()
        self._pool.shutdown(wait=True)

    def __enter__(self) -> "EarlyFeatures":
        return self

    def __exit__(self, *_: Any) -> None:
        self.close()


class _QuietParser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise ValueError(message)


def _hint(argv: Sequence[str]) -> Optional[argparse.Namespace]:
    """The options of ``argv`` that decide the features, or ``None`` where they cannot be read; the rest is left
    to the command's own parser (which also reports any error)."""
    parser = _QuietParser(add_help=False, allow_abbrev=False)
    parser.add_argument("--images", type=Path)
    parser.add_argument("--out", type=Path)
    parser.add_argument("--exhaustive", action="store_true")
    parser.add_argument("--overwrite", action="store_true")
    parser.add_argument("--features", default="opencv-sift")
    parser.add_argument("--num-features", type=positive_int, default=DEFAULT_NUM_FEATURES)
    parser.add_argument("--max-size", type=max_size_argument, default=DEFAULT_MAX_SIZE)
    parser.add_argument("-h", "--help", action="store_true")
    try:
        args, _ = parser.parse_known_args(list(argv))
    except (ValueError, argparse.ArgumentError, TypeError):
        return None
    return args


def start(argv: Sequence[str]) -> Optional[EarlyFeatures]:
    """:class:`EarlyFeatures` of the images ``kornia-fn reconstruct ARGV`` will describe, or ``None`` where it may not
    describe them all with OpenCV's SIFT (``--pairs``, other ``--features``, a resumed ``OUT`` holding its
    features file) or ``argv`` cannot be read."""
    from kornia_fn.io.images import image_files
    from kornia_fn.tools.reconstruct_folder import FEATURES_FILE

    args = _hint(argv)
    if (args is None or args.help or not args.exhaustive or args.features != "opencv-sift" or args.images is None
            or args.out is None or not args.images.is_dir()
            or (not args.overwrite and (args.out / FEATURES_FILE).exists())):
        return None
    try:
        names = image_files(args.images)
    except OSError:
        return None
    return EarlyFeatures(args.images, names, args.max_size, args.num_features) if len(names) >= 2 else None
