r"""From images or Kornia matcher output to :class:`~kornia_fn.filter.FNFilter` input.

FN-Net, like OANet, is trained on *putative* matches: every keypoint of image 0 matched to its nearest neighbour in
image 1, nothing filtered, with the Lowe ratio and the mutual-nearest flag kept as side information. The helpers
here produce exactly that, in the flat matching-dict layout of :class:`kornia.feature.LoFTR` that
:class:`~kornia_fn.filter.FNFilter` takes (``keypoints0``, ``keypoints1`` :math:`(M, 2)` pixels,
``batch_indexes`` :math:`(M,)`), plus ``ratio`` and ``mutual`` :math:`(M,)`:

- :func:`sift_matches`: Kornia's :class:`~kornia.feature.SIFTFeature` (no weights to download) and
  :func:`match_nn_ratio`; :func:`sift_features` + :func:`matches_from_features` are its two halves;
- :func:`opencv_sift_matches`: OpenCV SIFT as in OANet's dumps (2000 keypoints, ``contrastThreshold=1e-5``),
  likewise :func:`opencv_sift_features`;
- :func:`matches_from_descriptor_matcher`: the output of :class:`~kornia.feature.DescriptorMatcher`,
  :func:`~kornia.feature.match_snn` or :func:`~kornia.feature.match_smnn` on LAFs;
- :func:`aliked_features` (Kornia's :class:`~kornia.feature.ALIKED`, weights read from the torch hub cache only,
  :func:`load_aliked`) and :func:`mutual_nn_matches`: learned keypoints matched by mutual nearest neighbours,
  with the cosine ``similarity`` as side data (no ``ratio`` / ``mutual``: FNFilter runs its ``"any"`` weights),
  or by Kornia's :class:`~kornia.feature.LightGlue` for ALIKED (:func:`load_lightglue`, weights from the torch hub
  cache only; :func:`lightglue_matches`, LightGlue's ``scores`` kept); :func:`match_features` picks the matcher of a
  ``--features`` name;
- :func:`concat_matches`: several pairs into one batched dict;
- :func:`approximate_intrinsics`: a guess of ``K`` when the camera is unknown.

So, with calibrated images ``img0``, ``img1`` :math:`(1, 1, H, W)` in [0, 1]::

    matches = sift_matches(img0, img1)
    out = fn({**matches, "K0": K0, "K1": K1})   # FNFilter reads the side inputs it takes by name
"""

from __future__ import annotations

import math
from pathlib import Path
from collections.abc import Mapping, Sequence
from typing import Any, Callable, Iterator, Optional, Union

import numpy as np
import torch
import kornia.feature as KF
from kornia.core.check import KORNIA_CHECK, KORNIA_CHECK_SHAPE

from .errors import InputError
from .opencv_sift import OANET_CONTRAST_THRESHOLD, detect_sift

__all__ = [
    "ALIKED_MODELS",
    "APPROXIMATE_FOCAL_FACTOR",
    "FEATURES",
    "LIGHTGLUE_FEATURES",
    "MATCHERS",
    "MissingWeightsError",
    "aliked_checkpoint",
    "aliked_features",
    "lightglue_checkpoint",
    "lightglue_matches",
    "load_aliked",
    "load_lightglue",
    "match_features",
    "mutual_nn_matches",
    "approximate_intrinsics",
    "concat_matches",
    "descriptor_distances",
    "match_nn_ratio",
    "matches_from_descriptor_matcher",
    "matches_from_features",
    "opencv_sift_features",
    "opencv_sift_matches",
    "sift_features",
    "sift_matches",
]

#: The ALIKED ``--features`` of the tools and Kornia's model names: ``aliked`` is ALIKED-N16 (128-D descriptors),
#: ``aliked-t16`` the small one (64-D).
ALIKED_MODELS = {"aliked": "aliked-n16", "aliked-t16": "aliked-t16"}
#: The keypoint choices of the command-line tools: OpenCV's SIFT (:func:`opencv_sift_features`, OANet's dumps),
#: Kornia's (:func:`sift_features`), or ALIKED (:func:`aliked_features`, :data:`ALIKED_MODELS`).
FEATURES = ("opencv-sift", "kornia-sift", *ALIKED_MODELS)
#: How the tools match ALIKED features (``--matcher``): mutual nearest neighbours (:func:`mutual_nn_matches`, the
#: default) or Kornia's LightGlue (:func:`lightglue_matches`). SIFT has one matching, :func:`matches_from_features`.
MATCHERS = ("mnn", "lightglue")
#: The ``--features`` Kornia's LightGlue has weights for, and the name of its configuration
#: (:attr:`kornia.feature.LightGlue.features`): ``"aliked"``, trained on ALIKED-N16's 128-D descriptors (so not
#: ``aliked-t16``'s 64-D ones).
LIGHTGLUE_FEATURES = {"aliked": "aliked"}
#: :func:`approximate_intrinsics` sets the focal length to this times the larger image side (a ~45 degree FOV).
APPROXIMATE_FOCAL_FACTOR = 1.2

#: Rows of image 0 per block of :func:`descriptor_distances` and of :func:`match_nn_ratio` on float descriptors.
_ROW_BLOCK = 256
#: Elements per block of :func:`match_nn_ratio`'s keys (three float64 blocks of them stay in cache).
_KEY_BLOCK = 2**17
#: The keys of :func:`_keyed_nn_ratio` hold a squared distance (below 2^28) times a power of two above the number of
#: descriptors, plus an index: exact in float64 below 2^53, so for fewer than 2^24 descriptors per image.
_MAX_KEYED_ROWS = 2**24


def _byte_valued(desc: torch.Tensor) -> bool:
    """Whole numbers in [0, 255] on the CPU: the descriptors of OpenCV's (and COLMAP's) SIFT."""
    if not (desc.device.type == "cpu" and desc.is_floating_point() and desc.numel() > 0):
        return False
    low, high = torch.aminmax(desc)
    return bool(low >= 0) and bool(high <= 255) and torch.equal(desc, desc.round())


#: Descriptor dtypes computed in float32: their squared norms (SIFT's about 512^2) overflow float16.
_WIDENED = (torch.float16, torch.bfloat16)


def _computed_dtype(desc: torch.Tensor) -> torch.Tensor:
    """``desc`` in the dtype its distances are computed in: integer and half-precision ones as float32."""
    return desc.float() if not desc.is_floating_point() or desc.dtype in _WIDENED else desc


def _checked_descriptors(owner: str, desc0: torch.Tensor, desc1: torch.Tensor,
                         names: tuple[str, str] = ("desc0", "desc1")) -> tuple[torch.Tensor, torch.Tensor]:
    """The two descriptor sets, integer (COLMAP's uint8 SIFT) and half-precision ones as float32, checked: 2-D,
    of one dimension, on one device, finite."""
    for name, desc in zip(names, (desc0, desc1)):
        if not isinstance(desc, torch.Tensor) or desc.is_complex() or desc.dtype == torch.bool:
            kind = desc.dtype if isinstance(desc, torch.Tensor) else type(desc).__name__
            raise InputError(f"{owner}: {name} must be a real-valued tensor of descriptors, got {kind}")
        if desc.ndim != 2:
            raise InputError(f"{owner}: {name} must be (N, D), one descriptor per row, got shape {tuple(desc.shape)}")
    desc0, desc1 = _computed_dtype(desc0), _computed_dtype(desc1)
    if desc0.shape[1] != desc1.shape[1]:
        raise InputError(f"{owner}: descriptors of {desc0.shape[1]} ({names[0]}) and {desc1.shape[1]} ({names[1]}) "
                         "dimensions; both images need descriptors of one kind")
    if desc0.device != desc1.device:
        raise InputError(f"{owner}: {names[0]} is on {desc0.device}, {names[1]} on {desc1.device}; put both on one "
                         "device")
    for name, desc in zip(names, (desc0, desc1)):
        if desc.numel() == 0 or bool(torch.isfinite(torch.stack(torch.aminmax(desc))).all()):  # NaN propagates
            continue
        finite = torch.isfinite(desc).all(dim=1)
        if not bool(finite.all()):
            rows = (~finite).nonzero()[:, 0].tolist()
            raise InputError(f"{owner}: {name} holds NaN or infinite values in row(s) {rows[:10]}"
                             f"{' ...' if len(rows) > 10 else ''} of {desc.shape[0]}; descriptors must be finite.")
    return desc0, desc1


def _integer_route(desc0: torch.Tensor, desc1: torch.Tensor) -> bool:
    """Whether the distances of ``desc0`` to ``desc1`` take the exact integer route: byte-valued descriptors (at
    most 4096-D) on the CPU, more than 25 in either set, no gradient asked for (none flows through int8)."""
    small = max(desc0.shape[0], desc1.shape[0]) <= 25
    gradient = torch.is_grad_enabled() and (desc0.requires_grad or desc1.requires_grad)
    return (getattr(torch, "_int_mm", None) is not None and not small and not gradient and desc0.shape[1] <= 4096
            and max(desc0.shape[0], desc1.shape[0]) < _MAX_KEYED_ROWS and _byte_valued(desc0)
            and _byte_valued(desc1))


def _byte_dot_products(desc0: torch.Tensor, desc1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor,
                                                                          Callable[[slice], torch.Tensor]]:
    """The squared norms of byte-valued ``desc0`` and ``desc1`` shifted by -128, and the int32 dot products of a
    slice of rows of ``desc0`` with all of ``desc1``, shifted alike: distances do not change under a shift, and the
    shifted descriptors fit int8 (:func:`torch._int_mm`)."""
    a, b = (desc0 - 128).to(torch.int8), (desc1 - 128).to(torch.int8)
    b_t = b.T.contiguous()
    a32, b32 = a.to(torch.int32), b.to(torch.int32)
    return (a32 * a32).sum(1), (b32 * b32).sum(1), lambda rows: torch._int_mm(a[rows], b_t)


def _distance_row_blocks(desc0: torch.Tensor, desc1: torch.Tensor) -> Iterator[tuple[int, torch.Tensor, bool]]:
    """``(first row, rows, squared)`` of the distance matrix of :func:`descriptor_distances`, :data:`_ROW_BLOCK`
    rows at a time: the distances, or with ``squared`` their exact squares (the integer route, which reuses one
    buffer: each block is valid until the next). Their square roots are the distances bit for bit."""
    if not _integer_route(desc0, desc1):
        matrix = torch.cdist(desc0[None], desc1[None].to(desc0.dtype))[0]
        for start in range(0, matrix.shape[0], _ROW_BLOCK):
            yield start, matrix[start:start + _ROW_BLOCK], False
        return
    # The squared distances, at most 255^2 * 4096 < 2^31, are whole numbers that float32 holds exactly below 2^24.
    # Blocks of rows keep the products in cache (2-3x faster than one whole-matrix product and pass).
    norms0, norms1, dot = _byte_dot_products(desc0, desc1)
    norms0, norms1 = norms0.to(desc0.dtype), norms1.to(desc0.dtype)
    buffer = desc0.new_empty(min(_ROW_BLOCK, desc0.shape[0]), desc1.shape[0])
    for start in range(0, desc0.shape[0], _ROW_BLOCK):
        rows = buffer[:min(_ROW_BLOCK, desc0.shape[0] - start)]
        rows.copy_(dot(slice(start, start + _ROW_BLOCK)))
        rows.mul_(-2).add_(norms0[start:start + _ROW_BLOCK, None]).add_(norms1[None])
        yield start, rows, True


def descriptor_distances(desc0: torch.Tensor, desc1: torch.Tensor) -> torch.Tensor:
    r"""The Euclidean distances of every descriptor of image 0 to every one of image 1: :func:`torch.cdist`'s.

    Byte-valued descriptors (whole numbers in [0, 255], as OpenCV's SIFT gives them) on the CPU, more than 25 in
    either image (where :func:`torch.cdist` itself goes through a matrix product), take an exact integer route: the
    dot products by :func:`torch._int_mm` on the descriptors shifted into int8, the squared distances from them,
    whole numbers, the square root in the descriptors' dtype. For SIFT's descriptors (norm about 512) every step of
    :func:`torch.cdist`'s own computation is exact as well, so the two give the same values (tests/test_matching.py),
    the integer one in about half the time at 2000 x 2000.

    Args:
        desc0: descriptors of image 0, finite; integer ones (COLMAP's uint8 SIFT) are taken as float32.
        desc1: descriptors of image 1, finite, of the same dimension.

    Returns:
        the distance matrix, in the (floating) dtype of ``desc0``.

    Raises:
        InputError: a descriptor holds NaN or infinity (the rows are named), the two differ in dimension, or one is
            not a real-valued tensor.

    Shape:
        - desc0: :math:`(N_0, D)`
        - desc1: :math:`(N_1, D)`
        - Output: :math:`(N_0, N_1)`

    Example:
        >>> d0, d1 = torch.tensor([[0.0, 3.0], [255.0, 0.0]]), torch.tensor([[4.0, 0.0]])
        >>> descriptor_distances(d0, d1).tolist()
        [[5.0], [251.0]]
    """
    desc0, desc1 = _checked_descriptors("descriptor_distances", desc0, desc1)
    out = desc0.new_empty(desc0.shape[0], desc1.shape[0])
    for start, rows, squared in _distance_row_blocks(desc0, desc1):
        out[start:start + rows.shape[0]] = rows.sqrt() if squared else rows
    _check_finite_distances("descriptor_distances", out, desc0.dtype)
    return out


def _check_finite_distances(owner: str, distances: torch.Tensor, dtype: torch.dtype) -> None:
    """Finite descriptors can still be too large for their distances in ``dtype``: an error, not inf / NaN."""
    if not bool(torch.isfinite(distances).all()):
        raise InputError(f"{owner}: the descriptors' distances overflow {dtype} (their squared norms must stay "
                         f"below {torch.finfo(dtype).max:.3g}); scale them down, e.g. L2-normalize them")


def match_nn_ratio(desc0: torch.Tensor, desc1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    r"""Every descriptor of image 0 matched to its nearest neighbour in image 1, with ratio and mutual flag.

    No match is dropped (OANet's protocol). The results are those of Kornia's matchers on the distance matrix of
    :func:`descriptor_distances` (:func:`torch.cdist`'s values): :func:`kornia.feature.match_snn` at ``th=1`` the
    matches and the Lowe ratio :math:`d_1 / d_2` (nearest over second nearest, in [0, 1], small is distinctive; 1
    when image 1 has a single descriptor or the two nearest are both at distance 0), and
    :func:`kornia.feature.match_mnn` the mutual flag (the descriptor of image 0 is also the nearest neighbour of its
    match, ties to the lower index). A row whose nearest neighbour is tied takes the lower column, as
    :func:`kornia.feature.match_nn`. They are computed in one pass over blocks of rows of the matrix, never held
    whole; byte-valued descriptors (OpenCV's SIFT) by exact integer dot products whose squared distances are
    reduced as keys that carry their index (tests/test_matching.py compares the results with Kornia's matchers):
    on OpenCV SIFT's 2000 x 2000 in about a third of the time of :func:`torch.cdist` and the matchers
    (``benchmarks/matching_speed.py``, docs/performance.md).

    Args:
        desc0: descriptors of image 0, finite; integer ones (COLMAP's uint8 SIFT) are taken as float32.
        desc1: descriptors of image 1, finite, of the same dimension.

    Returns:
        ``idxs`` :math:`(N_0, 2)` int64 ``[index in image 0, index in image 1]`` (the layout of
        :func:`kornia.feature.match_nn`), ``ratio`` :math:`(N_0,)` and ``mutual`` :math:`(N_0,)` bool.

    Raises:
        InputError: a descriptor holds NaN or infinity (the rows are named), the two differ in dimension, or one is
            not a real-valued tensor.

    Shape:
        - desc0: :math:`(N_0, D)`
        - desc1: :math:`(N_1, D)`
        - Output: :math:`(N_0, 2)`, :math:`(N_0,)`, :math:`(N_0,)`

    Example:
        >>> d0 = torch.tensor([[0.0, 0.0], [1.0, 0.0]])
        >>> d1 = torch.tensor([[0.9, 0.0], [0.1, 0.0], [0.2, 0.0]])
        >>> idxs, ratio, mutual = match_nn_ratio(d0, d1)
        >>> idxs.tolist(), [round(r, 3) for r in ratio.tolist()], mutual.tolist()
        ([[0, 1], [1, 0]], [0.5, 0.125], [True, True])
    """
    desc0, desc1 = _checked_descriptors("match_nn_ratio", desc0, desc1)
    n0, n1 = desc0.shape[0], desc1.shape[0]
    rows = torch.arange(n0, device=desc0.device)
    if n0 == 0 or n1 == 0:
        empty = rows.new_zeros(0)
        return torch.stack([empty, empty], 1), desc0.new_zeros(0), torch.zeros(0, dtype=torch.bool, device=desc0.device)
    return (_keyed_nn_ratio if _integer_route(desc0, desc1) else _blocked_nn_ratio)(desc0, desc1)


def _blocked_nn_ratio(desc0: torch.Tensor, desc1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`match_nn_ratio` over the row blocks of :func:`_distance_row_blocks`: the two nearest of each row by
    :func:`torch.topk`, the running minimum of each column."""
    n0, n1 = desc0.shape[0], desc1.shape[0]
    rows = torch.arange(n0, device=desc0.device)
    nearest, ratio = rows.new_zeros(n0), desc0.new_ones(n0)
    column_min = desc0.new_full((n1,), math.inf)
    column_row = rows.new_zeros(n1)
    for start, block, squared in _distance_row_blocks(desc0, desc1):
        part = slice(start, start + block.shape[0])
        if not squared:  # the byte route's squared distances are exact integers: they cannot overflow
            _check_finite_distances("match_nn_ratio", block, desc0.dtype)
        if n1 > 1:
            two, picks = block.topk(2, dim=1, largest=False)
            two = two.sqrt() if squared else two  # the order is the distances', the ratio too
            # match_snn's ratio; 0 / 0 (a row at distance 0 from two columns), which match_snn drops, is 1
            ratio[part] = torch.nan_to_num(two[:, 0] / two[:, 1], nan=1.0)
            tied = two[:, 0] == two[:, 1]  # topk orders no ties; match_nn takes the first column at the minimum
            nearest[part] = torch.where(tied, block.min(dim=1).indices, picks[:, 0]) if tied.any() else picks[:, 0]
        # with a single column nearest stays 0 and ratio 1 (match_snn needs two)
        values, at = block.min(dim=0)  # the first of tied rows, as torch.min over the whole matrix
        lower = values < column_min  # an earlier block keeps its tie
        column_min = torch.where(lower, values, column_min)
        column_row = torch.where(lower, at + start, column_row)
    mutual = column_row[nearest] == rows
    return torch.stack([rows, nearest], 1), ratio, mutual


def _keyed_nn_ratio(desc0: torch.Tensor, desc1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`match_nn_ratio` of byte-valued descriptors, the same results in about 0.7x the time of the row blocks
    (:func:`_blocked_nn_ratio`, one thread, ``benchmarks/matching_speed.py``).

    Each squared distance, a whole number, is turned into a key that also holds its index: ``(d^2 - |a_i|^2) * S
    + j`` along a row and ``(d^2 - |b_j|^2) * S + i`` along a column, ``S`` a power of two above both counts. The
    smallest key of a row is its nearest neighbour with ties to the lower index, and so is a column's, found by
    :func:`torch.amin` (vectorized; ``min`` with indices and ``topk`` are several times slower); the row's second
    smallest key, once its smallest is set to infinity, is the second neighbour. Exact in float64 (see
    :data:`_MAX_KEYED_ROWS`)."""
    n0, n1 = desc0.shape[0], desc1.shape[0]
    norms0, norms1, dot = _byte_dot_products(desc0, desc1)
    scale = float(1 << max(n0, n1).bit_length())
    rows, columns = torch.arange(n0), torch.arange(n1)
    row_offset = norms1.double() * scale + columns.double()  # |b_j|^2 S + j; the row's own |a_i|^2 is added last
    column_offset = norms0.double() * scale + rows.double()
    nearest_key, second_key = torch.empty(n0, dtype=torch.float64), torch.full((n0,), math.inf, dtype=torch.float64)
    column_key = torch.full((n1,), math.inf, dtype=torch.float64)
    size = max(1, min(n0, _KEY_BLOCK // n1))
    products, row_keys, column_keys = (torch.empty(size, n1, dtype=torch.float64) for _ in range(3))
    for start in range(0, n0, size):
        part = slice(start, min(start + size, n0))
        count = part.stop - start
        product, row_key, col_key = products[:count], row_keys[:count], column_keys[:count]
        product.copy_(dot(part))
        torch.add(row_offset[None], product, alpha=-2 * scale, out=row_key)
        torch.add(column_offset[part, None], product, alpha=-2 * scale, out=col_key)
        nearest_key[part] = smallest = row_key.amin(dim=1)
        if n1 > 1:
            row_key[torch.arange(count), torch.remainder(smallest, scale).long()] = math.inf
            second_key[part] = row_key.amin(dim=1)
        torch.minimum(column_key, col_key.amin(dim=0), out=column_key)
    nearest = torch.remainder(nearest_key, scale).long()

    def distance(key: torch.Tensor) -> torch.Tensor:
        return ((key - torch.remainder(key, scale)) / scale + norms0.double()).to(desc0.dtype).sqrt()

    # match_snn's ratio; 0 / 0 (a row at distance 0 from two columns) is 1, as is a single column's (no second)
    ratio = (torch.nan_to_num(distance(nearest_key) / distance(second_key), nan=1.0) if n1 > 1
             else desc0.new_ones(n0))
    mutual = torch.remainder(column_key, scale).long()[nearest] == rows
    return torch.stack([rows, nearest], 1), ratio, mutual


def matches_from_descriptor_matcher(
    lafs0: torch.Tensor,
    lafs1: torch.Tensor,
    idxs: torch.Tensor,
    dists: Optional[torch.Tensor] = None,
    mutual: Optional[Union[bool, torch.Tensor]] = None,
) -> dict[str, torch.Tensor]:
    r"""A FNFilter-ready matching dict from Kornia descriptor matching on LAFs (one image pair).

    Turns the output of :class:`kornia.feature.DescriptorMatcher`, :func:`~kornia.feature.match_snn`,
    :func:`~kornia.feature.match_smnn` (or :func:`match_nn_ratio`) on the LAFs of a local feature such as
    :class:`kornia.feature.SIFTFeature` into the flat layout of :class:`kornia.feature.LoFTR`, keypoint positions
    from :func:`kornia.feature.get_laf_center`.

    Args:
        lafs0: LAFs of image 0.
        lafs1: LAFs of image 1.
        idxs: ``[index in lafs0, index in lafs1]`` per match.
        dists: the matcher's second output. For ``snn`` / ``smnn`` (and :func:`match_nn_ratio`) it is the Lowe
            ratio and is returned as ``ratio``; for ``nn`` / ``mnn`` it is a descriptor distance, not a ratio:
            leave it out (or pass it only if the network was trained on the same quantity).
        mutual: mutual-nearest flags per match, or one bool for all (``True`` after ``mnn`` / ``smnn``, which keep
            mutual matches only); ``None`` leaves the key out.

    Returns:
        ``{"keypoints0", "keypoints1"}`` :math:`(M, 2)` pixels, ``"batch_indexes"`` :math:`(M,)` int64 zeros, and
        ``"ratio"`` :math:`(M,)` if ``dists`` is given, ``"mutual"`` :math:`(M,)` as 0. / 1. if ``mutual`` is.

    Shape:
        - lafs0: :math:`(1, N_0, 2, 3)`
        - lafs1: :math:`(1, N_1, 2, 3)`
        - idxs: :math:`(M, 2)`
        - dists: :math:`(M, 1)` or :math:`(M,)`
        - mutual: :math:`(M,)`

    Example:
        >>> import kornia.feature as KF
        >>> lafs0 = KF.laf_from_center_scale_ori(torch.rand(1, 5, 2) * 100, torch.ones(1, 5, 1, 1))
        >>> lafs1 = KF.laf_from_center_scale_ori(torch.rand(1, 6, 2) * 100, torch.ones(1, 6, 1, 1))
        >>> dists, idxs = KF.match_snn(torch.rand(5, 8), torch.rand(6, 8), th=1.0)
        >>> m = matches_from_descriptor_matcher(lafs0, lafs1, idxs, dists, mutual=False)
        >>> sorted(m), m["keypoints0"].shape == (idxs.shape[0], 2)
        (['batch_indexes', 'keypoints0', 'keypoints1', 'mutual', 'ratio'], True)
    """
    KORNIA_CHECK_SHAPE(lafs0, ["1", "N", "2", "3"])
    KORNIA_CHECK_SHAPE(lafs1, ["1", "N", "2", "3"])
    KORNIA_CHECK_SHAPE(idxs, ["M", "2"])
    idxs = idxs.long()
    centers0, centers1 = KF.get_laf_center(lafs0)[0], KF.get_laf_center(lafs1)[0]
    if idxs.numel():
        KORNIA_CHECK(
            bool((idxs[:, 0] >= 0).all() and (idxs[:, 0] < centers0.shape[0]).all()
                 and (idxs[:, 1] >= 0).all() and (idxs[:, 1] < centers1.shape[0]).all()),
            "matches_from_descriptor_matcher: idxs point outside the LAFs",
        )
    out = {
        "keypoints0": centers0[idxs[:, 0]],
        "keypoints1": centers1[idxs[:, 1]],
        "batch_indexes": torch.zeros(idxs.shape[0], dtype=torch.long, device=idxs.device),
    }
    dtype = out["keypoints0"].dtype
    if dists is not None:
        KORNIA_CHECK(dists.numel() == idxs.shape[0], f"dists holds {dists.numel()} values for {idxs.shape[0]} matches")
        out["ratio"] = dists.reshape(-1).to(dtype)
    if mutual is not None:
        if isinstance(mutual, bool):
            out["mutual"] = torch.full((idxs.shape[0],), float(mutual), dtype=dtype, device=idxs.device)
        else:
            KORNIA_CHECK(mutual.numel() == idxs.shape[0],
                         f"mutual holds {mutual.numel()} values for {idxs.shape[0]} matches")
            out["mutual"] = mutual.reshape(-1).to(dtype)
    return out


def concat_matches(matches: Sequence[Mapping[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    r"""Matching dicts of single pairs concatenated into one batch, ``batch_indexes`` = the pair's position.

    The result is the flat, unpadded layout of :class:`kornia.feature.LoFTR` on a batch: pass it to
    :class:`~kornia_fn.filter.FNFilter` with ``(B, 3, 3)`` intrinsics. A dict's own ``batch_indexes`` are
    ignored (each input is one pair); keys other than the keypoints must be present in every dict to be kept.

    Args:
        matches: one dict per image pair, e.g. from :func:`sift_matches`.

    Returns:
        One dict with the keys common to all inputs.

    Shape:
        - Output: ``keypoints0``, ``keypoints1`` :math:`(\sum M_b, 2)`, others :math:`(\sum M_b,)`

    Example:
        >>> a = {"keypoints0": torch.zeros(3, 2), "keypoints1": torch.zeros(3, 2), "ratio": torch.ones(3)}
        >>> b = {"keypoints0": torch.zeros(2, 2), "keypoints1": torch.zeros(2, 2), "ratio": torch.ones(2)}
        >>> concat_matches([a, b])["batch_indexes"].tolist()
        [0, 0, 0, 1, 1]
    """
    if not matches:
        raise ValueError("concat_matches: no matching dict given")
    keys = set(matches[0]).intersection(*matches[1:]) - {"batch_indexes"}
    for key in ("keypoints0", "keypoints1"):
        if key not in keys:
            raise KeyError(f"concat_matches: every matching dict needs {key!r}")
    device = matches[0]["keypoints0"].device
    out = {key: torch.cat([m[key] for m in matches], dim=0) for key in sorted(keys)}
    out["batch_indexes"] = torch.cat([
        torch.full((m["keypoints0"].shape[0],), b, dtype=torch.long, device=device) for b, m in enumerate(matches)
    ])
    return out


def _check_gray(image: torch.Tensor, name: str) -> None:
    KORNIA_CHECK_SHAPE(image, ["1", "1", "H", "W"])
    KORNIA_CHECK(image.is_floating_point(), f"SIFT: {name} must be a float grayscale image in [0, 1]")


def sift_features(
    image: torch.Tensor,
    num_features: int = 2000,
    upright: bool = False,
    rootsift: bool = True,
    descriptor_backend: str = "pyramid",
    feature: Optional[torch.nn.Module] = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    r"""Kornia SIFT keypoints and descriptors of one image, padding dropped.

    Detects and describes with :class:`kornia.feature.SIFTFeature` (the ``num_features`` strongest), then keeps
    the filled slots (:func:`kornia.feature.laf_is_filled`) and reads positions with
    :func:`kornia.feature.get_laf_center`. Runs offline (no weights). ``descriptor_backend`` defaults to
    ``"pyramid"``, several times faster than Kornia's ``"patch"`` default on a CPU; for throughput prefer
    :func:`opencv_sift_features`.

    Args:
        image: grayscale image in [0, 1].
        num_features: keypoints per image.
        upright: skip the orientation estimation.
        rootsift: RootSIFT descriptors (Kornia's default).
        descriptor_backend: ``"pyramid"`` or ``"patch"``, see :class:`kornia.feature.SIFTFeature`.
        feature: a prebuilt local feature ``image -> (lafs, responses, descriptors)`` to use instead (e.g. one
            :class:`~kornia.feature.SIFTFeature` reused over many images); the other options are then ignored.

    Returns:
        ``keypoints`` :math:`(N, 2)` pixels (pixel centres at integers) and ``descriptors`` :math:`(N, D)`.

    Shape:
        - image: :math:`(1, 1, H, W)`
        - Output: :math:`(N, 2)`, :math:`(N, D)`

    Example:
        >>> kps, descs = sift_features(torch.rand(1, 1, 64, 64), num_features=30)
        >>> kps.shape[0] == descs.shape[0] <= 30, descs.shape[1]
        (True, 128)
    """
    _check_gray(image, "image")
    if feature is None:
        feature = KF.SIFTFeature(num_features, upright=upright, rootsift=rootsift,
                                 descriptor_backend=descriptor_backend, device=image.device)
    lafs, _, descs = feature(image)
    filled = KF.laf_is_filled(lafs)[0]
    return KF.get_laf_center(lafs)[0, filled], descs[0, filled]


def matches_from_features(
    keypoints0: torch.Tensor, descriptors0: torch.Tensor, keypoints1: torch.Tensor, descriptors1: torch.Tensor
) -> dict[str, torch.Tensor]:
    r"""Putative matches of two described keypoint sets by :func:`match_nn_ratio`, as a FNFilter-ready dict.

    Args:
        keypoints0: keypoints of image 0, pixels.
        descriptors0: their descriptors.
        keypoints1: keypoints of image 1.
        descriptors1: their descriptors.

    Returns:
        ``{"keypoints0", "keypoints1"}`` :math:`(N_0, 2)`, ``"batch_indexes"`` :math:`(N_0,)` zeros, ``"ratio"``
        and ``"mutual"`` (0. / 1.) :math:`(N_0,)`, in the dtype of ``keypoints0``; and ``"idxs"`` :math:`(N_0, 2)`
        int64, each match's ``[index in keypoints0, index in keypoints1]`` (Kornia's ``idxs`` layout), so that
        FNFilter's per-match outputs, aligned with the rows, map back to the keypoints.

    Shape:
        - keypoints0: :math:`(N_0, 2)`, descriptors0: :math:`(N_0, D)`
        - keypoints1: :math:`(N_1, 2)`, descriptors1: :math:`(N_1, D)`

    Example:
        >>> m = matches_from_features(torch.rand(5, 2), torch.rand(5, 8), torch.rand(7, 2), torch.rand(7, 8))
        >>> m["keypoints1"].shape, m["mutual"].dtype, m["idxs"].shape
        (torch.Size([5, 2]), torch.float32, torch.Size([5, 2]))
    """
    descriptors0, descriptors1 = _checked_described("matches_from_features", keypoints0, descriptors0, keypoints1,
                                                    descriptors1)
    idxs, ratio, mutual = match_nn_ratio(descriptors0, descriptors1)
    dtype = keypoints0.dtype
    return {
        "keypoints0": keypoints0[idxs[:, 0]],
        "keypoints1": keypoints1[idxs[:, 1]].to(dtype),
        "batch_indexes": torch.zeros(idxs.shape[0], dtype=torch.long, device=keypoints0.device),
        "ratio": ratio.to(dtype),
        "mutual": mutual.to(dtype),
        "idxs": idxs,
    }


def sift_matches(
    image0: torch.Tensor,
    image1: torch.Tensor,
    num_features: int = 2000,
    upright: bool = False,
    rootsift: bool = True,
    descriptor_backend: str = "pyramid",
    feature: Optional[torch.nn.Module] = None,
) -> dict[str, torch.Tensor]:
    r"""Putative SIFT matches of two images with Kornia: every keypoint of image 0 to its nearest neighbour.

    :func:`sift_features` on both images (Kornia's :class:`~kornia.feature.SIFTFeature`, offline), then
    :func:`match_nn_ratio`: no ratio or mutual filtering, both kept as side information, as in OANet's data.

    Args:
        image0: grayscale image 0 in [0, 1].
        image1: grayscale image 1 in [0, 1].
        num_features: keypoints per image.
        upright: skip the orientation estimation.
        rootsift: RootSIFT descriptors (Kornia's default).
        descriptor_backend: ``"pyramid"`` (default here, faster on CPU) or ``"patch"`` (Kornia's default).
        feature: a prebuilt local feature to use instead, see :func:`sift_features`.

    Returns:
        ``{"keypoints0", "keypoints1"}`` :math:`(M, 2)` pixels, ``"batch_indexes"`` :math:`(M,)` zeros,
        ``"ratio"`` :math:`(M,)` and ``"mutual"`` :math:`(M,)` (0. / 1.), with :math:`M` the number of keypoints
        found in image 0 (at most ``num_features``), and ``"idxs"`` :math:`(M, 2)` into each image's keypoints
        (:func:`matches_from_features`). Pass it to FNFilter with the intrinsics: ``fn({**matches, "K0": K0, "K1": K1})``.

    Shape:
        - image0, image1: :math:`(1, 1, H, W)`

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> img = torch.rand(1, 1, 64, 64, generator=g)
        >>> m = sift_matches(img, img.flip(-1), num_features=50)
        >>> sorted(m), m["keypoints0"].shape[1], bool((m["ratio"] <= 1).all())
        (['batch_indexes', 'idxs', 'keypoints0', 'keypoints1', 'mutual', 'ratio'], 2, True)
    """
    _check_gray(image0, "image0")
    _check_gray(image1, "image1")
    if feature is None:
        feature = KF.SIFTFeature(num_features, upright=upright, rootsift=rootsift,
                                 descriptor_backend=descriptor_backend, device=image0.device)
    kp0, desc0 = sift_features(image0, feature=feature)
    kp1, desc1 = sift_features(image1, feature=feature)
    return matches_from_features(kp0, desc0, kp1, desc1)


def opencv_sift_features(
    image: np.ndarray, num_features: int = 2000, contrast_threshold: float = OANET_CONTRAST_THRESHOLD,
    rootsift: bool = False
) -> tuple[torch.Tensor, torch.Tensor]:
    r"""OpenCV SIFT keypoints and descriptors of one image, OANet's settings by default.

    :func:`kornia_fn.opencv_sift.detect_sift` (``cv2.SIFT_create(nfeatures=num_features,
    contrastThreshold=contrast_threshold)``; OpenCV may return a few more keypoints than ``num_features``, ties in
    response, or fewer, flat images) as tensors.

    Args:
        image: ``uint8`` (or float in [0, 1]) grayscale ``(H, W)`` or BGR ``(H, W, 3)``, as from ``cv2.imread``.
        num_features: OpenCV's ``nfeatures``.
        contrast_threshold: OpenCV's ``contrastThreshold`` (OANet: 1e-5, i.e. keep weak keypoints too).
        rootsift: convert the descriptors to RootSIFT (L1 normalize, square root).

    Returns:
        ``keypoints`` :math:`(N, 2)` float32 pixels and ``descriptors`` :math:`(N, 128)` float32, CPU.

    Shape:
        - image: :math:`(H, W)` or :math:`(H, W, 3)`
        - Output: :math:`(N, 2)`, :math:`(N, 128)`

    Example:
        >>> img = (np.random.default_rng(0).random((80, 80)) * 255).astype(np.uint8)
        >>> kps, descs = opencv_sift_features(img, num_features=50)
        >>> kps.shape[0] == descs.shape[0] > 0, descs.shape[1]
        (True, 128)
    """
    keypoints, descriptors = detect_sift(image, num_features, contrast_threshold)
    points, desc = torch.from_numpy(keypoints), torch.from_numpy(descriptors)
    if rootsift and desc.numel():
        desc = (desc / desc.abs().sum(dim=1, keepdim=True).clamp_min(1e-7)).sqrt()
    return points, desc


def opencv_sift_matches(
    image0: np.ndarray,
    image1: np.ndarray,
    num_features: int = 2000,
    contrast_threshold: float = OANET_CONTRAST_THRESHOLD,
    rootsift: bool = False,
) -> dict[str, torch.Tensor]:
    r"""Putative SIFT matches with OpenCV, OANet's dump protocol: SIFT 2000, every keypoint to its nearest neighbour.

    :func:`opencv_sift_features` on both images, then brute-force nearest neighbours (:func:`match_nn_ratio`):
    Lowe ratio and mutual flag kept, nothing filtered.

    Args:
        image0: image 0, ``uint8`` (or float in [0, 1]), grayscale ``(H, W)`` or BGR ``(H, W, 3)``.
        image1: image 1, likewise.
        num_features: OpenCV's ``nfeatures``.
        contrast_threshold: OpenCV's ``contrastThreshold``.
        rootsift: RootSIFT descriptors.

    Returns:
        The dict of :func:`sift_matches` (float32 tensors, CPU).

    Shape:
        - image0, image1: :math:`(H, W)` or :math:`(H, W, 3)`
        - Output: ``keypoints0``, ``keypoints1`` :math:`(M, 2)`; ``batch_indexes``, ``ratio``, ``mutual``
          :math:`(M,)`

    Example:
        >>> rng = np.random.default_rng(0)
        >>> img = (rng.random((80, 80)) * 255).astype(np.uint8)
        >>> m = opencv_sift_matches(img, img[:, ::-1].copy(), num_features=100)
        >>> m["keypoints0"].shape[0] == m["ratio"].shape[0] > 0
        True
    """
    kp0, desc0 = opencv_sift_features(image0, num_features, contrast_threshold, rootsift)
    kp1, desc1 = opencv_sift_features(image1, num_features, contrast_threshold, rootsift)
    return matches_from_features(kp0, desc0, kp1, desc1)


def approximate_intrinsics(
    height: int,
    width: int,
    fov_deg: Optional[float] = None,
    focal_factor: float = APPROXIMATE_FOCAL_FACTOR,
    dtype: torch.dtype = torch.float32,
    device: Optional[torch.device] = None,
) -> torch.Tensor:
    r"""A pinhole ``K`` guessed from the image size, for images without calibration.

    The focal length is :math:`f_x = f_y = \text{focal\_factor} \cdot \max(H, W)` (1.2 by default, a horizontal
    field of view of about 45 degrees on the larger side, typical of phone and compact cameras), or, when
    ``fov_deg`` is given, :math:`\max(H, W) / (2 \tan(\text{fov} / 2))` with ``fov_deg`` the field of view along the
    larger side. The principal point is the image centre, :math:`((W - 1) / 2, (H - 1) / 2)` with pixel centres at
    integers. A wrong focal length biases the pose: use real intrinsics (EXIF, calibration) whenever possible.

    Args:
        height: image height in pixels.
        width: image width in pixels.
        fov_deg: field of view along the larger side in degrees, in (0, 180); overrides ``focal_factor``.
        focal_factor: focal length as a multiple of the larger side.
        dtype: the output dtype.
        device: the output device.

    Returns:
        ``K``.

    Shape:
        - Output: :math:`(3, 3)`

    Example:
        >>> approximate_intrinsics(480, 640)
        tensor([[768.0000,   0.0000, 319.5000],
                [  0.0000, 768.0000, 239.5000],
                [  0.0000,   0.0000,   1.0000]])
        >>> round(approximate_intrinsics(480, 640, fov_deg=90.0)[0, 0].item(), 3)
        320.0
    """
    if not (math.isfinite(height) and math.isfinite(width) and height > 0 and width > 0):
        raise ValueError(f"approximate_intrinsics: image size must be positive, got {height} x {width}")
    if not dtype.is_floating_point:
        raise ValueError(f"approximate_intrinsics: dtype must be floating point (K holds half pixels), got {dtype}")
    side = max(height, width)
    if fov_deg is not None:
        if not 0.0 < fov_deg < 180.0:
            raise ValueError(f"approximate_intrinsics: fov_deg must lie in (0, 180), got {fov_deg}")
        focal = side / (2.0 * math.tan(math.radians(fov_deg) / 2.0))
    else:
        if not (math.isfinite(focal_factor) and focal_factor > 0):
            raise ValueError(f"approximate_intrinsics: focal_factor must be positive and finite, got {focal_factor}")
        focal = focal_factor * side
    return torch.tensor(
        [[focal, 0.0, (width - 1) / 2.0], [0.0, focal, (height - 1) / 2.0], [0.0, 0.0, 1.0]], dtype=dtype, device=device
    )


class MissingWeightsError(InputError):
    """A learned detector's weights file is not where Kornia reads it offline (the torch hub cache)."""


def aliked_checkpoint(model_name: str = "aliked-n16") -> Path:
    """Where :meth:`kornia.feature.ALIKED.from_pretrained` keeps (and looks first for) ``model_name``'s weights.

    ``<torch.hub.get_dir()>/checkpoints/<model_name>.pth``: ``$TORCH_HOME/hub/checkpoints/`` when ``TORCH_HOME`` is
    set, ``~/.cache/torch/hub/checkpoints/`` by default.

    Example:
        >>> aliked_checkpoint("aliked-t16").name
        'aliked-t16.pth'
    """
    return Path(torch.hub.get_dir()) / "checkpoints" / f"{model_name}.pth"


def load_aliked(model_name: str = "aliked-n16", num_features: int = 2000,
                device: Union[str, torch.device] = "cpu") -> torch.nn.Module:
    r"""Kornia's pretrained :class:`~kornia.feature.ALIKED`, read from the torch hub cache only: nothing is downloaded.

    The network and the file of :meth:`kornia.feature.ALIKED.from_pretrained` (:func:`aliked_checkpoint`), loaded
    here without its download fallback, so that a missing file is one clear error instead of minutes of retries
    against an unreachable server.

    Args:
        model_name: ``"aliked-n16"`` or ``"aliked-t16"`` (:data:`ALIKED_MODELS`).
        num_features: the most keypoints per image (the highest-scoring ones).
        device: where the network runs.

    Returns:
        The network in evaluation mode.

    Raises:
        MissingWeightsError: the weights file is absent or unreadable; the message names the path and how to put
            the file there.
    """
    path = aliked_checkpoint(model_name)
    how = (f"put {model_name}.pth (from https://github.com/Shiaoming/ALIKED/tree/main/models, BSD 3-Clause; what "
           f"kornia.feature.ALIKED.from_pretrained downloads where a network is reachable) in {path.parent}, or set "
           f"TORCH_HOME to a folder whose hub/checkpoints/ holds it")
    if not path.is_file():
        raise MissingWeightsError(f"ALIKED weights not found: {path} does not exist (Kornia looks in "
                                  f"torch.hub.get_dir()/checkpoints); {how}")
    try:
        state = torch.load(path, map_location=device, weights_only=True)
        model = KF.ALIKED(model_name=model_name, max_num_keypoints=num_features)
        model.load_state_dict(state)
    except Exception as error:  # torch's messages of a damaged file are cryptic
        raise MissingWeightsError(f"ALIKED weights {path} cannot be read as {model_name}'s "
                                  f"({type(error).__name__}: {str(error)[:200]}); {how}") from None
    return model.to(device).eval()


def aliked_features(image: torch.Tensor, feature: torch.nn.Module) -> tuple[torch.Tensor, torch.Tensor]:
    r"""ALIKED keypoints and their L2-normalised descriptors of one image.

    Args:
        image: grayscale (or RGB) image in [0, 1].
        feature: the network, from :func:`load_aliked`.

    Returns:
        ``keypoints`` :math:`(N, 2)` pixels and ``descriptors`` :math:`(N, D)`, ``D`` 128 (ALIKED-N16) or 64 (T16).

    Shape:
        - image: :math:`(1, 1, H, W)` or :math:`(1, 3, H, W)`
        - Output: :math:`(N, 2)`, :math:`(N, D)`
    """
    KORNIA_CHECK_SHAPE(image, ["1", "C", "H", "W"])
    KORNIA_CHECK(image.is_floating_point(), "ALIKED: the image must be a float image in [0, 1]")
    found = feature(image)[0]
    return found.keypoints, found.descriptors


def _checked_described(owner: str, keypoints0: torch.Tensor, descriptors0: torch.Tensor, keypoints1: torch.Tensor,
                       descriptors1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Floating-point keypoints ``(N, 2)`` / ``(M, 2)`` with one descriptor each (:func:`_checked_descriptors`),
    else the :class:`InputError` of ``owner`` naming the problem; returns the checked descriptors."""
    for name, keypoints in (("keypoints0", keypoints0), ("keypoints1", keypoints1)):
        if not isinstance(keypoints, torch.Tensor) or not keypoints.is_floating_point():
            kind = keypoints.dtype if isinstance(keypoints, torch.Tensor) else type(keypoints).__name__
            raise InputError(f"{owner}: {name} must be a floating-point tensor of pixel positions, got {kind} "
                             "(its side data would take that dtype)")
        if keypoints.ndim != 2 or keypoints.shape[1] != 2:
            raise InputError(f"{owner}: {name} must be (N, 2) pixel positions, got shape {tuple(keypoints.shape)}")
    descriptors0, descriptors1 = _checked_descriptors(owner, descriptors0, descriptors1,
                                                      ("descriptors0", "descriptors1"))
    for index, keypoints, descriptors in ((0, keypoints0, descriptors0), (1, keypoints1, descriptors1)):
        if keypoints.shape[0] != descriptors.shape[0]:
            raise InputError(f"{owner}: {keypoints.shape[0]} keypoints{index} but {descriptors.shape[0]} "
                             f"descriptors{index}; one descriptor per keypoint")
    return descriptors0, descriptors1


def mutual_nn_matches(
    keypoints0: torch.Tensor, descriptors0: torch.Tensor, keypoints1: torch.Tensor, descriptors1: torch.Tensor
) -> dict[str, torch.Tensor]:
    r"""Mutual nearest neighbours of learned descriptors (ALIKED), as a FNFilter-ready dict.

    The descriptors are L2-normalised, then matched by :func:`kornia.feature.match_mnn`. Each match keeps its
    cosine ``similarity`` as side data; the dict holds no ``ratio`` or ``mutual`` (SIFT's side inputs), so that
    ``FNFilter(pretrained=True)`` runs its ``"any"`` weights on it, never the ``"sift"`` network.

    Args:
        keypoints0: keypoints of image 0, pixels.
        descriptors0: their descriptors, finite.
        keypoints1: keypoints of image 1.
        descriptors1: their descriptors.

    Returns:
        ``{"keypoints0", "keypoints1"}`` :math:`(M, 2)`, ``"batch_indexes"`` :math:`(M,)` zeros, ``"similarity"``
        :math:`(M,)` in [-1, 1], and ``"idxs"`` :math:`(M, 2)` int64 into each image's keypoints.

    Raises:
        InputError: a descriptor holds NaN or infinity.

    Example:
        >>> d0 = torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.7, 0.7]])
        >>> d1 = torch.tensor([[0.0, 2.0], [3.0, 0.1]])
        >>> m = mutual_nn_matches(torch.rand(3, 2), d0, torch.rand(2, 2), d1)
        >>> m["idxs"].tolist(), sorted(m)
        ([[0, 1], [1, 0]], ['batch_indexes', 'idxs', 'keypoints0', 'keypoints1', 'similarity'])
    """
    descriptors0, descriptors1 = _checked_described("mutual_nn_matches", keypoints0, descriptors0, keypoints1,
                                                    descriptors1)
    dtype, device = keypoints0.dtype, keypoints0.device
    if descriptors0.shape[0] == 0 or descriptors1.shape[0] == 0:
        idxs = torch.zeros(0, 2, dtype=torch.long, device=device)
        similarity = torch.zeros(0, dtype=dtype, device=device)
    else:
        desc0 = torch.nn.functional.normalize(descriptors0.float(), dim=1)
        desc1 = torch.nn.functional.normalize(descriptors1.float(), dim=1).to(desc0.device)
        similarity_matrix = desc0 @ desc1.T
        # the L2 distance of unit vectors, clamped: rounding can make 2 - 2 cos slightly negative
        dm = (2.0 - 2.0 * similarity_matrix).clamp_min(0.0).sqrt()
        _, idxs = KF.match_mnn(desc0, desc1, dm=dm)
        idxs = idxs[idxs[:, 0].argsort()].to(device)  # in image 0's order
        similarity = similarity_matrix[idxs[:, 0], idxs[:, 1]].to(dtype)
    return {
        "keypoints0": keypoints0[idxs[:, 0]],
        "keypoints1": keypoints1[idxs[:, 1]].to(dtype),
        "batch_indexes": torch.zeros(idxs.shape[0], dtype=torch.long, device=device),
        "similarity": similarity,
        "idxs": idxs,
    }


def lightglue_checkpoint(features: str = "aliked") -> Path:
    """Where :class:`kornia.feature.LightGlue` ``(features)`` keeps (and looks first for) its weights.

    ``<torch.hub.get_dir()>/checkpoints/`` and Kornia's cache name, ``<weights>_<version>.pth`` with every dot made a
    dash (``aliked_lightglue_v0-1_arxiv-pth`` for ALIKED: no ``.pth`` suffix), read from
    :class:`~kornia.feature.LightGlue`'s own configuration.

    Args:
        features: a configuration of :attr:`kornia.feature.LightGlue.features`, e.g. ``"aliked"``.

    Example:
        >>> lightglue_checkpoint("aliked").name
        'aliked_lightglue_v0-1_arxiv-pth'
    """
    name = f"{KF.LightGlue.features[features]['weights']}_{KF.LightGlue.version}.pth".replace(".", "-")
    return Path(torch.hub.get_dir()) / "checkpoints" / name


def _lightglue_sources(features: str) -> list[str]:
    """The URLs :class:`kornia.feature.LightGlue` downloads ``features``' weights from (Hugging Face, then GitHub)."""
    from kornia.core.download import hf_url

    stem = features.replace("-", "_")
    return [hf_url("lightglue", f"{stem}_lightglue.pth"), KF.LightGlue.url.format(KF.LightGlue.version, stem)]


def _renamed_lightglue_state(state: Mapping[str, Any], num_layers: int) -> dict[str, Any]:
    """A LightGlue checkpoint's keys in Kornia's layout: the renames :class:`kornia.feature.LightGlue` applies when it
    loads a downloaded file (the published files name the layers ``self_attn.<i>``, ``cross_attn.<i>``)."""
    state = {key.removeprefix("matcher."): value for key, value in state.items()}
    for i in range(num_layers):
        for old, new in ((f"self_attn.{i}", f"transformers.{i}.self_attn"),
                         (f"cross_attn.{i}", f"transformers.{i}.cross_attn")):
            state = {key.replace(old, new): value for key, value in state.items()}
    return state


def load_lightglue(features: str = "aliked", device: Union[str, torch.device] = "cpu") -> torch.nn.Module:
    r"""Kornia's pretrained :class:`~kornia.feature.LightGlue` for ``features``, read from the torch hub cache only.

    The network and the file of ``KF.LightGlue(features)`` (:func:`lightglue_checkpoint`), loaded here without its
    download fallback (and without its moving aside and fetching again of a file it cannot load), so that a missing
    or damaged file is one clear error instead of minutes of retries against an unreachable server. The network is
    LightGlue's configuration for ``features`` (its early stopping, point pruning and ``filter_threshold`` 0.1).

    Args:
        features: the tools' ``--features`` name, one of :data:`LIGHTGLUE_FEATURES` (``"aliked"``: ALIKED-N16).
        device: where the network runs.

    Returns:
        The network in evaluation mode.

    Raises:
        ValueError: ``features`` has no LightGlue weights.
        MissingWeightsError: the weights file is absent or cannot be read as LightGlue's; the message names the
            path, where the file comes from and how to put it there.
    """
    if features not in LIGHTGLUE_FEATURES:
        raise ValueError(f"no LightGlue weights for features {features!r}; LightGlue takes {tuple(LIGHTGLUE_FEATURES)}")
    preset = LIGHTGLUE_FEATURES[features]
    path = lightglue_checkpoint(preset)
    sources = _lightglue_sources(preset)
    how = (f"download {sources[1].rsplit('/', 1)[1]} (LightGlue's weights for {preset}, Apache-2.0: {sources[1]} or "
           f"{sources[0]}; what kornia.feature.LightGlue({preset!r}) downloads where a network is reachable) and save "
           f"it as {path} (Kornia's cache name, dots as dashes), or set TORCH_HOME to a folder whose hub/checkpoints/ "
           f"holds it under that name")
    if not path.is_file():
        raise MissingWeightsError(f"LightGlue weights not found: {path} does not exist (Kornia looks in "
                                  f"torch.hub.get_dir()/checkpoints); {how}")
    conf = {key: value for key, value in KF.LightGlue.features[preset].items() if key != "weights"}
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
        if not isinstance(state, Mapping):
            raise TypeError(f"holds a {type(state).__name__}, not a state dict")
        model = KF.LightGlue(features=None, **conf)
        missing = model.load_state_dict(_renamed_lightglue_state(state, model.conf.n_layers), strict=False)
        parameters = dict(model.named_parameters())
        absent = [key for key in missing.missing_keys if key in parameters]  # derived buffers may be absent
        if absent:
            raise KeyError(f"{len(absent)} of the network's {len(parameters)} parameters are not in the file, e.g. "
                           f"{absent[0]}")
    except Exception as error:  # torch's messages of a damaged file are cryptic
        raise MissingWeightsError(f"LightGlue weights {path} cannot be read as LightGlue's for {preset} "
                                  f"({type(error).__name__}: {str(error)[:200]}); {how}") from None
    return model.to(device).eval()


def lightglue_matches(
    keypoints0: torch.Tensor,
    descriptors0: torch.Tensor,
    keypoints1: torch.Tensor,
    descriptors1: torch.Tensor,
    lightglue: torch.nn.Module,
    hw0: Sequence[int],
    hw1: Sequence[int],
) -> dict[str, torch.Tensor]:
    r"""LightGlue's matches of two described keypoint sets (ALIKED), as a FNFilter-ready dict.

    Runs ``lightglue`` (:func:`load_lightglue`, or any :class:`kornia.feature.LightGlue` whose ``input_dim`` is the
    descriptors') on the pair, keypoints normalised by the image sizes as LightGlue does. Each match keeps
    LightGlue's ``scores`` (its match confidence, in [0, 1]); the dict holds no ``ratio`` or ``mutual`` (SIFT's side
    inputs) and no ``confidence``, so that ``FNFilter(pretrained=True)`` runs its ``"any"`` weights on it. LightGlue's
    matches are mutual and above its ``filter_threshold``: fewer than :func:`mutual_nn_matches` gives, and mostly
    right.

    Args:
        keypoints0: keypoints of image 0, pixels, inside the image.
        descriptors0: their descriptors, finite.
        keypoints1: keypoints of image 1.
        descriptors1: their descriptors.
        lightglue: the network, in evaluation mode.
        hw0: ``(height, width)`` of image 0 as the keypoints were found in it.
        hw1: ``(height, width)`` of image 1.

    Returns:
        ``{"keypoints0", "keypoints1"}`` :math:`(M, 2)`, ``"batch_indexes"`` :math:`(M,)` zeros, ``"scores"``
        :math:`(M,)`, and ``"idxs"`` :math:`(M, 2)` int64 into each image's keypoints, in image 0's order; on the
        keypoints' device.

    Raises:
        InputError: a descriptor holds NaN or infinity, an image size is not two positive integers, or keypoints lie
            outside their image.

    Example:
        >>> import kornia.feature as KF
        >>> glue = KF.LightGlue(features=None, input_dim=8, descriptor_dim=8, n_layers=1, num_heads=1,
        ...                     filter_threshold=0.0, depth_confidence=-1, width_confidence=-1).eval()
        >>> g = torch.Generator().manual_seed(0)
        >>> kp, desc = torch.rand(20, 2, generator=g) * 60, torch.randn(20, 8, generator=g)
        >>> m = lightglue_matches(kp, desc, kp, desc, glue, (64, 64), (64, 64))
        >>> sorted(m), bool((m["keypoints0"] == kp[m["idxs"][:, 0]]).all())
        (['batch_indexes', 'idxs', 'keypoints0', 'keypoints1', 'scores'], True)
    """
    descriptors0, descriptors1 = _checked_described("lightglue_matches", keypoints0, descriptors0, keypoints1,
                                                    descriptors1)
    sizes = []
    for name, hw in (("hw0", hw0), ("hw1", hw1)):
        if len(hw) != 2 or not all(int(side) == side and side > 0 for side in hw):
            raise InputError(f"lightglue_matches: {name} must be the image's (height, width), two positive integers; "
                             f"got {tuple(hw)}")
        sizes.append((int(hw[1]), int(hw[0])))  # LightGlue's image_size is (width, height)
    for name, kp, (width, height) in (("keypoints0", keypoints0, sizes[0]), ("keypoints1", keypoints1, sizes[1])):
        outside = (kp[:, 0] < 0) | (kp[:, 0] > width) | (kp[:, 1] < 0) | (kp[:, 1] > height)
        if bool(outside.any()):
            raise InputError(f"lightglue_matches: {int(outside.sum())} of {name} lie outside the {width}x{height} "
                             "image its size gives (LightGlue normalises the keypoints by it); give the (height, "
                             "width) of the image the keypoints were found in.")
    dtype, device = keypoints0.dtype, keypoints0.device
    if descriptors0.shape[0] == 0 or descriptors1.shape[0] == 0:
        idxs = torch.zeros(0, 2, dtype=torch.long, device=device)
        scores = torch.zeros(0, dtype=dtype, device=device)
    else:
        on = next(lightglue.parameters()).device
        data = {f"image{i}": {"keypoints": kp[None].float().to(on), "descriptors": desc[None].float().to(on),
                              "image_size": torch.tensor([size], device=on)}
                for i, (kp, desc, size) in enumerate(((keypoints0, descriptors0, sizes[0]),
                                                      (keypoints1, descriptors1, sizes[1])))}
        with torch.no_grad():
            out = lightglue(data)
        idxs, scores = out["matches"][0].long(), out["scores"][0]
        order = idxs[:, 0].argsort()
        idxs, scores = idxs[order].to(device), scores[order].to(device=device, dtype=dtype)
    return {
        "keypoints0": keypoints0[idxs[:, 0]],
        "keypoints1": keypoints1[idxs[:, 1]].to(dtype),
        "batch_indexes": torch.zeros(idxs.shape[0], dtype=torch.long, device=device),
        "scores": scores,
        "idxs": idxs,
    }


def match_features(
    features: str, keypoints0: torch.Tensor, descriptors0: torch.Tensor, keypoints1: torch.Tensor,
    descriptors1: torch.Tensor, lightglue: Optional[torch.nn.Module] = None, hw0: Optional[Sequence[int]] = None,
    hw1: Optional[Sequence[int]] = None,
) -> dict[str, torch.Tensor]:
    """The matches of the tools' ``--features``: :func:`matches_from_features` for SIFT (every keypoint of image 0,
    with ``ratio`` and ``mutual``), :func:`mutual_nn_matches` for ALIKED (:data:`ALIKED_MODELS`), or, with
    ``lightglue`` (``--matcher lightglue``, :func:`load_lightglue`), :func:`lightglue_matches` for the features of
    :data:`LIGHTGLUE_FEATURES`.

    Args:
        features: one of :data:`FEATURES`.
        keypoints0: keypoints of image 0, pixels.
        descriptors0: their descriptors.
        keypoints1: keypoints of image 1.
        descriptors1: their descriptors.
        lightglue: LightGlue's network; ``None``: the features' own matching.
        hw0: ``(height, width)`` of image 0 as the keypoints were found in it; needed with ``lightglue``.
        hw1: likewise of image 1.

    Raises:
        ValueError: unknown ``features``, ``lightglue`` for features it has no weights for, or without the sizes.

    Example:
        >>> kps, descs = torch.rand(4, 2), torch.eye(4)
        >>> aliked = match_features("aliked", kps, descs, kps, descs)
        >>> sorted(aliked), aliked["idxs"].tolist()
        (['batch_indexes', 'idxs', 'keypoints0', 'keypoints1', 'similarity'], [[0, 0], [1, 1], [2, 2], [3, 3]])
    """
    if features not in FEATURES:
        raise ValueError(f"unknown features {features!r}; choose from {FEATURES}")
    if lightglue is not None:
        if features not in LIGHTGLUE_FEATURES:
            raise ValueError(f"LightGlue matches {tuple(LIGHTGLUE_FEATURES)} features, not {features!r}")
        if hw0 is None or hw1 is None:
            raise ValueError("match_features: LightGlue needs both images' sizes, hw0 and hw1")
        return lightglue_matches(keypoints0, descriptors0, keypoints1, descriptors1, lightglue, hw0, hw1)
    matcher = mutual_nn_matches if features in ALIKED_MODELS else matches_from_features
    return matcher(keypoints0, descriptors0, keypoints1, descriptors1)
