"""Synthetic two-view correspondence sets, YFCC-like, written in OANet's HDF5 layout.

Every pair is an independent little world: two pinhole cameras with YFCC-like intrinsics, a scene of a few planes
and a depth cloud in front of camera 0, and a camera 1 that looks at the same scene from a baseline and rotation
typical of landmark photos. The correspondences mix true matches (projections plus pixel noise) with three kinds
of outliers that SIFT nearest-neighbour matching produces: random matches, near misses (the true match displaced
by a few to tens of pixels) and repeated-structure swaps (matched to a neighbouring scene point). Lowe ratios and
mutual-nearest flags are drawn per kind, with overlap, so they are informative but not decisive.

Labels are never taken from the generator's own truth: ``ys`` is the squared symmetric epipolar distance of the
stored normalized coordinates under the ground-truth essential matrix (:mod:`kornia_fn.geometry`), and a
correspondence is an inlier by :func:`kornia_fn.geometry.inlier_labels`, exactly OANet's rule on real data. So near misses that land on
their epipolar line are labelled inliers, as they would be on YFCC.

Pair ``i`` of seed ``s`` comes from ``np.random.Generator(PCG64(SeedSequence([s, i])))`` alone: it is the same
whatever the number of pairs written. Files are written by :func:`kornia_fn.data.oanet.write_oanet_hdf5`;
``kornia-fn generate out.hdf5 --pairs 200`` writes one and prints its statistics.

:func:`make_two_view` is the other, much simpler generator: exact correspondences of random points seen by two
random cameras, as tensors, for tests and benchmarks.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Union

import numpy as np
import torch

from kornia.geometry.conversions import axis_angle_to_rotation_matrix

from kornia_fn.errors import InputError
from kornia_fn.geometry import essential_from_pose, symmetric_epipolar_distance
from kornia_fn.metrics import rotation_angle

from .oanet import write_oanet_hdf5

__all__ = [
    "INLIER",
    "KIND_NAMES",
    "NEAR_MISS",
    "SWAP",
    "SyntheticConfig",
    "UNIFORM",
    "generate_synthetic_split",
    "iter_synthetic_pairs",
    "label_pairs",
    "make_two_view",
    "synthesize_pair",
]

PathLike = Union[str, os.PathLike]

#: Values of a pair's ``kinds`` array: what the generator made each correspondence as (its own truth).
INLIER, UNIFORM, NEAR_MISS, SWAP = 0, 1, 2, 3
KIND_NAMES = {INLIER: "inlier", UNIFORM: "uniform", NEAR_MISS: "near_miss", SWAP: "swap"}

#: Scene points closer than this to camera 1 (in scene units, depths are 3-30) count as not visible.
MIN_VISIBLE_DEPTH = 0.1
#: Poses tried before keeping the one with the largest overlap.
MAX_POSE_ATTEMPTS = 20
#: Point batches tried to gather enough points visible in both images.
MAX_SAMPLING_ROUNDS = 20
#: A pose is accepted when at least this share of the scene points seen by camera 0 is seen by camera 1.
MIN_OVERLAP = 0.15


@dataclass(frozen=True)
class SyntheticConfig:
    """Knobs of the synthetic generator; the defaults imitate OANet's YFCC SIFT-2000 dumps.

    Attributes:
        num_correspondences: correspondences per pair (SIFT 2000 keypoints: 2000).
        min_correspondences: if set, ``N`` is drawn uniformly in ``[min_correspondences, num_correspondences]``
            per pair (varying ``N`` exercises padding); ``None``: always ``num_correspondences``.
        image_width_range: image width in pixels, drawn uniformly per camera.
        portrait_probability: share of 3:4 (portrait) images; the others are 4:3.
        focal_range: focal length as a multiple of the image width (fx = fy).
        principal_point_jitter: principal point offset from the centre, uniform, as a share of width / height.
        depth_range: depth of the scene points in camera 0 (scene units).
        num_planes_range: number of planes in the scene, drawn uniformly (inclusive).
        plane_max_tilt_deg: largest angle between a plane's normal and camera 0's optical axis.
        cloud_fraction: share of scene points off the planes, at log-uniform depths.
        baseline_range: distance between the camera centres as a multiple of the scene's median depth.
        look_at_jitter_deg: camera 1 looks at the scene centre up to this angle off.
        max_roll_deg: camera 1's roll around its optical axis, uniform in ``[-max_roll_deg, max_roll_deg]``.
        max_rotation_deg: poses whose relative rotation exceeds this angle are redrawn.
        min_inlier_ratio: smallest share of true matches in a pair.
        max_inlier_ratio: largest share of true matches in a pair.
        inlier_ratio_distribution: ``"log_uniform"`` (low ratios common, median ~12 % with the defaults) or
            ``"uniform"``.
        noise_sigma_range_px: per pair, keypoint noise standard deviation in pixels, drawn uniformly.
        outlier_mix: relative proportions of (uniform random, near miss, repeated-structure swap) outliers.
        near_miss_range_px: a near miss is the true match moved by this many pixels, uniform, random direction.
        swap_neighbors: a swap matches the projection of one of the point's this-many nearest scene neighbours
            (among the points visible in both images).
        ratio_inlier_beta: Beta(a, b) of the Lowe ratio of true matches (mean a / (a + b) = 0.7).
        ratio_outlier_beta: Beta(a, b) of the Lowe ratio of outliers (mean 0.9).
        mutual_inlier_prob: probability that a true match is mutual nearest neighbours.
        mutual_outlier_prob: probability that an outlier is.
    """

    num_correspondences: int = 2000
    min_correspondences: Optional[int] = None
    image_width_range: tuple[int, int] = (640, 1280)
    portrait_probability: float = 0.25
    focal_range: tuple[float, float] = (0.8, 1.6)
    principal_point_jitter: float = 0.02
    depth_range: tuple[float, float] = (3.0, 30.0)
    num_planes_range: tuple[int, int] = (1, 4)
    plane_max_tilt_deg: float = 60.0
    cloud_fraction: float = 0.3
    baseline_range: tuple[float, float] = (0.05, 0.4)
    look_at_jitter_deg: float = 5.0
    max_roll_deg: float = 10.0
    max_rotation_deg: float = 30.0
    min_inlier_ratio: float = 0.03
    max_inlier_ratio: float = 0.5
    inlier_ratio_distribution: str = "log_uniform"
    noise_sigma_range_px: tuple[float, float] = (0.5, 1.5)
    outlier_mix: tuple[float, float, float] = (0.7, 0.15, 0.15)
    near_miss_range_px: tuple[float, float] = (3.0, 40.0)
    swap_neighbors: int = 32
    ratio_inlier_beta: tuple[float, float] = (7.0, 3.0)
    ratio_outlier_beta: tuple[float, float] = (18.0, 2.0)
    mutual_inlier_prob: float = 0.6
    mutual_outlier_prob: float = 0.15

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):  # lists from YAML / JSON become the tuples the fields declare
            if isinstance(getattr(self, field.name), list):
                object.__setattr__(self, field.name, tuple(getattr(self, field.name)))

        def check_range(name: str, low_bound: float = 0.0) -> None:
            low, high = getattr(self, name)
            if not low_bound <= low <= high:
                raise ValueError(f"SyntheticConfig.{name} must be ({low_bound} <=) low <= high, got {(low, high)}")

        if self.num_correspondences < 1:
            raise ValueError(f"SyntheticConfig.num_correspondences must be >= 1, got {self.num_correspondences}")
        if self.min_correspondences is not None and not 1 <= self.min_correspondences <= self.num_correspondences:
            raise ValueError("SyntheticConfig.min_correspondences must lie in [1, num_correspondences]")
        for name in ("image_width_range", "focal_range", "num_planes_range", "baseline_range",
                     "noise_sigma_range_px", "near_miss_range_px"):
            check_range(name)
        check_range("depth_range", low_bound=1e-3)
        if self.image_width_range[0] < 16 or self.focal_range[0] <= 0 or self.baseline_range[0] <= 0:
            raise ValueError("SyntheticConfig: image width >= 16, focal and baseline > 0 are required")
        if not 0.0 <= self.min_inlier_ratio <= self.max_inlier_ratio <= 1.0:
            raise ValueError("SyntheticConfig: need 0 <= min_inlier_ratio <= max_inlier_ratio <= 1")
        if self.inlier_ratio_distribution not in ("log_uniform", "uniform"):
            raise ValueError("SyntheticConfig.inlier_ratio_distribution must be 'log_uniform' or 'uniform'")
        if self.inlier_ratio_distribution == "log_uniform" and self.min_inlier_ratio <= 0:
            raise ValueError("SyntheticConfig: a log-uniform inlier ratio needs min_inlier_ratio > 0")
        if len(self.outlier_mix) != 3 or min(self.outlier_mix) < 0 or sum(self.outlier_mix) <= 0:
            raise ValueError("SyntheticConfig.outlier_mix: three non-negative proportions, not all zero")
        for name in ("portrait_probability", "cloud_fraction", "mutual_inlier_prob", "mutual_outlier_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"SyntheticConfig.{name} must be a probability in [0, 1]")
        if self.swap_neighbors < 1:
            raise ValueError("SyntheticConfig.swap_neighbors must be >= 1")


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: image size and pixel intrinsics."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def K(self) -> np.ndarray:
        """The 3x3 intrinsics matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def normalize(self, pixels: np.ndarray) -> np.ndarray:
        """Pixels (M, 2) to normalized camera coordinates (M, 2)."""
        return (pixels - [self.cx, self.cy]) / [self.fx, self.fy]

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points (M, 3) in this camera's frame to pixels (M, 2) and depths (M,)."""
        depth = points[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            pixels = points[:, :2] / depth[:, None] * [self.fx, self.fy] + [self.cx, self.cy]
        return pixels, depth

    def contains(self, pixels: np.ndarray) -> np.ndarray:
        """Which pixels (M, 2) lie in the image, ``[0, width - 1] x [0, height - 1]``."""
        u, v = pixels[:, 0], pixels[:, 1]
        return (u >= 0) & (u <= self.width - 1) & (v >= 0) & (v <= self.height - 1)

    def clip(self, pixels: np.ndarray) -> np.ndarray:
        """Pixels (M, 2) clamped into the image."""
        return np.clip(pixels, 0.0, [self.width - 1, self.height - 1])

    def uniform_pixels(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """``count`` pixels uniformly over the image."""
        return rng.uniform(0.0, 1.0, size=(count, 2)) * [self.width - 1, self.height - 1]


@dataclass(frozen=True)
class Scene:
    """Planes ``normal . X = offset`` in camera 0's frame, plus a share of off-plane (cloud) points."""

    normals: np.ndarray
    offsets: np.ndarray


def pair_rng(seed: int, index: int) -> np.random.Generator:
    """The random source of pair ``index`` of seed ``seed``; it depends on nothing else."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), int(index)])))


def _unit(vectors: np.ndarray) -> np.ndarray:
    return vectors / np.linalg.norm(vectors, axis=-1, keepdims=True)


def _random_unit_vector(rng: np.random.Generator) -> np.ndarray:
    return _unit(rng.normal(size=3))


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix of ``angle`` radians about the unit vector ``axis`` (Rodrigues)."""
    x, y, z = axis
    skew = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle) * skew + (1.0 - math.cos(angle)) * skew @ skew


def _perpendicular_unit(rng: np.random.Generator, direction: np.ndarray) -> np.ndarray:
    """A random unit vector perpendicular to the unit vector ``direction``."""
    v = rng.normal(size=3)
    return _unit(v - v.dot(direction) * direction)


def _log_uniform(rng: np.random.Generator, low: float, high: float, size: Any = None) -> Any:
    return np.exp(rng.uniform(math.log(low), math.log(high), size=size))


def sample_camera(rng: np.random.Generator, config: SyntheticConfig) -> Camera:
    """A YFCC-like camera: width in ``image_width_range``, 4:3 or 3:4, focal ``focal_range`` x width."""
    width = int(rng.integers(config.image_width_range[0], config.image_width_range[1] + 1))
    portrait = rng.random() < config.portrait_probability
    height = int(round(width * (4 / 3 if portrait else 3 / 4)))
    focal = float(rng.uniform(*config.focal_range)) * width
    jitter = config.principal_point_jitter
    cx = width / 2 + float(rng.uniform(-jitter, jitter)) * width
    cy = height / 2 + float(rng.uniform(-jitter, jitter)) * height
    return Camera(width, height, focal, focal, cx, cy)


def sample_scene(rng: np.random.Generator, config: SyntheticConfig, camera0: Camera) -> Scene:
    """A few planes facing camera 0, tilted up to ``plane_max_tilt_deg``, anchored at depths in range."""
    count = int(rng.integers(config.num_planes_range[0], config.num_planes_range[1] + 1))
    normals, offsets = [], []
    for _ in range(count):
        tilt = math.radians(float(rng.uniform(0.0, config.plane_max_tilt_deg)))
        axis = _unit(np.append(rng.normal(size=2), 0.0))
        normal = _axis_angle(axis, tilt) @ np.array([0.0, 0.0, -1.0])
        anchor_pixel = camera0.uniform_pixels(rng, 1)
        anchor_ray = np.append(camera0.normalize(anchor_pixel)[0], 1.0)
        anchor = anchor_ray * _log_uniform(rng, *config.depth_range)
        normals.append(normal)
        offsets.append(normal.dot(anchor))
    return Scene(np.array(normals).reshape(-1, 3), np.array(offsets))


def sample_scene_points(rng: np.random.Generator, config: SyntheticConfig, scene: Scene, camera0: Camera,
                        count: int) -> tuple[np.ndarray, np.ndarray]:
    """``count`` scene points seen by camera 0: pixels (count, 2) and 3D points (count, 3) in its frame.

    A pixel is drawn uniformly, then its ray hits a random plane, or (share ``cloud_fraction``, or when the hit
    falls outside ``depth_range``) gets a log-uniform depth.
    """
    pixels = camera0.uniform_pixels(rng, count)
    rays = np.concatenate([camera0.normalize(pixels), np.ones((count, 1))], axis=1)
    plane = rng.integers(0, len(scene.offsets), size=count)
    off_plane = rng.random(count) < config.cloud_fraction
    cloud_depth = _log_uniform(rng, *config.depth_range, size=count)
    with np.errstate(divide="ignore", invalid="ignore"):
        plane_depth = scene.offsets[plane] / np.einsum("ij,ij->i", rays, scene.normals[plane])
    low, high = config.depth_range
    on_plane = ~off_plane & np.isfinite(plane_depth) & (plane_depth >= low) & (plane_depth <= high)
    depth = np.where(on_plane, plane_depth, cloud_depth)
    return pixels, rays * depth[:, None]


def sample_relative_pose(rng: np.random.Generator, config: SyntheticConfig,
                         target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera 1 at a random baseline from camera 0, looking at ``target`` (up to a jitter), small roll.

    Args:
        rng: random source.
        config: the knobs.
        target: the scene point camera 1 looks at, in camera 0's frame.

    Returns:
        ``R`` (3, 3) and ``t`` (3,) (not unit) of the motion ``X1 = R X0 + t``.
    """
    baseline = float(rng.uniform(*config.baseline_range)) * float(np.linalg.norm(target))
    centre = baseline * _random_unit_vector(rng)
    forward = _unit(target - centre)
    jitter = math.radians(float(rng.uniform(0.0, config.look_at_jitter_deg)))
    forward = _axis_angle(_perpendicular_unit(rng, forward), jitter) @ forward
    down = np.array([0.0, 1.0, 0.0])
    down = _unit(down - down.dot(forward) * forward)
    right = np.cross(down, forward)
    roll = math.radians(float(rng.uniform(-config.max_roll_deg, config.max_roll_deg)))
    right, down = math.cos(roll) * right + math.sin(roll) * down, -math.sin(roll) * right + math.cos(roll) * down
    R = np.stack([right, down, forward])
    return R, -R @ centre


def _visible_in_camera1(camera1: Camera, R: np.ndarray, t: np.ndarray,
                        points0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Projects camera-0 points into camera 1: pixels, depths and which are visible (in front, in image)."""
    pixels, depth = camera1.project(points0 @ R.T + t)
    visible = (depth > MIN_VISIBLE_DEPTH) & camera1.contains(np.nan_to_num(pixels, nan=-1.0, posinf=-1.0,
                                                                            neginf=-1.0))
    return pixels, depth, visible


def _choose_pose(rng: np.random.Generator, config: SyntheticConfig, camera1: Camera,
                 probe: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A relative pose within ``max_rotation_deg`` under which camera 1 sees enough of the ``probe`` points."""
    target = np.median(probe, axis=0)
    best, best_overlap = None, -1.0
    for _ in range(MAX_POSE_ATTEMPTS):
        R, t = sample_relative_pose(rng, config, target)
        if float(rotation_angle(torch.from_numpy(R)[None])[0]) > config.max_rotation_deg:
            continue
        overlap = float(_visible_in_camera1(camera1, R, t, probe)[2].mean())
        if overlap >= MIN_OVERLAP:
            return R, t
        if overlap > best_overlap:
            best, best_overlap = (R, t), overlap
    if best is None:  # every draw rotated too much: fall back to a pure look-at without jitter or roll
        fallback = dataclasses.replace(config, look_at_jitter_deg=0.0, max_roll_deg=0.0)
        best = sample_relative_pose(rng, fallback, target)
    return best


def _sample_count(rng: np.random.Generator, config: SyntheticConfig) -> int:
    if config.min_correspondences is None:
        return config.num_correspondences
    return int(rng.integers(config.min_correspondences, config.num_correspondences + 1))


def _sample_inlier_ratio(rng: np.random.Generator, config: SyntheticConfig) -> float:
    low, high = config.min_inlier_ratio, config.max_inlier_ratio
    if config.inlier_ratio_distribution == "log_uniform":
        return float(_log_uniform(rng, low, high))
    return float(rng.uniform(low, high))


def _gather_visible_points(rng: np.random.Generator, config: SyntheticConfig, scene: Scene, camera0: Camera,
                           camera1: Camera, R: np.ndarray, t: np.ndarray, needed: int,
                           first: tuple[np.ndarray, np.ndarray]) -> dict[str, np.ndarray]:
    """Scene points visible in both images: at least ``needed`` of them unless the overlap is tiny."""
    chunks = []
    pixels0, points0 = first
    for _ in range(MAX_SAMPLING_ROUNDS):
        pixels1, depth1, visible = _visible_in_camera1(camera1, R, t, points0)
        chunks.append((pixels0[visible], points0[visible], pixels1[visible], depth1[visible]))
        total = sum(len(chunk[0]) for chunk in chunks)
        if total >= needed:
            break
        rate = max(visible.mean(), 0.01)
        pixels0, points0 = sample_scene_points(rng, config, scene, camera0,
                                               int(min(1.2 * (needed - total) / rate + 64, 50 * needed + 64)))
    pixels0, points0, pixels1, depth1 = (np.concatenate(parts) for parts in zip(*chunks))
    return {"pixels0": pixels0, "points0": points0, "pixels1": pixels1, "depth1": depth1}


def _swap_partners(rng: np.random.Generator, points: np.ndarray, sources: np.ndarray, neighbors: int) -> np.ndarray:
    """For each source index, the index of one of its ``neighbors`` nearest other points (3D)."""
    squared_norms = np.einsum("ij,ij->i", points, points)
    distances = squared_norms[sources, None] + squared_norms[None, :] - 2.0 * points[sources] @ points.T
    distances[np.arange(len(sources)), sources] = np.inf
    k = min(neighbors, len(points) - 1)
    nearest = np.argpartition(distances, k - 1, axis=1)[:, :k]
    return nearest[np.arange(len(sources)), rng.integers(0, k, size=len(sources))]


def _outlier_counts(rng: np.random.Generator, config: SyntheticConfig, num_outliers: int) -> tuple[int, int, int]:
    mix = np.asarray(config.outlier_mix, dtype=float)
    uniform, near, swap = rng.multinomial(num_outliers, mix / mix.sum())
    return int(uniform), int(near), int(swap)


def _side_information(rng: np.random.Generator, config: SyntheticConfig,
                      is_true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lowe ratios in (0, 1] and mutual flags, drawn per kind (true match or outlier)."""
    count = len(is_true)
    ratio_true = rng.beta(*config.ratio_inlier_beta, size=count)
    ratio_false = rng.beta(*config.ratio_outlier_beta, size=count)
    ratios = np.clip(np.where(is_true, ratio_true, ratio_false), 1e-3, 1.0)
    mutual_prob = np.where(is_true, config.mutual_inlier_prob, config.mutual_outlier_prob)
    mutuals = (rng.random(count) < mutual_prob).astype(np.float64)
    return ratios, mutuals


def synthesize_pair(config: SyntheticConfig, seed: int, index: int) -> dict[str, np.ndarray]:
    """Pair ``index`` of seed ``seed``, without its labels (``ys``; see :func:`label_pairs`).

    Args:
        config: the knobs.
        seed: the split's seed.
        index: the pair's index.

    Returns:
        OANet's per-pair arrays (float32, OANet shapes) ``xs`` (1, N, 4), ``Rs`` (3, 3), ``ts`` (3, 1) unit,
        ``ratios`` (N,), ``mutuals`` (N,), ``cx1s``, ``cy1s``, ``cx2s``, ``cy2s`` (1,), ``f1s``, ``f2s`` (1, 2),
        and the generator's truth (not written to files): ``kinds`` (N,) int8 (:data:`INLIER`, :data:`UNIFORM`,
        :data:`NEAR_MISS`, :data:`SWAP`), ``keypoints0``, ``keypoints1`` (N, 2) pixels, ``depth0``, ``depth1``
        (N,) depths of the scene point behind each image-0 keypoint (NaN for uniform outliers),
        ``image_size0``, ``image_size1`` (2,) ``[width, height]``, ``inlier_ratio`` and ``noise_sigma_px``.
    """
    rng = pair_rng(seed, index)
    count = _sample_count(rng, config)
    camera0, camera1 = sample_camera(rng, config), sample_camera(rng, config)
    scene = sample_scene(rng, config, camera0)
    inlier_ratio = _sample_inlier_ratio(rng, config)
    num_inliers = int(round(inlier_ratio * count))
    num_uniform, num_near, num_swap = _outlier_counts(rng, config, count - num_inliers)

    probe = sample_scene_points(rng, config, scene, camera0, max(2 * count, 256))
    R, t = _choose_pose(rng, config, camera1, probe[1])
    needed = num_inliers + num_near + num_swap
    visible = _gather_visible_points(rng, config, scene, camera0, camera1, R, t, needed, probe)
    shortfall = max(needed - len(visible["points0"]), 0)
    if shortfall or len(visible["points0"]) < 2:  # almost no overlap: the missing matches become random ones
        num_swap = num_swap if len(visible["points0"]) >= 2 else 0
        take = min(len(visible["points0"]), num_inliers + num_near + num_swap)
        num_inliers, num_near, num_swap = _fit_counts(take, num_inliers, num_near, num_swap)
        num_uniform = count - num_inliers - num_near - num_swap
    sources = np.arange(num_inliers + num_near + num_swap)
    inl, near, swap = np.split(sources, [num_inliers, num_inliers + num_near])

    noise_sigma = float(rng.uniform(*config.noise_sigma_range_px))
    uniform0, uniform1 = camera0.uniform_pixels(rng, num_uniform), camera1.uniform_pixels(rng, num_uniform)
    angle = rng.uniform(0.0, 2 * math.pi, size=num_near)
    shift = rng.uniform(*config.near_miss_range_px, size=num_near)[:, None] * np.stack([np.cos(angle),
                                                                                         np.sin(angle)], axis=1)
    partners = (_swap_partners(rng, visible["points0"], swap, config.swap_neighbors) if num_swap
                else np.zeros(0, dtype=int))
    keypoints0 = np.concatenate([visible["pixels0"][sources], uniform0])
    keypoints1 = np.concatenate([visible["pixels1"][inl], visible["pixels1"][near] + shift,
                                 visible["pixels1"][partners], uniform1])
    keypoints0 = camera0.clip(keypoints0 + rng.normal(0.0, noise_sigma, size=keypoints0.shape))
    keypoints1 = camera1.clip(keypoints1 + rng.normal(0.0, noise_sigma, size=keypoints1.shape))
    kinds = np.repeat(np.array([INLIER, NEAR_MISS, SWAP, UNIFORM], dtype=np.int8),
                      [num_inliers, num_near, num_swap, num_uniform])
    depth0 = np.concatenate([visible["points0"][sources, 2], np.full(num_uniform, np.nan)])
    depth1 = np.concatenate([visible["depth1"][sources], np.full(num_uniform, np.nan)])
    ratios, mutuals = _side_information(rng, config, kinds == INLIER)

    order = rng.permutation(count)
    xs = np.concatenate([camera0.normalize(keypoints0), camera1.normalize(keypoints1)], axis=1)[order]
    f32 = np.float32
    return {
        "xs": xs.astype(f32)[None],
        "Rs": R.astype(f32),
        "ts": (t / np.linalg.norm(t)).astype(f32).reshape(3, 1),
        "ratios": ratios[order].astype(f32),
        "mutuals": mutuals[order].astype(f32),
        "cx1s": np.array([camera0.cx], f32),
        "cy1s": np.array([camera0.cy], f32),
        "cx2s": np.array([camera1.cx], f32),
        "cy2s": np.array([camera1.cy], f32),
        "f1s": np.array([[camera0.fx, camera0.fy]], f32),
        "f2s": np.array([[camera1.fx, camera1.fy]], f32),
        "kinds": kinds[order],
        "keypoints0": keypoints0[order],
        "keypoints1": keypoints1[order],
        "depth0": depth0[order],
        "depth1": depth1[order],
        "image_size0": np.array([camera0.width, camera0.height]),
        "image_size1": np.array([camera1.width, camera1.height]),
        "inlier_ratio": np.array(inlier_ratio),
        "noise_sigma_px": np.array(noise_sigma),
    }


def _fit_counts(available: int, *counts: int) -> tuple[int, ...]:
    """Shrinks ``counts`` in order of priority (first kept longest) so that they sum to ``available``."""
    fitted, left = [], available
    for wanted in counts:
        fitted.append(min(wanted, left))
        left -= fitted[-1]
    return tuple(fitted)


def label_pairs(pairs: Sequence[dict[str, np.ndarray]]) -> None:
    """Adds ``ys`` (N, 1) to every pair, in place: OANet's label distance under the ground truth.

    ``ys`` is :func:`kornia_fn.geometry.symmetric_epipolar_distance` of the stored (float32) coordinates under
    :func:`kornia_fn.geometry.essential_from_pose` of ``Rs``, ``ts``, computed in float64 for all pairs at once.

    Args:
        pairs: dicts with ``xs`` (1, N, 4), ``Rs`` (3, 3), ``ts`` (3, 1); ``N`` may differ between pairs.
    """
    if not pairs:
        return
    sizes = [pair["xs"].shape[1] for pair in pairs]
    xs = torch.zeros(len(pairs), max(sizes), 4, dtype=torch.float64)
    for b, pair in enumerate(pairs):
        xs[b, : sizes[b]] = torch.from_numpy(np.asarray(pair["xs"], np.float32).reshape(-1, 4).astype(np.float64))
    R = torch.from_numpy(np.stack([np.asarray(pair["Rs"], np.float64) for pair in pairs]))
    t = torch.from_numpy(np.stack([np.asarray(pair["ts"], np.float64).reshape(3, 1) for pair in pairs]))
    distance = symmetric_epipolar_distance(xs[..., :2], xs[..., 2:], essential_from_pose(R, t)).numpy()
    for b, pair in enumerate(pairs):
        pair["ys"] = distance[b, : sizes[b]].astype(np.float32).reshape(-1, 1)


def iter_synthetic_pairs(num_pairs: int, config: Optional[SyntheticConfig] = None, seed: int = 0, start: int = 0,
                         chunk_size: int = 64) -> Iterator[dict[str, np.ndarray]]:
    """Labelled synthetic pairs ``start, ..., start + num_pairs - 1``, labels computed a chunk at a time.

    Args:
        num_pairs: how many pairs.
        config: the knobs (``None``: defaults).
        seed: the split's seed.
        start: index of the first pair.
        chunk_size: pairs labelled together.

    Yields:
        The dicts of :func:`synthesize_pair` with ``ys`` added.
    """
    config = config if config is not None else SyntheticConfig()
    for chunk_start in range(start, start + num_pairs, chunk_size):
        chunk = [synthesize_pair(config, seed, i) for i in range(chunk_start, min(chunk_start + chunk_size,
                                                                                  start + num_pairs))]
        label_pairs(chunk)
        yield from chunk


def generate_synthetic_split(path: PathLike, num_pairs: int, config: Optional[SyntheticConfig] = None,
                             seed: int = 0, progress: bool = True, overwrite: bool = False) -> Path:
    """Generates ``num_pairs`` labelled synthetic pairs into an OANet-format file, atomically.

    Args:
        path: the ``.hdf5`` file to write.
        num_pairs: the number of pairs, at least 1.
        config: the knobs (``None``: defaults).
        seed: the split's seed (pair ``i`` depends only on ``seed`` and ``i``).
        progress: show a progress bar.
        overwrite: replace an existing file at ``path``.

    Returns:
        ``path``.

    Raises:
        InputError: ``num_pairs`` is not a positive integer (nothing is written).
        OutputPathError: ``path`` is a folder, or exists and ``overwrite`` is False (before any pair is made).
    """
    if isinstance(num_pairs, bool) or not isinstance(num_pairs, (int, np.integer)) or num_pairs < 1:
        raise InputError(f"num_pairs must be a positive integer, got {num_pairs!r}; {path} is not written")
    write_oanet_hdf5(path, iter_synthetic_pairs(num_pairs, config, seed), num_pairs=num_pairs, progress=progress,
                     description=f"synthetic {Path(path).name}", overwrite=overwrite)
    return Path(path)


def make_two_view(
    batch: int = 2, n: int = 64, dtype: torch.dtype = torch.float64, seed: int = 0, outliers: float = 0.0
) -> dict[str, torch.Tensor]:
    r"""Points in front of two cameras with motion :math:`X_1 = R X_0 + t`: normalized and pixel coordinates.

    Rotations are small (axis-angle with 0.15 rad standard deviation per component), translations unit, depths
    in [4, 8], both cameras ``fx = fy = 600``, principal point (320, 240). A share ``outliers`` of the points
    of image 1 is replaced by uniform random points.

    Args:
        batch: number of pairs.
        n: correspondences per pair.
        dtype: dtype of the returned tensors.
        seed: seed of the generator.
        outliers: probability of a correspondence being an outlier.

    Returns:
        ``R`` (B, 3, 3), ``t`` (B, 3, 1), ``x0``, ``x1`` (B, N, 2) normalized, ``K`` (B, 3, 3), ``kp0``, ``kp1``
        (B, N, 2) pixels and ``inlier`` (B, N) bool.

    Example:
        >>> g = make_two_view(batch=1, n=10)
        >>> g["x0"].shape, bool(g["inlier"].all())
        (torch.Size([1, 10, 2]), True)
    """
    g = torch.Generator().manual_seed(seed)
    R = axis_angle_to_rotation_matrix(torch.randn(batch, 3, generator=g, dtype=torch.float64) * 0.15)
    t = torch.nn.functional.normalize(torch.randn(batch, 3, 1, generator=g, dtype=torch.float64), dim=1)
    depth = 4 + 4 * torch.rand(batch, n, 1, generator=g, dtype=torch.float64)
    X0 = torch.cat([(torch.rand(batch, n, 2, generator=g, dtype=torch.float64) * 1.2 - 0.6) * depth, depth], -1)
    X1 = (R @ X0.mT + t).mT
    x0, x1 = X0[..., :2] / X0[..., 2:], X1[..., :2] / X1[..., 2:]
    is_outlier = torch.rand(batch, n, generator=g) < outliers
    x1 = torch.where(is_outlier[..., None], torch.rand(batch, n, 2, generator=g, dtype=torch.float64) - 0.5, x1)
    K = torch.tensor([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]], dtype=torch.float64).expand(batch, 3, 3)
    kp0 = x0 * 600 + torch.tensor([320.0, 240.0], dtype=torch.float64)
    kp1 = x1 * 600 + torch.tensor([320.0, 240.0], dtype=torch.float64)
    cast = {k: v.to(dtype) for k, v in dict(R=R, t=t, x0=x0, x1=x1, K=K.contiguous(), kp0=kp0, kp1=kp1).items()}
    cast["inlier"] = ~is_outlier
    return cast
