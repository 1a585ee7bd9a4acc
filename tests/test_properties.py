"""Property-based tests (hypothesis) of the library's boundary: FNFilter, weighted_eight_point and OANetPairs.

The property, for every input the strategies draw (wrong shapes and dtypes; NaN, inf, huge, tiny, duplicated,
collinear and identical points; batch_indexes of any integer dtype, with gaps, out of range or negative; singular,
NaN or non-3x3 intrinsics; HDF5 files truncated, with flipped bytes, missing keys, wrong shapes and dtypes): the
call gives its documented result, or raises the project's own error with a message that names the argument or
key at fault. Which inputs are legal is stated here once more, from the docstrings (the ``*_blame`` oracles), so a
legal input that is refused fails as surely as an illegal one that is accepted. Any other outcome (a RuntimeError
from torch, an IndexError, a hang, a crash) is a bug; each one these properties found has a plain regression test
at the end of this file.

Profiles: ``ci`` (the default: 40 examples per test, derandomized, so every run draws the same inputs) and ``fuzz``
(``make fuzz``, i.e. ``HYPOTHESIS_PROFILE=fuzz``: many random examples, failures kept in ``.hypothesis/``).
"""

from __future__ import annotations

import math
import multiprocessing
import os
import traceback
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any, Callable, Optional

import h5py
import numpy as np
import pytest
import torch
from conftest import make_two_view
from hypothesis import HealthCheck, event, given, note, settings
from hypothesis import strategies as st

from kornia_fn import FNFilter
from kornia_fn.checks import MAX_KEYPOINT_COORDINATE, MAX_SKEW_PX
from kornia_fn.data.oanet import (
    FLAG_KEYS,
    GEOMETRY_KEYS,
    OANET_KEYS,
    CorruptPairError,
    OANetFormatError,
    OANetPairs,
    UnreadableFileError,
    write_oanet_hdf5,
)
from kornia_fn.errors import InputError
from kornia_fn.geometry import MIN_CORRESPONDENCES, essential_from_pose, pose_from_essential, weighted_eight_point

settings.register_profile(
    "ci", max_examples=40, deadline=None, derandomize=True, database=None, print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.register_profile(
    "fuzz", max_examples=2000, deadline=None, print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

TINY = dict(channels=8, clusters=4, depth=2, level2_blocks=1)
with torch.random.fork_rng():  # built once per module, without moving the global RNG of other modules' tests
    torch.manual_seed(0)
    PLAIN = FNFilter(**TINY).eval()
    WITH_SIDE = FNFilter(side_info=("ratio", "mutual"), **TINY).eval()
FILTERS = {"plain": PLAIN, "side": WITH_SIDE}

FLOAT_DTYPES = (torch.float32, torch.float64, torch.float16, torch.bfloat16)
OTHER_DTYPES = (torch.int64, torch.int32, torch.int16, torch.uint8, torch.bool)
INDEX_DTYPES = (torch.int64, torch.int32, torch.int16, torch.int8, torch.uint8, torch.uint16, torch.uint32, torch.uint64)
POINT_KINDS = ("scene", "random", "duplicated", "collinear", "identical", "huge", "tiny")
#: Point kinds to draw from: a real scene or noise (which the filter can fit) as often as the degenerate ones.
DRAWN_KINDS = ("scene", "random") * 2 + POINT_KINDS[2:]
SPECIAL_VALUES = (math.nan, math.inf, -math.inf, 1e30, -1e30, 1e-30, 0.0)
FINITE_SPECIAL_VALUES = (1e30, -1e30, 1e-30, 0.0)
#: Tolerance on unit norms and orthonormality of outputs in each dtype.
TOLERANCE = {torch.float64: 1e-6, torch.float32: 1e-4, torch.float16: 3e-2, torch.bfloat16: 3e-2}


def pick(draw: Callable, clean: Any, bad: tuple, corrupt: bool) -> Any:
    """``clean``, or with ``corrupt`` one of ``bad`` an eighth of the time, so that most broken inputs have one
    thing wrong (hypothesis shrinks towards ``clean``)."""
    if not corrupt or not bad:
        return clean
    return draw(st.sampled_from((clean,) * (7 * len(bad)) + tuple(bad)))


def match_count(high: int) -> st.SearchStrategy:
    """Enough matches for the eight-point (most of the time), or fewer."""
    return st.one_of(st.integers(MIN_CORRESPONDENCES, high), st.integers(0, MIN_CORRESPONDENCES - 1))


def is_tensor_of(x: Any, floating: bool) -> bool:
    return isinstance(x, torch.Tensor) and x.is_floating_point() == floating and not x.is_complex()


def all_finite(x: torch.Tensor) -> bool:
    return bool(torch.isfinite(x.double()).all())


# ----------------------------------------------------------------------------- points
def points(kind: str, num_pairs: int, n: int, seed: int, pixels: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Two views' points ``(B, n, 2)``, float64, pixels or normalized: a real scene, noise or a degenerate set."""
    rng = np.random.default_rng(seed)
    shape = (num_pairs, n, 2)
    if kind == "scene" and num_pairs and n:
        g = make_two_view(batch=num_pairs, n=n, seed=seed, outliers=0.3)
        return tuple(g[key].numpy().copy() for key in (("kp0", "kp1") if pixels else ("x0", "x1")))
    span = 640.0 if pixels else 1.0
    x0 = rng.uniform(0, span, shape)
    x1 = x0 + rng.normal(0, span / 30, shape)
    if kind == "duplicated":
        rows = rng.integers(0, max(n // 4, 1), n)
        x0, x1 = x0[:, rows], x1[:, rows]
    elif kind == "collinear":
        u = rng.uniform(0, span, shape[:2])
        x0, x1 = np.stack([u, 0.5 * u + 0.01 * span], -1), np.stack([u + 0.01 * span, 0.3 * u + 0.06 * span], -1)
    elif kind == "identical":
        x0, x1 = np.full(shape, 0.15 * span), np.full(shape, 0.19 * span)
    elif kind in ("huge", "tiny"):
        scale = 1e30 if kind == "huge" else 1e-30
        x0, x1 = x0 * scale, x1 * scale
    return x0, x1


def inject(arrays: list[np.ndarray], hits: list[tuple[int, int, float]]) -> None:
    """Overwrites entries of ``arrays`` (in place) with special values: ``(which array, flat position, value)``."""
    for which, position, value in hits:
        flat = arrays[which % len(arrays)].reshape(-1)
        if flat.size:
            flat[position % flat.size] = value


def special_hits(corrupt: bool, max_size: int = 3) -> st.SearchStrategy:
    values = SPECIAL_VALUES if corrupt else FINITE_SPECIAL_VALUES
    return st.lists(st.tuples(st.integers(0, 3), st.integers(0, 10**6), st.sampled_from(values)), max_size=max_size)


def to_tensor(array: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
    with np.errstate(invalid="ignore", over="ignore"):
        return torch.from_numpy(np.ascontiguousarray(array)).to(dtype)


# ----------------------------------------------------------------------------- FNFilter: inputs
@st.composite
def intrinsics(draw: Callable, num_pairs: int, batched: bool, dtype: torch.dtype, corrupt: bool) -> Any:
    """Pinhole intrinsics ``(3, 3)`` or ``(B, 3, 3)``, or a broken version of them."""
    count = num_pairs if batched else 1
    fx = draw(st.floats(50, 3000))
    K = np.tile(np.array([[fx, 0.0, draw(st.floats(0, 700))], [0.0, fx * draw(st.floats(0.5, 2)), 240.0], [0, 0, 1.0]]), (count, 1, 1))
    kind = pick(draw, "ok", ("skew", "huge_focal", "tiny_focal", "zero_focal", "negative_focal", "nan", "inf",
                             "last_row", "shape", "numpy", "batch_count", "dtype"), corrupt)
    if kind == "skew":
        K[:, 0, 1] = 3.0
    elif kind in ("huge_focal", "tiny_focal", "zero_focal", "negative_focal"):
        K[:, 0, 0] = {"huge_focal": 1e30, "tiny_focal": 1e-30, "zero_focal": 0.0, "negative_focal": -fx}[kind]
    elif kind in ("nan", "inf"):
        K[:, draw(st.integers(0, 2)), draw(st.integers(0, 2))] = math.nan if kind == "nan" else math.inf
    elif kind == "last_row":
        K[:, 2] = draw(st.sampled_from(([0.0, 0.0, 2.0], [0.1, 0.0, 1.0], [0.0, 0.0, 0.0])))
    elif kind == "shape":
        K = np.ones(draw(st.sampled_from(((3, 4), (2, 3), (4, 4), (3,), (9,), (1, 1, 3, 3), (count, 2, 3)))))
    elif kind == "numpy":
        return K if batched else K[0]
    elif kind == "batch_count":
        K = np.tile(K[:1], (count + draw(st.integers(1, 2)), 1, 1))
        batched = True
    if kind == "dtype":
        dtype = draw(st.sampled_from(OTHER_DTYPES))
    tensor = to_tensor(K, dtype)
    return tensor if batched or tensor.ndim != 3 else tensor[0]


@st.composite
def side_inputs(draw: Callable, shape: tuple[int, ...], corrupt: bool) -> dict[str, Any]:
    """``ratio`` and ``mutual`` for ``shape`` correspondences, some missing, misshapen or out of their range."""
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    values = {"ratio": rng.uniform(0, 1, shape), "mutual": (rng.random(shape) < 0.5).astype(np.float64)}
    side: dict[str, Any] = {}
    for name, value in values.items():
        kind = pick(draw, "ok", ("missing", "shape", "range", "nan", "list", "int"), corrupt)
        dtype = draw(st.sampled_from(FLOAT_DTYPES))
        if kind == "missing":
            continue
        if kind == "shape":
            value = value.reshape(-1)[:-1] if value.size else np.zeros((1,) + shape)
        elif kind == "range" and value.size:
            value = value * 300 + 2
        elif kind == "nan" and value.size:
            value.reshape(-1)[0] = draw(st.sampled_from((math.nan, math.inf)))
        tensor = to_tensor(value, torch.int64 if kind == "int" else dtype)
        side[name] = tensor.tolist() if kind == "list" else tensor
    return side


@st.composite
def filter_cases(draw: Callable, corrupt: bool) -> tuple[str, Any]:
    """The name of a filter and the input dict it is called with: batched, unbatched or flat (with ``batch_indexes``)."""
    net = draw(st.sampled_from(tuple(FILTERS)))
    layout = draw(st.sampled_from(("batched", "unbatched", "flat")))
    kind = draw(st.sampled_from(DRAWN_KINDS))
    seed = draw(st.integers(0, 2**16))
    dtype = pick(draw, draw(st.sampled_from(FLOAT_DTYPES)), OTHER_DTYPES, corrupt)
    batched_K = draw(st.booleans()) if layout != "unbatched" else False
    data: dict[str, Any] = {}
    if layout == "flat":
        num_pairs = draw(st.integers(1, 3))
        counts = draw(st.lists(match_count(30), min_size=num_pairs, max_size=num_pairs))
        indexes = np.repeat(np.arange(num_pairs), counts)
        if draw(st.booleans()):
            indexes = np.random.default_rng(seed).permutation(indexes)
        kp0, kp1 = points(kind, num_pairs, max(max(counts), 1), seed)
        slots = np.concatenate([np.arange(c) for c in counts]) if indexes.size else np.zeros(0, dtype=int)
        order = np.argsort(indexes, kind="stable")
        rows = np.empty_like(slots)
        rows[order] = slots
        kp0, kp1 = kp0[indexes, rows], kp1[indexes, rows]
        data["batch_indexes"] = flat_batch_indexes(draw, indexes, num_pairs, corrupt)
    else:
        num_pairs = draw(st.integers(0, 3)) if layout == "batched" else 1
        n = draw(match_count(40))
        kp0, kp1 = points(kind, num_pairs, n, seed)
        if layout == "unbatched":
            kp0, kp1 = kp0[0], kp1[0]
    kp0, kp1 = kp0.copy(), kp1.copy()
    inject([kp0, kp1], draw(special_hits(corrupt)))
    correspondences = kp0.shape[:-1]
    for name, values in (("keypoints0", kp0), ("keypoints1", kp1)):
        shape_kind = pick(draw, "ok", ("drop_coordinate", "three_coordinates", "extra_dim", "one_row_less", "numpy"), corrupt)
        if shape_kind == "drop_coordinate":
            values = values[..., 0]
        elif shape_kind == "three_coordinates":
            values = np.concatenate([values, values[..., :1]], -1)
        elif shape_kind == "extra_dim":
            values = values[None]
        elif shape_kind == "one_row_less":
            values = values[..., :-1, :] if values.shape[-2] else values
        own_dtype = pick(draw, dtype, FLOAT_DTYPES, corrupt)
        data[name] = values if shape_kind == "numpy" else to_tensor(values, own_dtype)
    for name in ("K0", "K1"):
        data[name] = draw(intrinsics(num_pairs, batched_K, draw(st.sampled_from(FLOAT_DTYPES)), corrupt))
    if net == "side" or draw(st.booleans()):
        data.update(draw(side_inputs(correspondences, corrupt)))
    if draw(st.booleans()):
        data["descriptors0"] = "not a tensor: a key the filter does not read"
    drop = pick(draw, None, ("keypoints0", "keypoints1", "K0", "K1"), corrupt)
    if drop:
        del data[drop]
    container = pick(draw, "dict", ("mapping_proxy", "list", "tuple"), corrupt)
    if container == "mapping_proxy":
        return net, MappingProxyType(data)
    if container in ("list", "tuple"):
        return net, list(data.values()) if container == "list" else tuple(data.items())
    return net, data


def flat_batch_indexes(draw: Callable, indexes: np.ndarray, num_pairs: int, corrupt: bool) -> Any:
    """The pair index of every match, in some integer dtype, or broken (negative, too large, float, misshapen)."""
    indexes = indexes.astype(np.int64)
    kind = pick(draw, "ok", ("negative", "out_of_range", "huge", "shape", "float", "bool", "list"), corrupt)
    if indexes.size and kind in ("negative", "out_of_range", "huge"):
        indexes[draw(st.integers(0, indexes.size - 1))] = {"negative": -1, "out_of_range": num_pairs, "huge": 2**40}[kind]
    tensor = to_tensor(indexes, draw(st.sampled_from(INDEX_DTYPES)))
    if kind == "shape":
        return tensor[:, None] if draw(st.booleans()) else torch.cat([tensor, tensor[:1]])
    if kind in ("float", "bool"):
        return tensor.to(torch.float32 if kind == "float" else torch.bool)
    return tensor.tolist() if kind == "list" else tensor


# ----------------------------------------------------------------------------- FNFilter: the oracle
def legal_keypoints(x: Any, flat: bool) -> bool:
    """``keypoints0`` / ``keypoints1``: a float tensor ``(M, 2)`` beside batch_indexes, else ``(N, 2)`` or ``(B, N, 2)``,
    finite, within MAX_KEYPOINT_COORDINATE."""
    if not is_tensor_of(x, floating=True) or x.shape[-1:] != (2,):
        return False
    within = not x.numel() or float(x.detach().abs().amax()) <= MAX_KEYPOINT_COORDINATE
    return (x.ndim == 2 if flat else x.ndim in (2, 3)) and all_finite(x) and within


def legal_intrinsics(K: Any) -> bool:
    """``K0`` / ``K1``: a float tensor ``(3, 3)`` or ``(B, 3, 3)``, finite, focal lengths > 0, no skew, last row 0 0
    1."""
    if not is_tensor_of(K, floating=True) or K.ndim not in (2, 3) or K.shape[-2:] != (3, 3) or not all_finite(K):
        return False
    K = K.double()
    last_row = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand_as(K[..., 2, :])
    no_skew = bool((K[..., 0, 1].abs() <= MAX_SKEW_PX).all() and (K[..., 1, 0].abs() <= MAX_SKEW_PX).all())
    return bool((K[..., 0, 0] > 0).all() and (K[..., 1, 1] > 0).all() and torch.isclose(K[..., 2, :], last_row).all()
                and no_skew)


def legal_side(x: Any, shape: torch.Size) -> bool:
    """A side input: a tensor with one finite value in [0, 1] per correspondence (any real dtype)."""
    if not isinstance(x, torch.Tensor) or x.shape != shape:
        return False
    values = x.double()
    return all_finite(values) and (values.numel() == 0 or bool((values >= 0).all() and (values <= 1).all()))


def legal_batch_indexes(x: Any, num_matches: int, num_pairs: Optional[int]) -> bool:
    """batch_indexes: an integer tensor ``(M,)`` in ``[0, B)``; with one camera for all pairs, no pair without match."""
    if not is_tensor_of(x, floating=False) or x.dtype == torch.bool or x.shape != (num_matches,):
        return False
    if not num_matches:
        return True
    values = x.long()
    if int(values.min()) < 0 or (num_pairs is not None and int(values.max()) >= num_pairs):
        return False
    return num_pairs is not None or torch.unique(values).numel() == int(values.max()) + 1


def filter_blame(fn: FNFilter, data: Any) -> set[str]:
    """The names of the inputs FNFilter must refuse; empty when it must return its documented result."""
    if not isinstance(data, Mapping):
        return {"dict"}
    missing = {key for key in ("keypoints0", "keypoints1", "K0", "K1") if key not in data}
    if missing:
        return missing
    flat = "batch_indexes" in data
    kp0, kp1, K0, K1 = (data[key] for key in ("keypoints0", "keypoints1", "K0", "K1"))
    blame = {name for name in fn.side_info if name not in data}
    blame |= {key for key in ("keypoints0", "keypoints1") if not legal_keypoints(data[key], flat)}
    if not blame & {"keypoints0", "keypoints1"} and kp0.shape != kp1.shape:
        blame |= {"keypoints0", "keypoints1"}
    blame |= {key for key in ("K0", "K1") if not legal_intrinsics(data[key])}
    if blame & {"keypoints0", "keypoints1"}:
        return blame
    blame |= {name for name in fn.side_info if name in data and not legal_side(data[name], kp0.shape[:-1])}
    if flat:
        if "K0" not in blame:
            if not legal_batch_indexes(data["batch_indexes"], kp0.shape[0], K0.shape[0] if K0.ndim == 3 else None):
                return blame | {"batch_indexes"}
            num_pairs = num_flat_pairs(data)
            if "K1" not in blame and K1.ndim == 3 and K1.shape[0] != num_pairs:
                blame.add("K1")
        return blame
    unbatched = kp0.ndim == 2
    for key, K in (("K0", K0), ("K1", K1)):
        if key not in blame and K.ndim == 3 and (unbatched or K.shape[0] != kp0.shape[0]):
            blame.add(key)
    return blame


def num_flat_pairs(data: Mapping[str, Any]) -> int:
    """The number of pairs of a flat input: the cameras' batch, else the largest index + 1 (1 without matches)."""
    K0, indexes = data["K0"], data["batch_indexes"]
    if K0.ndim == 3:
        return K0.shape[0]
    return int(indexes.long().max()) + 1 if indexes.numel() else 1


def assert_documented_filter_result(out: dict[str, torch.Tensor], data: Mapping[str, Any]) -> None:
    """FNFilter's documented output: keys, dtypes, shapes; valid pairs finite, invalid ones NaN with zero weights."""
    kp0 = data["keypoints0"]
    verdict = {"verified", "verification_score"} if out["robust"] != "none" else set()  # no robust step: no verdict
    essential = {"no_parallax"} if out["mode"] == "essential" else set()
    assert set(out) == {"logits", "weights", "inliers", "network_inliers", "E", "F", "R", "t", "valid", "mode",
                        "robust"} | verdict | essential
    if essential:  # no pose, so never valid
        assert out["no_parallax"].dtype == torch.bool and out["no_parallax"].shape == out["valid"].shape
        assert not bool((out["no_parallax"] & out["valid"]).any())
    if verdict:
        assert out["verified"].dtype == torch.bool and out["verified"].shape == out["valid"].shape
        assert not (out["verified"] & ~out["valid"]).any()  # an invalid fit is never verified
    assert out["mode"] == "essential"  # these inputs carry K0, K1
    for key in ("logits", "weights", "E", "F", "R", "t"):
        assert out[key].dtype == kp0.dtype, f"{key} is {out[key].dtype}, keypoints0 {kp0.dtype}"
    assert out["inliers"].dtype == out["network_inliers"].dtype == out["valid"].dtype == torch.bool
    if "batch_indexes" in data:
        pair_of = data["batch_indexes"].long()
        num_pairs, per_match, batch = num_flat_pairs(data), kp0.shape[:1], (num_flat_pairs(data),)
    elif kp0.ndim == 3:
        num_pairs, n = kp0.shape[:2]
        pair_of = torch.arange(num_pairs).repeat_interleave(n)
        per_match, batch = kp0.shape[:2], (num_pairs,)
    else:
        num_pairs, pair_of, per_match, batch = 1, torch.zeros(kp0.shape[0], dtype=torch.long), kp0.shape[:1], ()
    for key in ("logits", "weights", "inliers", "network_inliers"):
        assert out[key].shape == per_match, (key, out[key].shape, per_match)
    for key, tail in (("E", (3, 3)), ("F", (3, 3)), ("R", (3, 3)), ("t", (3, 1)), ("valid", ())):
        assert out[key].shape == batch + tail, (key, out[key].shape, batch + tail)
    valid = out["valid"].reshape(num_pairs)
    counts = torch.bincount(pair_of, minlength=num_pairs)
    assert not valid[counts < MIN_CORRESPONDENCES].any(), "a pair with fewer than 8 matches is valid"
    matrices = {key: out[key].reshape(num_pairs, 3, 1 if key == "t" else 3).double() for key in ("E", "F", "R", "t")}
    flat = out["no_parallax"].reshape(num_pairs) if essential else torch.zeros_like(valid)
    for key, value in matrices.items():
        kept = valid | flat if key == "R" else valid  # a pair without parallax keeps its rotation
        assert torch.isfinite(value[kept]).all(), f"valid pair with non-finite {key}"
        assert torch.isnan(value[~kept]).all(), f"invalid pair with a {key} that is not NaN"
    tol = TOLERANCE[kp0.dtype]
    for key in ("E", "F", "t"):
        norms = matrices[key][valid].flatten(1).norm(dim=1)
        assert torch.allclose(norms, torch.ones_like(norms), atol=tol), f"{key} of unit norm: {norms.tolist()}"
    R = matrices["R"][valid | flat]
    assert torch.allclose(R.mT @ R, torch.eye(3, dtype=R.dtype).expand_as(R), atol=tol), "R is not orthonormal"
    assert torch.allclose(torch.linalg.det(R), torch.ones(R.shape[0], dtype=R.dtype), atol=3 * tol), "det R != 1"
    logits, weights = out["logits"].reshape(-1).double(), out["weights"].reshape(-1).double()
    assert torch.isfinite(logits).all() and torch.isfinite(weights).all()
    assert bool(((weights >= 0) & (weights <= 1)).all()), "weights outside [0, 1]"
    in_valid_pair = (valid | flat)[pair_of]
    assert not weights[~in_valid_pair].any() and not out["inliers"].reshape(-1)[~in_valid_pair].any(), \
        "an invalid pair with non-zero weights or inliers"


def check_filter(net: str, data: Any) -> None:
    fn = FILTERS[net]
    blame = filter_blame(fn, data)
    note(f"blame: {sorted(blame)}")
    try:
        with torch.no_grad():
            out = fn(data)
    except InputError as err:
        assert blame, f"a legal input was refused: {err!r}"
        assert any(name in str(err) for name in blame), f"{err!r} names none of {sorted(blame)}"
        event("refused")
        return
    assert not blame, f"FNFilter accepted bad {sorted(blame)}"
    assert_documented_filter_result(out, data)
    event("some pair valid" if bool(out["valid"].any()) else "no pair valid")


@given(filter_cases(corrupt=False))
def test_fnfilter_returns_its_documented_result_for_legal_but_nasty_input(case):
    check_filter(*case)


@given(filter_cases(corrupt=True))
def test_fnfilter_gives_its_documented_result_or_an_input_error_naming_the_argument(case):
    check_filter(*case)


# ----------------------------------------------------------------------------- weighted_eight_point
WEIGHT_KINDS = ("random", "zeros", "ones", "sparse", "negative", "huge", "tiny")


@st.composite
def eight_point_cases(draw: Callable, corrupt: bool) -> dict[str, Any]:
    """Arguments of :func:`weighted_eight_point`: normalized points, weights, mask; some broken."""
    num_pairs = draw(st.integers(0, 3))
    n = draw(match_count(24) if corrupt else st.integers(MIN_CORRESPONDENCES, 24))
    seed = draw(st.integers(0, 2**16))
    rng = np.random.default_rng(seed)
    x0, x1 = points(draw(st.sampled_from(DRAWN_KINDS)), num_pairs, n, seed, pixels=False)
    x0, x1 = x0.copy(), x1.copy()
    weight_kind = draw(st.sampled_from(WEIGHT_KINDS))
    w = rng.random((num_pairs, n))
    w = {"random": w, "zeros": 0 * w, "ones": 0 * w + 1, "sparse": w * (w > 0.7), "negative": w - 0.5,
         "huge": w * 1e30, "tiny": w * 1e-30}[weight_kind]
    inject([x0, x1, w], draw(special_hits(corrupt)))
    dtype = pick(draw, draw(st.sampled_from(FLOAT_DTYPES)), OTHER_DTYPES, corrupt)
    args: dict[str, Any] = {
        "x0": to_tensor(x0, dtype),
        "x1": to_tensor(x1, draw(st.sampled_from(FLOAT_DTYPES))),
        "weights": to_tensor(w, draw(st.sampled_from(FLOAT_DTYPES + (torch.int64, torch.bool)))),
    }
    mask_kind = draw(st.sampled_from(("none", "random", "all", "nothing")))
    if mask_kind != "none":
        mask = {"random": rng.random((num_pairs, n)) < 0.8, "all": np.ones((num_pairs, n), bool),
                "nothing": np.zeros((num_pairs, n), bool)}[mask_kind]
        args["mask"] = torch.from_numpy(mask)
    broken = pick(draw, None, ("x0", "x1", "weights", "mask"), corrupt)
    if broken:
        value = args.get(broken, torch.ones(num_pairs, n, dtype=torch.bool))
        how = draw(st.sampled_from(("shape", "numpy", "dtype")))
        if how == "shape":
            value = draw(st.sampled_from((value[..., :1], value[:, :-1], value[None], value.reshape(-1))))
        elif how == "numpy":
            value = value.numpy() if value.dtype != torch.bfloat16 else value.float().numpy()
        else:
            value = value.to(torch.int32) if broken == "mask" else value.to(torch.complex64) if broken == "weights" else value.to(torch.int64)
        args[broken] = value
    return args


def eight_point_blame(args: dict[str, Any]) -> set[str]:
    """The arguments weighted_eight_point must refuse: x0, x1 float ``(B, N, 2)`` with N >= 8, of the same shape;
    weights a real tensor ``(B, N)``; mask None or a bool tensor ``(B, N)``."""
    x0, x1, weights, mask = args["x0"], args["x1"], args["weights"], args.get("mask")
    blame = {key for key, x in (("x0", x0), ("x1", x1)) if not is_tensor_of(x, floating=True) or x.ndim != 3
             or x.shape[-1] != 2 or x.shape[1] < MIN_CORRESPONDENCES}
    if blame:
        return blame
    if x1.shape != x0.shape:
        return {"x0", "x1"}
    if not isinstance(weights, torch.Tensor) or weights.is_complex() or weights.shape != x0.shape[:2]:
        blame.add("weights")
    if mask is not None and (not isinstance(mask, torch.Tensor) or mask.dtype != torch.bool or mask.shape != x0.shape[:2]):
        blame.add("mask")
    return blame


def assert_documented_eight_point_result(E: torch.Tensor, args: dict[str, Any]) -> None:
    """``(B, 3, 3)`` in x0's dtype; a pair with finite (unmasked) inputs gets a finite unit-norm E, others NaN."""
    x0, x1, weights = args["x0"], args["x1"], args["weights"]
    mask = args.get("mask")
    num_pairs, n = x0.shape[:2]
    assert E.shape == (num_pairs, 3, 3) and E.dtype == x0.dtype, (E.shape, E.dtype)
    used = torch.ones(num_pairs, n, dtype=torch.bool) if mask is None else mask
    finite = torch.isfinite(x0.double()).all(-1) & torch.isfinite(x1.double()).all(-1) & torch.isfinite(weights.double())
    sound = (finite | ~used).all(dim=1)
    E = E.double()
    assert torch.isfinite(E[sound]).all(), "finite input, non-finite E"
    assert torch.isnan(E[~sound]).all(), "non-finite input, an E that is not NaN"
    norms = E[sound].flatten(1).norm(dim=1)
    assert torch.allclose(norms, torch.ones_like(norms), atol=TOLERANCE[x0.dtype]), norms.tolist()


def check_eight_point(args: dict[str, Any]) -> None:
    blame = eight_point_blame(args)
    note(f"blame: {sorted(blame)}")
    try:
        E = weighted_eight_point(**args)
    except InputError as err:
        assert blame, f"a legal input was refused: {err!r}"
        assert any(name in str(err) for name in blame), f"{err!r} names none of {sorted(blame)}"
        event("refused")
        return
    assert not blame, f"weighted_eight_point accepted bad {sorted(blame)}"
    assert_documented_eight_point_result(E, args)
    event("some pair NaN" if bool(torch.isnan(E).any()) else "all pairs finite")


@given(eight_point_cases(corrupt=False))
def test_weighted_eight_point_is_finite_and_unit_norm_for_finite_input(args):
    check_eight_point(args)


@given(eight_point_cases(corrupt=True))
def test_weighted_eight_point_gives_its_documented_result_or_an_input_error_naming_the_argument(args):
    check_eight_point(args)


# ----------------------------------------------------------------------------- OANetPairs
SIZES = (5, 12, 9)


def pristine_pairs() -> list[dict[str, np.ndarray]]:
    rng = np.random.default_rng(7)
    return [{"xs": rng.normal(size=(n, 4)), "ys": rng.uniform(0, 2e-4, (n, 1)), "ratios": rng.uniform(0, 1, n),
             "mutuals": (rng.random(n) < 0.5) * 1.0, "Rs": np.linalg.qr(rng.normal(size=(3, 3)))[0],
             "ts": rng.normal(size=(3, 1)), "cx1s": [320.0], "cy1s": [240.0], "cx2s": [300.0], "cy2s": [200.0],
             "f1s": [500.0, 510.0], "f2s": [600.0]} for n in SIZES]


@pytest.fixture(scope="module")
def pristine_file(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("oanet") / "pristine.hdf5"
    write_oanet_hdf5(path, pristine_pairs())
    return str(path)


#: Shapes that break each key's layout (docs/data.md): never readable, whatever the values.
BAD_SHAPES = {
    "xs": lambda n: [(n, 5), (n,), (2, n, 4), (0, 4), (1, n, 4, 1)],
    "ys": lambda n: [(n + 1, 1), (n, 2), (), (1, n, 1)],
    "ratios": lambda n: [(n + 1,), (n, 2), ()],
    "mutuals": lambda n: [(n + 1,), (n, 2), ()],
    "Rs": lambda n: [(3, 4), (9,), (), (1, 3, 3)],
    "ts": lambda n: [(4, 1), (3, 3), (1, 3, 1), ()],
    "f1s": lambda n: [(3,), (1, 3), (0,)],
    "f2s": lambda n: [(3,), (1, 3), (0,)],
    **{key: (lambda n: [(2,), (0,), (1, 2)]) for key in ("cx1s", "cy1s", "cx2s", "cy2s")},
}
#: Replacements of one dataset that leave the pair readable.
LEGAL_VARIANTS = ("float64", "float16", "int32", "squeezed")
#: Replacements of one dataset that make the pair unusable.
BAD_VARIANTS = ("shape", "nan", "inf", "overflow", "string", "vlen_string", "complex", "compound", "empty", "group",
                "renamed")
#: Changes to a whole group: the file is not in OANet's layout.
GROUP_CHANGES = ("delete_group", "group_as_dataset", "extra_dataset", "delete_dataset")


@st.composite
def file_corruptions(draw: Callable) -> dict[str, Any]:
    """What to do to the pristine file: replace datasets, change groups, then maybe truncate or flip bytes."""
    dataset_changes = {(key, index): (variant, choice) for key, index, variant, choice in draw(st.lists(st.tuples(
        st.sampled_from(OANET_KEYS), st.integers(0, len(SIZES) - 1), st.sampled_from(LEGAL_VARIANTS + BAD_VARIANTS),
        st.integers(0, 10)), min_size=1, max_size=3))}
    group_change = draw(st.sampled_from((None,) * 8 + GROUP_CHANGES))
    group_changes = {draw(st.sampled_from(OANET_KEYS)): group_change} if group_change else {}
    byte_change = draw(st.sampled_from((None,) * 6 + ("truncate", "flip")))
    return {
        "datasets": dataset_changes,
        "groups": group_changes,
        "bytes": byte_change,
        "byte_positions": draw(st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.integers(0, 255)), min_size=1, max_size=5)),
        "side_info": draw(st.sampled_from((("ratios", "mutuals"), (), ("ratios",), ("mutuals",), ("mutuals", "ratios"))
                                          * 2 + (("confidence",),))),
        "on_error": draw(st.sampled_from(("raise", "skip"))),
        "max_pairs": draw(st.sampled_from((None, None, 0, 1, 2, 5))),
    }


def replacement(key: str, variant: str, choice: int, original: np.ndarray, n: int) -> Any:
    """The new content of one dataset: an array, ``"group"``, ``"empty"`` or ``"renamed"``."""
    if variant in ("group", "empty", "renamed"):
        return variant
    if variant == "float64":
        return original.astype(np.float64)
    if variant == "float16":
        return original.astype(np.float16)
    if variant == "int32":
        return np.round(original).astype(np.int32)
    if variant == "squeezed":
        return original.reshape(original.shape[-2:]) if key in ("xs", "Rs") else original.reshape(-1)
    if variant == "shape":
        shapes = BAD_SHAPES[key](n)
        return np.full(shapes[choice % len(shapes)], 0.5, dtype=np.float32)
    if variant in ("nan", "inf", "overflow"):
        array = original.astype(np.float64)
        array.reshape(-1)[choice % array.size] = {"nan": math.nan, "inf": -math.inf, "overflow": 1e300}[variant]
        return array
    if variant == "string":
        return np.array([b"0.5"] * max(original.size, 1))
    if variant == "vlen_string":
        return np.array(["0.5"] * max(original.size, 1), dtype=h5py.string_dtype())
    if variant == "complex":
        return original.astype(np.complex64)
    if variant == "compound":
        return np.zeros(original.shape, dtype=[("a", "f4"), ("b", "f4")])
    raise AssertionError(variant)


def corrupt_file(path: str, changes: dict[str, Any]) -> None:
    with h5py.File(path, "r+") as file:
        for (key, index), (variant, choice) in changes["datasets"].items():
            group = file[key]
            original = group[str(index)][()]
            new = replacement(key, variant, choice, original, SIZES[index])
            del group[str(index)]
            if isinstance(new, np.ndarray):
                group.create_dataset(str(index), data=new)
            elif new == "group":
                group.create_group(str(index))
            elif new == "empty":
                group.create_dataset(str(index), data=h5py.Empty("f4"))
            else:
                group.create_dataset(f"renamed-{index}", data=original)
        for key, change in changes["groups"].items():
            if change in ("delete_group", "group_as_dataset"):
                del file[key]
                if change == "group_as_dataset":
                    file.create_dataset(key, data=np.zeros(3))
            elif change == "extra_dataset":
                file[key].create_dataset(str(len(SIZES)), data=np.zeros(3))
            else:
                del file[key][next(iter(file[key]))]
    if changes["bytes"]:
        data = bytearray(open(path, "rb").read())
        if changes["bytes"] == "truncate":
            data = data[: int(changes["byte_positions"][0][0] * len(data))]
        else:
            for position, value in changes["byte_positions"]:
                data[int(position * len(data))] = value
        with open(path, "wb") as file:
            file.write(bytes(data))


def corrupted_keys_by_pair(changes: dict[str, Any], keys: tuple[str, ...]) -> dict[int, set[str]]:
    """For each pair a bad replacement broke, the keys its error may name."""
    blame: dict[int, set[str]] = {}
    for (key, index), (variant, _) in changes["datasets"].items():
        # Integers are refused except for the flags (an integer xs / Rs would be a silent cast).
        if key in keys and (variant in BAD_VARIANTS or (variant == "int32" and key not in FLAG_KEYS)):
            # A wrong N in xs shows as a mismatch in the keys read after it.
            named = {key} | ({"ys"} | set(keys[len(GEOMETRY_KEYS):]) if key == "xs" else set())
            blame.setdefault(index, set()).update(named)
    return blame


def assert_documented_item(item: dict[str, Any], index: int, num_side: int) -> None:
    """An item as :meth:`OANetPairs.__getitem__` documents it: shapes, dtypes, finite values, labels from ys."""
    assert set(item) == {"xs", "ys", "labels", "side", "R", "t", "K0", "K1", "index"}
    n = item["xs"].shape[0]
    shapes = {"xs": (n, 4), "ys": (n,), "labels": (n,), "side": (n, num_side), "R": (3, 3), "t": (3, 1), "K0": (3, 3), "K1": (3, 3)}
    for key, shape in shapes.items():
        assert item[key].shape == shape, (key, item[key].shape, shape)
        assert item[key].dtype == (torch.bool if key == "labels" else torch.float32), (key, item[key].dtype)
        assert bool(torch.isfinite(item[key].double()).all()), key
    assert n >= 1 and item["index"] == index
    assert torch.equal(item["labels"], item["ys"] < 1e-4)


def read_corrupted_file(path: str, pristine: str, changes: dict[str, Any]) -> str:
    """Builds the reader and reads every pair, asserting the property (runs in a child process); says what
    happened, for the statistics."""
    torch.set_num_threads(1)
    side_info, on_error = changes["side_info"], changes["on_error"]
    keys = GEOMETRY_KEYS + side_info
    anything = changes["bytes"] is not None  # flipped or cut bytes may break any key or silently change values
    broken_groups = {key for key in changes["groups"] if key in keys}
    try:
        pairs = OANetPairs(path, side_info=side_info, on_error=on_error, max_pairs=changes["max_pairs"])
    except UnreadableFileError as err:
        assert anything, f"an intact file was unreadable: {err}"
        assert path in str(err)
        return "file unreadable"
    except OANetFormatError as err:
        assert not isinstance(err, CorruptPairError)
        if side_info == ("confidence",):
            assert "side_info" in str(err)
            return "side_info refused"
        assert anything or broken_groups, f"a file in OANet's layout was refused: {err}"
        named = keys if anything else broken_groups
        assert any(f"'{key}'" in str(err) for key in named), f"{err} names none of {sorted(named)}"
        return "layout refused"
    assert side_info != ("confidence",) and (anything or not broken_groups), "a broken layout was accepted"
    reference = OANetPairs(pristine, side_info=side_info)
    corrupt = corrupted_keys_by_pair(changes, keys)
    touched = {index for (key, index) in changes["datasets"] if key in keys}
    refused = 0
    for index in range(len(pairs)):
        try:
            item = pairs[index]
        except CorruptPairError as err:
            assert on_error == "raise", "on_error='skip' raised"
            assert err.index == index and f"'{err.key}'" in str(err) and path in str(err)
            assert anything or err.key in corrupt.get(index, ()), f"{err} (expected keys {corrupt.get(index)})"
            refused += 1
            continue
        if item is None:
            assert on_error == "skip" and (anything or index in corrupt), f"pair {index} skipped"
            refused += 1
            continue
        assert anything or index not in corrupt, f"pair {index} with a bad {sorted(corrupt[index])} was read"
        assert_documented_item(item, index, len(side_info))
        if not anything and index not in touched:
            expected = reference[index]
            assert all(torch.equal(item[key], expected[key]) for key in item if key != "index"), f"pair {index} changed"
    pairs.close()
    reference.close()
    return "some pair refused" if refused else "every pair read"


def run_in_child(function: Callable[[], str], timeout: float = 120.0) -> str:
    """Runs ``function`` in a forked process and returns its answer, so that a hang or a crash inside HDF5 fails
    the test instead of killing or blocking the run; an assertion or error in the child fails here with its
    traceback."""
    receive, send = multiprocessing.Pipe(duplex=False)

    def child() -> None:
        try:
            send.send(("ok", function()))
        except BaseException:  # noqa: BLE001 - every failure goes back to the parent
            send.send(("failed", traceback.format_exc()))

    process = multiprocessing.get_context("fork").Process(target=child)
    process.start()
    if not receive.poll(timeout):
        process.kill()
        process.join()
        raise AssertionError(f"the reader hung (no answer in {timeout:.0f} s) or crashed (exit code {process.exitcode})")
    status, answer = receive.recv()
    process.join()
    assert status == "ok", answer
    return answer


@given(changes=file_corruptions())
def test_oanet_reader_gives_documented_items_or_its_own_errors_naming_the_key(pristine_file, changes, tmp_path_factory):
    path = str(tmp_path_factory.getbasetemp() / f"corrupt-{os.getpid()}.hdf5")
    with open(pristine_file, "rb") as source, open(path, "wb") as target:
        target.write(source.read())
    corrupt_file(path, changes)
    event(run_in_child(lambda: read_corrupted_file(path, pristine_file, changes)))


# ----------------------------------------------------------------------------- regressions: what the properties found
def test_a_nan_or_infinite_point_or_weight_makes_only_its_pair_nan_instead_of_failing_the_batch():
    g = make_two_view(batch=3, n=20, dtype=torch.float32)
    x0, weights = g["x0"].clone(), torch.ones(3, 20)
    x0[0, 3, 0] = float("nan")
    weights[1, 5] = float("inf")  # both made linalg.eigh fail for the whole batch
    E = weighted_eight_point(x0, g["x1"], weights)
    assert torch.isnan(E[:2]).all() and torch.isfinite(E[2]).all()
    assert torch.allclose(E[2], weighted_eight_point(g["x0"][2:], g["x1"][2:], weights[2:])[0])
    mask = torch.ones(3, 20, dtype=torch.bool)
    mask[0, 3] = mask[1, 5] = False  # masked out, the same values are ignored
    assert torch.isfinite(weighted_eight_point(x0, g["x1"], weights, mask)).all()


def test_the_gradient_stays_finite_beside_a_nan_pair():
    g = make_two_view(batch=2, n=20)
    x0 = g["x0"].clone()
    x0[0, 0, 0] = float("nan")
    weights = torch.rand(2, 20, dtype=torch.float64, requires_grad=True)
    weighted_eight_point(x0, g["x1"], weights)[1].sum().backward()
    assert torch.isfinite(weights.grad).all() and not weights.grad[0].any()


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(x0=torch.rand(2, 5, 2), x1=torch.rand(2, 5, 2), weights=torch.rand(2, 5)), r"x0 must have shape \(B, N, 2\) with N >= 8"),
        (dict(x0=torch.rand(2, 0, 2), x1=torch.rand(2, 0, 2), weights=torch.rand(2, 0)), "x0 must have shape"),
        (dict(x0=torch.rand(16, 2)), r"x0 must have shape \(B, N, 2\)"),
        (dict(x1=torch.rand(2, 17, 2)), r"x0 \(2, 16, 2\) and x1 \(2, 17, 2\) must have the same shape"),
        (dict(x0=torch.ones(2, 16, 2, dtype=torch.int64)), "x0 must be a floating-point tensor"),
        (dict(x1=np.ones((2, 16, 2))), "x1 must be a torch.Tensor"),
        (dict(weights=torch.rand(2, 3)), r"weights must have shape \(B, N\) = \(2, 16\)"),
        (dict(weights=torch.rand(2, 16).to(torch.complex64)), "weights must be real"),
        (dict(mask=torch.ones(2, 16, dtype=torch.int32)), "mask must be a bool tensor"),
        (dict(mask=torch.ones(2, 3, dtype=torch.bool)), r"mask must have shape \(B, N\)"),
    ],
)
def test_bad_arguments_of_the_eight_point_raise_an_input_error_naming_them(change, message):
    x0 = torch.rand(2, 16, 2)
    args = {"x0": x0, "x1": x0 + 0.1, "weights": torch.rand(2, 16), **change}
    with pytest.raises(InputError, match=message):
        weighted_eight_point(**args)


def test_pose_from_a_nan_essential_matrix_is_nan_and_the_other_pairs_keep_theirs():
    g = make_two_view(batch=2, n=30)
    E = essential_from_pose(g["R"], g["t"])
    R, t, count = pose_from_essential(torch.cat([torch.full_like(E[:1], float("nan")), E[1:]]), g["x0"], g["x1"])
    assert torch.isnan(R[0]).all() and torch.isnan(t[0]).all() and count[0] == 0
    assert torch.allclose(R[1], g["R"][1], atol=1e-6) and count[1] == 30


def test_keypoints_that_normalize_to_inf_give_an_invalid_pair_not_a_linalg_error():
    K = torch.tensor([[1e-38, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
    kp = torch.rand(20, 2) * 1e6  # 1e6 / 1e-38 overflows float32
    out = PLAIN({"keypoints0": kp, "keypoints1": kp, "K0": K, "K1": K})
    assert not bool(out["valid"]) and torch.isnan(out["E"]).all() and not out["weights"].any()


@pytest.mark.parametrize("index", [2**32 - 1, 2**40])
def test_a_huge_batch_index_with_one_camera_is_an_input_error_not_a_huge_allocation(index):
    kp = torch.rand(9, 2) * 400
    indexes = torch.tensor([0] * 8 + [index], dtype=torch.uint32 if index < 2**32 else torch.int64)
    K = torch.tensor([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
    with pytest.raises(InputError, match=rf"batch_indexes run up to {index} but pair\(s\) \[1, 2, 3, 4, 5, 6, 7, 8, 9, 10\]"):
        PLAIN({"keypoints0": kp, "keypoints1": kp, "batch_indexes": indexes, "K0": K, "K1": K})


def one_dataset_replaced(tmp_path, key: str, variant: str) -> str:
    path = str(tmp_path / f"{key}-{variant}.hdf5")
    write_oanet_hdf5(path, pristine_pairs())
    corrupt_file(path, {"datasets": {(key, 1): (variant, 0)}, "groups": {}, "bytes": None})
    return path


@pytest.mark.parametrize("variant", ["group", "compound", "empty", "complex", "string"])
def test_a_dataset_that_holds_no_real_numbers_is_a_corrupt_pair_naming_the_key(tmp_path, variant):
    # group, compound and empty raised TypeError; complex lost its imaginary part and strings were parsed, silently.
    path = one_dataset_replaced(tmp_path, "ys", variant)
    pairs = OANetPairs(path)
    assert pairs[0] is not None and pairs[2] is not None
    with pytest.raises(CorruptPairError, match=r"pair 1, key 'ys': (expected a dataset of real numbers|cannot read|stored as)"):
        pairs[1]
    assert OANetPairs(path, on_error="skip")[1] is None


def test_a_damaged_group_index_is_an_unreadable_file_naming_the_key_not_a_runtime_error(tmp_path):
    path = tmp_path / "damaged.hdf5"
    write_oanet_hdf5(path, pristine_pairs())
    data = path.read_bytes()
    assert b"TREE" in data  # the signature of HDF5's group B-trees
    path.write_bytes(data.replace(b"TREE", b"XXXX"))
    with pytest.raises(UnreadableFileError, match=r"damaged.hdf5: key 'xs': HDF5 cannot read the group"):
        OANetPairs(path)


# --- The command-line readers: par files, COLMAP text models, pair lists -------------------------------------------
# Each draws a valid file, damages it (a field replaced by a nasty token, lines dropped or repeated, bytes inserted,
# the file cut) and reads it: the result must be the documented one (cameras with finite pinhole K of positive
# focal lengths, R a rotation, finite t, names inside the image folder; pairs of two different names inside it), or
# the reader's own error (an InputError) whose message names the file. Any other exception is a bug.

NASTY_TOKENS = ("nan", "inf", "-inf", "-1", "0", "1e309", "-1e-320", "x", "", "1" * 40, "0x10", "１", "../a.png",
                "/etc/passwd", "C:\\a.png", "a b", "#", "\\x00")
_PAR_CAMERA = "500 0 320 0 500 240 0 0 1 1 0 0 0 1 0 0 0 1 {t} 0 0"
_COLMAP_CAMERAS = "# Camera list\n1 PINHOLE 640 480 500 500 320 240\n2 SIMPLE_RADIAL 640 480 450 320 240 0.01\n"
_COLMAP_IMAGES = ("# Image list\n1 1 0 0 0 0.1 0 0 1 a.png\n10 20 -1 30 40 7\n"
                  "2 0.9950042 0 0.0998334 0 -0.2 0 0.05 2 sub/b.png\n\n")


@st.composite
def damaged_text(draw: Callable, text: str) -> bytes:
    """``text`` with up to four damages, as bytes."""
    lines = text.splitlines()
    for _ in range(draw(st.integers(0, 4))):
        kind = draw(st.sampled_from(["token", "token", "drop", "repeat", "bytes", "cut"]))
        if not lines:
            break
        at = draw(st.integers(0, len(lines) - 1))
        if kind == "token":
            fields = lines[at].split(" ")
            fields[draw(st.integers(0, len(fields) - 1))] = draw(st.sampled_from(NASTY_TOKENS) | st.text(max_size=6))
            lines[at] = " ".join(fields)
        elif kind == "drop":
            del lines[at]
        elif kind == "repeat":
            lines.insert(at, lines[at])
        elif kind == "cut":
            lines = lines[:at] + [lines[at][: draw(st.integers(0, len(lines[at])))]]
    data = "\n".join(lines).encode("utf-8", "surrogatepass") + b"\n"
    if draw(st.booleans()) and draw(st.booleans()):
        at = draw(st.integers(0, len(data)))
        data = data[:at] + draw(st.binary(min_size=1, max_size=8)) + data[at:]
    return data


def assert_documented_cameras(cameras: Mapping[str, Any]) -> None:
    from kornia_fn.checks import check_intrinsics, check_rotation
    from kornia_fn.io import check_image_name

    for name, camera in cameras.items():
        check_image_name(name, "the reader's result")
        check_intrinsics(camera.K, f"K of {name}")
        check_rotation(camera.R, f"R of {name}")
        assert camera.t.shape == (3,) and bool(torch.isfinite(camera.t).all()), (name, camera.t)


def assert_own_error_naming(error: BaseException, path: Any) -> None:
    if not isinstance(error, InputError):
        raise AssertionError(f"not the project's error: {type(error).__name__}: {error}") from error
    assert str(path) in str(error), f"the message does not name {path}: {error}"
    event(f"refused: {type(error).__name__}")


@given(data=damaged_text(
    "3\n" + "\n".join(f"{name} " + _PAR_CAMERA.format(t=t) for name, t in (("a.png", 0.1), ("b.png", -1), ("c.png", 2)))))
def test_par_reader_gives_documented_cameras_or_its_error_naming_the_file(data, tmp_path_factory):
    from kornia_fn.io import read_middlebury_par

    path = tmp_path_factory.mktemp("par") / "x_par.txt"
    path.write_bytes(data)
    note(repr(data))
    try:
        cameras = read_middlebury_par(path)
    except Exception as error:  # noqa: BLE001 -- the property is about which errors
        assert_own_error_naming(error, path)
        return
    assert_documented_cameras(cameras)
    event(f"read: {len(cameras)} cameras")


@given(cameras=damaged_text(_COLMAP_CAMERAS), images=damaged_text(_COLMAP_IMAGES))
def test_colmap_text_reader_gives_documented_cameras_or_its_error_naming_the_file(cameras, images, tmp_path_factory):
    import warnings

    from kornia_fn.io import read_colmap_model

    folder = tmp_path_factory.mktemp("colmap")
    (folder / "cameras.txt").write_bytes(cameras)
    (folder / "images.txt").write_bytes(images)
    note(repr((cameras, images)))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a distortion parameter dropped is a documented warning
            poses = read_colmap_model(folder)
    except Exception as error:  # noqa: BLE001
        assert_own_error_naming(error, folder)
        return
    assert_documented_cameras(poses)
    event(f"read: {len(poses)} images")


@given(data=damaged_text("# pairs\na.png b.png\nb.png sub/c.png\n\na.png sub/c.png\n"))
def test_pair_list_reader_gives_documented_pairs_or_its_error_naming_the_file(data, tmp_path_factory):
    from kornia_fn.collection import read_pairs
    from kornia_fn.io import check_image_name

    path = tmp_path_factory.mktemp("pairs") / "pairs.txt"
    path.write_bytes(data)
    note(repr(data))
    try:
        pairs = read_pairs(path)
    except Exception as error:  # noqa: BLE001
        assert_own_error_naming(error, path)
        return
    for name0, name1 in pairs:
        assert name0 != name1 and check_image_name(name0, path) and check_image_name(name1, path)
    assert len({frozenset(pair) for pair in pairs}) == len(pairs)
    event(f"read: {len(pairs)} pairs")
