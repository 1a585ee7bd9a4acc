r"""The robust step: FNFilter's guided RANSAC in torch (E and F mode), its pose refinement and the external estimators.

- :mod:`~kornia_fn.ransac.essential`: :func:`guided_ransac` and :class:`GuidedRansacConfig`, every default in the
  config (FNFilter's robust step).
- :mod:`~kornia_fn.ransac.fundamental`: :func:`guided_ransac_fundamental` and :class:`FundamentalRansacConfig`,
  the uncalibrated mode (F in pixels).
- :mod:`~kornia_fn.ransac.refine`: :func:`refine_pose`, Levenberg-Marquardt on the pose (Cauchy loss of the Sampson
  residuals).
- :mod:`~kornia_fn.ransac.external`: PoseLib, OpenCV RANSAC / USAC / MAGSAC++ / LMedS and Kornia's RANSAC by name
  (:func:`relative_pose`, :func:`relative_pose_from_pixels`) under a named protocol (:func:`protocol_settings`:
  ``"strong"``, 1 px; ``"paper"``, :data:`PAPER_PROTOCOL`); PoseLib on the network's inliers, then
  :func:`refine_pose_from_pixels` (PoseLib's refinement) on :func:`near_model_support`, is FNFilter's robust step on
  the CPU (``robust="auto"`` when :func:`poselib_available`); :func:`ratio_test_mask` (Lowe's ratio test at
  :data:`LOWE_RATIO`, and the mutual check) gives the classical SIFT baseline's matches.
- ``_core``, private: the sampling, scoring, local optimization and search the two guided modes share.

Example:
    >>> import torch
    >>> from kornia_fn.ransac import GuidedRansacConfig, guided_ransac
    >>> x0 = torch.rand(1, 3, 2)
    >>> guided_ransac(x0, x0 + 0.1, torch.ones(1, 3), threshold=1e-3, config=GuidedRansacConfig(seed=1)).valid
    tensor([False])
"""

from ._core import DEFAULT_THRESHOLD_PX, SOLVERS, SamplingConfig, msac_score, project_to_essential, sampling_probabilities
from .essential import GuidedRansacConfig, GuidedRansacResult, guided_ransac
from .external import (
    DEFAULT_RETRIES,
    LOWE_RATIO,
    MIN_POINTS,
    PAPER_PROTOCOL,
    POSE_METHODS,
    PROTOCOLS,
    ROBUST_METHODS,
    RobustPose,
    RobustSettings,
    poselib_available,
    poselib_processes,
    protocol_settings,
    ratio_test_mask,
    refine_pose_from_pixels,
    relative_pose,
    relative_pose_from_pixels,
)
from .fundamental import (
    FundamentalRansacConfig,
    FundamentalRansacResult,
    fundamental_from_normalized,
    guided_ransac_fundamental,
)
from .refine import STEP_TOLERANCE, near_model_support, refine_pose

__all__ = [
    "DEFAULT_RETRIES",
    "DEFAULT_THRESHOLD_PX",
    "LOWE_RATIO",
    "MIN_POINTS",
    "PAPER_PROTOCOL",
    "POSE_METHODS",
    "PROTOCOLS",
    "ROBUST_METHODS",
    "SOLVERS",
    "STEP_TOLERANCE",
    "FundamentalRansacConfig",
    "FundamentalRansacResult",
    "GuidedRansacConfig",
    "GuidedRansacResult",
    "RobustPose",
    "RobustSettings",
    "SamplingConfig",
    "fundamental_from_normalized",
    "guided_ransac",
    "msac_score",
    "guided_ransac_fundamental",
    "near_model_support",
    "poselib_available",
    "poselib_processes",
    "project_to_essential",
    "protocol_settings",
    "ratio_test_mask",
    "refine_pose",
    "refine_pose_from_pixels",
    "relative_pose",
    "relative_pose_from_pixels",
    "sampling_probabilities",
]
