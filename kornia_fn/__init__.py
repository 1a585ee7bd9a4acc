"""kornia_fn: FN-Net, learned outlier rejection for two-view geometry, built on Kornia."""

from typing import TYPE_CHECKING

from ._lazy import lazy_namespace as _lazy_namespace
from .errors import InputError, InputKeyError, InputTypeError, OutputPathError

#: Where each name of the package's namespace lives. They are imported on first use (PEP 562), so that what needs no
#: network (``kornia-fn --help``, :mod:`kornia_fn.errors`, the tools' argument parsing) does not wait for torch.
_LAZY = {
    **dict.fromkeys(("FNFilter", "fn_filter"), ".filter"),
    **dict.fromkeys(("SIDE_INFO", "SIDE_INFO_NAMES"), ".inputs"),
    **dict.fromkeys(("eight_point_is_degenerate", "essential_from_pose", "normalize_keypoints", "pose_from_essential",
                     "symmetric_epipolar_distance", "weighted_eight_point"), ".geometry"),
    **dict.fromkeys(("ContextNorm", "DiffPool", "DiffUnpool", "FilteringNoiseBlock", "OAFilter", "PointCN", "Shrinkage",
                     "context_norm", "soft_threshold"), ".layers"),
    **dict.fromkeys(("FNNet", "logits_to_weights"), ".model"),
    **dict.fromkeys(("GuidedRansacConfig", "GuidedRansacResult", "guided_ransac"), ".ransac"),
}

if TYPE_CHECKING:
    from .filter import FNFilter, fn_filter
    from .geometry import (eight_point_is_degenerate, essential_from_pose, normalize_keypoints, pose_from_essential,
                           symmetric_epipolar_distance, weighted_eight_point)
    from .inputs import SIDE_INFO, SIDE_INFO_NAMES
    from .layers import (ContextNorm, DiffPool, DiffUnpool, FilteringNoiseBlock, OAFilter, PointCN, Shrinkage,
                         context_norm, soft_threshold)
    from .model import FNNet, logits_to_weights
    from .ransac import GuidedRansacConfig, GuidedRansacResult, guided_ransac


__getattr__, __dir__ = _lazy_namespace(__name__, _LAZY, globals())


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
