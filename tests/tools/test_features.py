"""The tools' SIFT (kornia_fn/tools/features.py): one image's features by name, the cache of match and dump."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
import torch

from kornia_fn.matching import opencv_sift_features, sift_features
from kornia_fn.tools.features import FeatureCache, image_features

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _gray(seed: int) -> np.ndarray:
    """A blurred random image: corners and blobs for SIFT."""
    import cv2

    noise = (np.random.default_rng(seed).random((96, 96)) * 255).astype(np.uint8)
    return cv2.GaussianBlur(noise, (0, 0), 2.0)


def test_image_features_are_the_library_sift_with_its_defaults() -> None:
    gray = _gray(0)
    for features, (kps, descs) in (("opencv-sift", opencv_sift_features(gray, 60)),
                                   ("kornia-sift", sift_features(torch.from_numpy(gray).float()[None, None] / 255.0,
                                                                 60))):
        got = image_features(gray, features, 60)
        assert kps.shape[0] > 10, features
        torch.testing.assert_close(got[0], kps, rtol=0, atol=0)
        torch.testing.assert_close(got[1], descs, rtol=0, atol=0)
    with pytest.raises(ValueError, match="unknown features 'orb'"):
        image_features(gray, "orb", 60)


def test_the_cache_computes_each_image_once_while_pairs_need_it() -> None:
    loads: list[str] = []
    images = {"a": _gray(1), "b": _gray(2), "c": _gray(3)}

    def load(name: str):
        loads.append(name)
        return images[name], (0.5, 0.5), (192, 192)

    cache = FeatureCache(load, "opencv-sift", 40, uses=Counter({"a": 2, "b": 1, "c": 1}))
    first, seconds = cache.get("a")
    assert seconds > 0 and first.scale == (0.5, 0.5) and first.size == (192, 192)
    again, seconds = cache.get("a")
    assert seconds == 0.0 and again is first and loads == ["a"]
    cache.get("b")
    cache.release(("a", "b"))  # pair (a, b) done: b has no pair left, a one
    cache.get("a")
    cache.get("b")
    assert loads == ["a", "b", "b"]
    cache.release(("a", "c"))
    recomputed, _ = cache.get("a")  # its last pair is done: computed again, the same features
    assert loads == ["a", "b", "b", "a"]
    torch.testing.assert_close(recomputed.keypoints, first.keypoints, rtol=0, atol=0)


def test_the_cache_keeps_at_most_max_images() -> None:
    loads: list[str] = []

    def load(name: str):
        loads.append(name)
        return _gray(ord(name)), (1.0, 1.0), (96, 96)

    cache = FeatureCache(load, "opencv-sift", 20, max_images=2)
    for name in "abab":
        cache.get(name)
    cache.get("c")  # a is the least recently used: it goes
    cache.get("b")
    cache.get("a")
    assert loads == ["a", "b", "c", "a"]


def test_prefetch_in_threads_gives_what_get_computes_and_leaves_unreadable_images_to_get() -> None:
    loads: list[str] = []
    images = {"a": _gray(4), "b": _gray(5), "c": _gray(6)}

    def load(name: str):
        loads.append(name)
        if name == "bad":
            raise FileNotFoundError("bad: cannot read")
        return images[name], (1.0, 1.0), (96, 96)

    alone = {name: FeatureCache(load, "opencv-sift", 40).get(name)[0] for name in images}
    loads.clear()
    cache = FeatureCache(load, "opencv-sift", 40, uses=Counter({"a": 1, "b": 1, "c": 1, "bad": 1}))
    cache.prefetch(["a", "b", "a", "bad", "c"], threads=2)
    assert sorted(loads) == ["a", "b", "bad", "c"]
    for name in images:
        entry, seconds = cache.get(name)
        assert seconds > 0, name  # the seconds prefetch spent, reported once
        assert cache.get(name)[1] == 0.0
        for got, expected in zip(entry[:2], alone[name][:2]):
            torch.testing.assert_close(got, expected, rtol=0, atol=0)
    with pytest.raises(FileNotFoundError, match="bad: cannot read"):
        cache.get("bad")
    loads.clear()
    cache.prefetch(["a", "b"], threads=2)  # kept: nothing computed again
    FeatureCache(load, "kornia-sift", 40).prefetch(["a", "b"], threads=2)  # torch's features: get computes them
    assert loads == []
