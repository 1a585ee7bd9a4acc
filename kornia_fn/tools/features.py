"""The features of the tools: one image's keypoints and descriptors, and the cache that computes them once per image.

``kornia-fn match`` (two images and ``--images``) and ``kornia-fn dump`` find their keypoints here, so that the same
image gives the same keypoints in each. The settings are :mod:`kornia_fn.matching`'s: OpenCV SIFT as in OANet's
dumps (:func:`~kornia_fn.matching.opencv_sift_features`), or Kornia's :class:`~kornia.feature.SIFTFeature` with
the defaults of :func:`~kornia_fn.matching.sift_features` (built per image, a few milliseconds: no copy of its
settings here), or ALIKED (``--features aliked``, ALIKED-N16, or ``aliked-t16``, the small one:
:func:`~kornia_fn.matching.load_aliked`, weights read from the torch hub cache, never downloaded), matched by mutual
nearest neighbours (:func:`~kornia_fn.matching.match_features`) or, with ``--matcher lightglue``, by Kornia's
LightGlue for ALIKED (:func:`load_matcher`, :func:`~kornia_fn.matching.load_lightglue`: its weights likewise).
"""

from __future__ import annotations

import argparse
import contextlib
import time
from collections import Counter, OrderedDict
from collections.abc import Iterable, Iterator
from types import SimpleNamespace
from typing import Any, Callable, NamedTuple, Optional, Union

import numpy as np
import torch

from kornia_fn.matching import (ALIKED_MODELS, FEATURES, LIGHTGLUE_FEATURES, MATCHERS, aliked_features,
                                lightglue_checkpoint, load_aliked, load_lightglue, opencv_sift_features, sift_features)
from kornia_fn.tools import DEFAULT_NUM_FEATURES, positive_int

__all__ = ["MAX_NUM_FEATURES", "FeatureCache", "ImageFeatures", "add_feature_arguments", "check_feature_arguments",
           "image_features", "image_threads", "load_detector", "load_matcher", "matcher_name", "matcher_setting",
           "num_features_argument", "synchronize"]

#: The most keypoints per image ``--num-features`` takes: OpenCV's ``nfeatures`` is a C ``int``, and Kornia's SIFT
#: allocates for every keypoint asked for (2**31 tried to allocate terabytes); a million is far above any image's.
MAX_NUM_FEATURES = 1_000_000


def num_features_argument(text: str) -> int:
    """``--num-features``: an integer from 1 to :data:`MAX_NUM_FEATURES`.

    Example:
        >>> num_features_argument("2000")
        2000
    """
    value = positive_int(text)
    if value > MAX_NUM_FEATURES:
        raise argparse.ArgumentTypeError(f"must be at most {MAX_NUM_FEATURES:,} keypoints per image, got {value:,}")
    return value


def add_feature_arguments(parser: argparse.ArgumentParser) -> None:
    """``--features``, ``--num-features`` and ``--matcher``, the same options and defaults in every tool that finds
    keypoints; :func:`check_feature_arguments` checks them together once parsed.

    Example:
        >>> parser = argparse.ArgumentParser()
        >>> add_feature_arguments(parser)
        >>> args = parser.parse_args([])
        >>> args.features, args.num_features, args.matcher
        ('opencv-sift', 2000, None)
    """
    parser.add_argument("--features", choices=FEATURES, default="opencv-sift",
                        help="keypoints: OpenCV SIFT (as OANet's training data), Kornia's SIFTFeature, or Kornia's "
                             "ALIKED (aliked: ALIKED-N16; aliked-t16: the small one), matched by mutual nearest "
                             "neighbours unless --matcher says otherwise; ALIKED's weights are read from "
                             "torch.hub.get_dir()/checkpoints")
    parser.add_argument("--num-features", type=num_features_argument, default=DEFAULT_NUM_FEATURES,
                        help=f"keypoints per image (1 to {MAX_NUM_FEATURES:,})")
    parser.add_argument("--matcher", choices=MATCHERS, default=None,
                        help="how ALIKED features are matched: mnn (mutual nearest neighbours, the default) or "
                             "lightglue (Kornia's LightGlue for ALIKED-N16, --features aliked only; its weights are "
                             f"read from torch.hub.get_dir()/checkpoints/{lightglue_checkpoint('aliked').name}, "
                             "never downloaded: docs/tutorial.md). SIFT takes no --matcher: every keypoint is matched "
                             "to its nearest neighbour, Lowe's ratio and the mutual flag kept")


def check_feature_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuses, as a usage error (exit code 2), a ``--matcher`` that ``--features`` do not take, and
    ``--pretrained sift`` (weights that read SIFT's side inputs) with ALIKED's features.

    SIFT has one matching (every keypoint to its nearest neighbour, with the Lowe ratio and mutual flag of the
    ``sift`` weights' side inputs; Kornia's LightGlue for SIFT needs each keypoint's scale and orientation, which
    the tools do not keep), and LightGlue's ALIKED weights take ALIKED-N16's 128-D descriptors, not ``aliked-t16``'s
    64-D ones.

    Example:
        >>> parser = argparse.ArgumentParser()
        >>> add_feature_arguments(parser)
        >>> check_feature_arguments(parser, parser.parse_args(["--features", "aliked", "--matcher", "lightglue"]))
    """
    if getattr(args, "pretrained", None) == "sift" and args.features in ALIKED_MODELS:
        parser.error(f"--pretrained sift takes SIFT's side inputs (Lowe's ratio and the mutual flag of every match), "
                     f"which --features {args.features}'s matches do not carry; give --pretrained any (the weights "
                     "for keypoints alone) or auto, or --features opencv-sift")
    if args.matcher is None:
        return
    if args.features not in ALIKED_MODELS:
        parser.error(f"--matcher {args.matcher} is for ALIKED features (--features {' / '.join(ALIKED_MODELS)}); "
                     f"--features {args.features} is matched one way only: every keypoint to its nearest neighbour, "
                     "with Lowe's ratio and the mutual flag (the 'sift' weights' side inputs). Drop --matcher, or "
                     "give --features aliked")
    if args.matcher == "lightglue" and args.features not in LIGHTGLUE_FEATURES:
        parser.error(f"--matcher lightglue: Kornia's LightGlue for ALIKED was trained on ALIKED-N16's 128-D "
                     f"descriptors (--features {' / '.join(LIGHTGLUE_FEATURES)}); --features {args.features} gives "
                     "other ones. Give --features aliked, or --matcher mnn")


def matcher_name(features: str, matcher: Optional[str]) -> str:
    """How ``features`` are matched, by name, for a tool's output: ``"nearest-neighbour"`` (SIFT), ``"mnn"`` or
    ``"lightglue"`` (ALIKED, ``--matcher``; ``None`` is ``"mnn"``).

    Example:
        >>> matcher_name("opencv-sift", None), matcher_name("aliked", None), matcher_name("aliked", "lightglue")
        ('nearest-neighbour', 'mnn', 'lightglue')
    """
    if features not in ALIKED_MODELS:
        return "nearest-neighbour"
    return matcher or MATCHERS[0]


def matcher_setting(matcher: Optional[str]) -> Optional[str]:
    """``--matcher`` as the tools record it among the settings a rerun must repeat: ``"lightglue"``, else ``None``
    (the features' own matching: SIFT's nearest neighbours, ALIKED's mutual ones), the value of the files written
    before the flag, which resume as they did.

    Example:
        >>> matcher_setting(None), matcher_setting("mnn"), matcher_setting("lightglue")
        (None, None, 'lightglue')
    """
    return matcher if matcher is not None and matcher != MATCHERS[0] else None


def synchronize(device: torch.device) -> None:
    """Waits for the work queued on a CUDA ``device`` (for timings); nothing on other devices."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def load_detector(features: str, num_features: int,
                  device: Union[str, torch.device] = "cpu") -> Optional[torch.nn.Module]:
    """The network of learned ``features`` (ALIKED, :func:`~kornia_fn.matching.load_aliked`), ``None`` for SIFT.

    Raises:
        ValueError: ``features`` is not one of :data:`kornia_fn.matching.FEATURES`.
        MissingWeightsError: ALIKED's weights are not in the torch hub cache (the message names the path).

    Example:
        >>> load_detector("opencv-sift", 2000) is None
        True
    """
    if features not in FEATURES:
        raise ValueError(f"unknown features {features!r}; choose from {FEATURES}")
    if features not in ALIKED_MODELS:
        return None
    return load_aliked(ALIKED_MODELS[features], num_features, device)


def load_matcher(features: str, matcher: Optional[str],
                 device: Union[str, torch.device] = "cpu") -> Optional[torch.nn.Module]:
    """LightGlue's network for ``--matcher lightglue`` (:func:`~kornia_fn.matching.load_lightglue`), ``None`` for the
    features' own matching; pass it to :func:`~kornia_fn.matching.match_features` as ``lightglue``.

    Raises:
        ValueError: ``matcher`` is not one of :data:`kornia_fn.matching.MATCHERS`, or LightGlue for ``features``
            it has no weights for (:func:`check_feature_arguments` refuses it on the command line).
        MissingWeightsError: LightGlue's weights are not in the torch hub cache (the message names the path).

    Example:
        >>> load_matcher("aliked", "mnn") is None
        True
    """
    if matcher is not None and matcher not in MATCHERS:
        raise ValueError(f"unknown matcher {matcher!r}; choose from {MATCHERS}")
    if matcher != "lightglue":
        return None
    return load_lightglue(features, device)


def image_features(gray: np.ndarray, features: str, num_features: int,
                   device: Union[str, torch.device] = "cpu",
                   detector: Optional[torch.nn.Module] = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Keypoints and descriptors of one grayscale image, by the name of the features.

    Args:
        gray: ``uint8`` grayscale image.
        features: ``"opencv-sift"`` (OANet's settings), ``"kornia-sift"`` (:func:`kornia_fn.matching.sift_features`),
            ``"aliked"`` or ``"aliked-t16"`` (:func:`kornia_fn.matching.aliked_features`, on the gray image).
        num_features: keypoints per image.
        device: where Kornia's SIFT and ALIKED run; OpenCV's runs on the CPU.
        detector: ALIKED's network (:func:`load_detector`), to load its weights once for many images; loaded here
            when ``None``.

    Returns:
        ``keypoints`` :math:`(N, 2)` pixels and ``descriptors`` :math:`(N, D)`, on ``device`` for Kornia's SIFT,
        on the CPU for OpenCV's.

    Raises:
        ValueError: ``features`` is not one of :data:`kornia_fn.matching.FEATURES`.
        MissingWeightsError: ALIKED's weights are not in the torch hub cache.

    Shape:
        - gray: :math:`(H, W)`
        - Output: :math:`(N, 2)`, :math:`(N, D)`

    Example:
        >>> gray = (np.random.default_rng(0).random((64, 64)) * 255).astype(np.uint8)
        >>> kps, descs = image_features(gray, "kornia-sift", 30)
        >>> kps.shape[0] == descs.shape[0] <= 30, descs.shape[1]
        (True, 128)
    """
    if features not in FEATURES:
        raise ValueError(f"unknown features {features!r}; choose from {FEATURES}")
    with torch.inference_mode():
        if features == "opencv-sift":
            return opencv_sift_features(gray, num_features)
        tensor = torch.from_numpy(np.ascontiguousarray(gray)).float()[None, None].to(device) / 255.0
        if features in ALIKED_MODELS:
            return aliked_features(tensor, detector if detector is not None
                                   else load_detector(features, num_features, device))
        return sift_features(tensor, num_features)


@contextlib.contextmanager
def image_threads(threads: int, features: str) -> Iterator[Any]:
    """Something whose ``map`` gives its results in order, computed ``threads`` images at a time for OpenCV's SIFT
    (OpenCV releases Python's lock: the same keypoints as one at a time), one at a time (the builtin ``map``) for
    torch's features, which run on torch's own threads; the images not yet started are cancelled when the caller
    stops (an error, Ctrl-C).

    Example:
        >>> with image_threads(2, "opencv-sift") as pool:
        ...     list(pool.map(lambda x: x * x, [1, 2, 3]))
        [1, 4, 9]
    """
    if threads <= 1 or features != "opencv-sift":
        yield SimpleNamespace(map=map)
        return
    from concurrent.futures import ThreadPoolExecutor

    pool = ThreadPoolExecutor(threads, thread_name_prefix="kornia-fn-features")
    try:
        yield pool
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


class ImageFeatures(NamedTuple):
    """The features of one image and what its intrinsics need.

    Attributes:
        keypoints: :math:`(N, 2)` pixels of the image as loaded (after any downscaling).
        descriptors: :math:`(N, D)`.
        scale: ``(sx, sy)``, loaded size over the size the intrinsics belong to (:func:`kornia_fn.io.scale_intrinsics`).
        size: ``(height, width)`` the intrinsics belong to (the image file's, unless a calibration says otherwise).
    """

    keypoints: torch.Tensor
    descriptors: torch.Tensor
    scale: tuple[float, float]
    size: tuple[int, int]

    @property
    def hw(self) -> tuple[int, int]:
        """``(height, width)`` of the image as loaded, where the keypoints were found (LightGlue's image size).

        Example:
            >>> ImageFeatures(torch.zeros(0, 2), torch.zeros(0, 8), (0.5, 0.25), (800, 600)).hw
            (200, 300)
        """
        return round(self.size[0] * self.scale[1]), round(self.size[1] * self.scale[0])


#: ``load(name) -> (gray uint8 image, (sx, sy), (height, width))``: how a tool reads its images.
Loader = Callable[[str], tuple[np.ndarray, tuple[float, float], tuple[int, int]]]


class FeatureCache:
    """Each image's features computed once per run: kept while a pending pair needs them, at most ``max_images``.

    An image goes when its last pending pair is done (``uses`` counts them, :meth:`release` counts down), or, past
    ``max_images`` images, the least recently used one goes (computed again if a pair needs it later: the same
    features: SIFT and ALIKED are deterministic). ALIKED's network is loaded once, here (a missing weights file is
    told before any image is read).

    Args:
        load: how the tool reads an image (:data:`Loader`); its errors reach the caller of :meth:`get`.
        features: one of :data:`kornia_fn.matching.FEATURES` (:func:`image_features`).
        num_features: keypoints per image.
        device: where Kornia's SIFT and ALIKED run and the features are kept.
        uses: the number of pending pairs of each image; ``None`` keeps every image until ``max_images``.
        max_images: the most images kept; ``None``: no bound.

    Example:
        >>> gray = np.zeros((32, 32), dtype=np.uint8)
        >>> cache = FeatureCache(lambda name: (gray, (1.0, 1.0), (32, 32)), "opencv-sift", 10,
        ...                      uses=Counter({"a.png": 2}))
        >>> first, seconds = cache.get("a.png")
        >>> cache.get("a.png")[1], first.size
        (0.0, (32, 32))
    """

    def __init__(self, load: Loader, features: str, num_features: int, device: Union[str, torch.device] = "cpu",
                 uses: Optional[Counter] = None, max_images: Optional[int] = None) -> None:
        if features not in FEATURES:
            raise ValueError(f"unknown features {features!r}; choose from {FEATURES}")
        self.load, self.features, self.num_features = load, features, num_features
        self.device, self.uses, self.max_images = torch.device(device), uses, max_images
        self.detector = load_detector(features, num_features, device)
        self._cache: OrderedDict[str, ImageFeatures] = OrderedDict()
        self._prefetched: dict[str, float] = {}  # seconds of images prefetch() computed, not yet got

    def get(self, name: str) -> tuple[ImageFeatures, float]:
        """The features of ``name`` and the seconds spent computing them (0 when cached; for an image
        :meth:`prefetch` computed, its seconds there, once)."""
        if name in self._cache:
            self._cache.move_to_end(name)
            return self._cache[name], self._prefetched.pop(name, 0.0)
        entry, seconds = self._compute(name)
        self._keep(name, entry)
        return entry, seconds

    def prefetch(self, names: Iterable[str], threads: int) -> None:
        """Computes the features of those of ``names`` not kept yet, ``threads`` images at a time
        (:func:`image_threads`: OpenCV's SIFT only); an image that cannot be read is left for :meth:`get` to raise."""
        missing = [name for name in dict.fromkeys(names) if name not in self._cache]
        if threads <= 1 or self.features != "opencv-sift" or len(missing) < 2:
            return

        def computed(name: str) -> Optional[tuple[ImageFeatures, float]]:
            try:
                return self._compute(name)
            except Exception:  # noqa: BLE001 - get() computes it again and raises the loader's own error
                return None

        with image_threads(min(threads, len(missing)), self.features) as pool:
            for name, result in zip(missing, pool.map(computed, missing)):
                if result is not None:
                    self._keep(name, result[0])
                    self._prefetched[name] = result[1]

    def _compute(self, name: str) -> tuple[ImageFeatures, float]:
        begin = time.perf_counter()
        gray, scale, size = self.load(name)
        keypoints, descriptors = image_features(gray, self.features, self.num_features, self.device,
                                                 self.detector)
        entry = ImageFeatures(keypoints.to(self.device), descriptors.to(self.device), scale, size)
        synchronize(self.device)
        return entry, time.perf_counter() - begin

    def _keep(self, name: str, entry: ImageFeatures) -> None:
        self._cache[name] = entry
        if self.max_images is not None and len(self._cache) > self.max_images:
            dropped, _ = self._cache.popitem(last=False)
            self._prefetched.pop(dropped, None)

    def release(self, names: Iterable[str]) -> None:
        """One pending pair of each of ``names`` is done; an image goes when no pending pair needs it."""
        if self.uses is None:
            return
        for name in names:
            self.uses[name] -= 1
            if self.uses[name] <= 0:
                self._cache.pop(name, None)
                self._prefetched.pop(name, None)
