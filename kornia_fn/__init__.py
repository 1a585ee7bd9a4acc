"""kornia_fn: FN-Net, learned outlier rejection for two-view geometry, built on Kornia."""

from .errors import InputError, InputKeyError, InputTypeError, OutputPathError
from .filter import FNFilter, fn_filter
from .inputs import SIDE_INFO, SIDE_INFO_NAMES
from .geometry import (
    eight_point_is_degenerate,
    essential_from_pose,
    normalize_keypoints,
    pose_from_essential,
    symmetric_epipolar_distance,
    weighted_eight_point,
)
from .layers import (
    ContextNorm,
    DiffPool,
    DiffUnpool,
    FilteringNoiseBlock,
    OAFilter,
    PointCN,
    Shrinkage,
    context_norm,
    soft_threshold,
)
from .model import FNNet, logits_to_weights
from .ransac import GuidedRansacConfig, GuidedRansacResult, guided_ransac

__version__ = "0.2.0"

__all__ = [
    "SIDE_INFO",
    "SIDE_INFO_NAMES",
    "ContextNorm",
    "DiffPool",
    "DiffUnpool",
    "FNFilter",
    "FNNet",
    "FilteringNoiseBlock",
    "GuidedRansacConfig",
    "GuidedRansacResult",
    "InputError",
    "InputKeyError",
    "InputTypeError",
    "OAFilter",
    "OutputPathError",
    "PointCN",
    "Shrinkage",
    "context_norm",
    "eight_point_is_degenerate",
    "essential_from_pose",
    "fn_filter",
    "guided_ransac",
    "logits_to_weights",
    "normalize_keypoints",
    "pose_from_essential",
    "soft_threshold",
    "symmetric_epipolar_distance",
    "weighted_eight_point",
]
