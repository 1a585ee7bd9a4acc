"""OpenCV's SIFT as the tools and :func:`kornia_fn.matching.opencv_sift_features` run it, on numpy arrays.

No torch here: ``kornia-fn reconstruct`` runs it on its images while torch is still being imported
(:mod:`kornia_fn.tools.early_features`); :func:`kornia_fn.matching.opencv_sift_features` gives the same as tensors.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["OANET_CONTRAST_THRESHOLD", "as_gray_uint8", "detect_sift"]

#: OpenCV's ``contrastThreshold`` in OANet's dumps: weak keypoints kept too (OpenCV's default is 0.04).
OANET_CONTRAST_THRESHOLD = 1e-5


def as_gray_uint8(image: Any, name: str = "image") -> np.ndarray:
    """``image`` as the ``uint8`` grayscale ``(H, W)`` array OpenCV's SIFT takes: BGR(A) converted by OpenCV, float
    images in [0, 1] scaled to [0, 255], others clipped to it.

    Raises:
        ValueError: not an ``(H, W)``, ``(H, W, 1)``, ``(H, W, 3)`` or ``(H, W, 4)`` image (``name`` says which).

    Example:
        >>> as_gray_uint8(np.full((2, 3), 0.5)).tolist()
        [[127, 127, 127], [127, 127, 127]]
    """
    import cv2

    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[..., 0]
    if image.ndim == 3 and image.shape[2] in (3, 4):
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if image.ndim != 2:
        raise ValueError(f"opencv_sift_matches: {name} must be an (H, W) or (H, W, 3) image, got {image.shape}")
    if image.dtype != np.uint8:
        if np.issubdtype(image.dtype, np.floating) and image.size and float(image.max()) <= 1.0:
            image = image * 255.0
        image = np.clip(image, 0, 255).astype(np.uint8)
    return image


def detect_sift(image: Any, num_features: int = 2000,
                contrast_threshold: float = OANET_CONTRAST_THRESHOLD) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV SIFT keypoints and descriptors of one image: ``cv2.SIFT_create(nfeatures=num_features,
    contrastThreshold=contrast_threshold)``; OpenCV may return a few more keypoints than ``num_features`` (ties in
    response) or fewer (flat images).

    Returns:
        ``keypoints`` :math:`(N, 2)` float32 pixels and ``descriptors`` :math:`(N, 128)` float32 (whole numbers in
        [0, 255]).

    Example:
        >>> img = (np.random.default_rng(0).random((80, 80)) * 255).astype(np.uint8)
        >>> keypoints, descriptors = detect_sift(img, num_features=50)
        >>> keypoints.shape[0] == descriptors.shape[0] > 0, descriptors.shape[1], descriptors.dtype
        (True, 128, dtype('float32'))
    """
    import cv2

    sift = cv2.SIFT_create(nfeatures=int(num_features), contrastThreshold=float(contrast_threshold))
    keypoints, descriptors = sift.detectAndCompute(as_gray_uint8(image), None)
    points = np.array([kp.pt for kp in keypoints], dtype=np.float32).reshape(-1, 2)
    descriptors = (np.zeros((0, 128), np.float32) if descriptors is None
                   else np.ascontiguousarray(descriptors, dtype=np.float32))
    return points, descriptors
