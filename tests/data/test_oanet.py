"""OANet HDF5 reader (kornia_fn/data/oanet.py) and collate (kornia_fn/data/collate.py); the Lightning data modules
over them are tested in tests/training/test_datamodules.py.

The files here are written with h5py directly, key by key, following OANet's published layout, so that the reader
is checked against the format itself and not against the project's own writer.
"""

from __future__ import annotations

import functools
import os
import pickle
import re
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from conftest import SIZES, known_pairs, write_raw
from torch.utils.data import DataLoader

from kornia_fn.data.collate import collate_pairs
from kornia_fn.data.oanet import CorruptPairError, OANetFormatError, OANetPairs, UnreadableFileError

@pytest.fixture
def raw_file(tmp_path: Path) -> tuple[Path, list[dict[str, np.ndarray]]]:
    pairs = known_pairs()
    return write_raw(tmp_path / "yfcc-mini.hdf5", pairs), pairs


def intrinsics(f: np.ndarray, cx: np.ndarray, cy: np.ndarray) -> np.ndarray:
    fx, fy = f.reshape(-1)
    return np.array([[fx, 0, cx[0]], [0, fy, cy[0]], [0, 0, 1]], np.float32)


def test_round_trip_every_field(raw_file):
    path, pairs = raw_file
    dataset = OANetPairs(path)
    assert len(dataset) == len(pairs)
    for i, pair in enumerate(pairs):
        item = dataset[i]
        n = SIZES[i]
        assert item["index"] == i
        np.testing.assert_array_equal(item["xs"].numpy(), pair["xs"][0])
        np.testing.assert_array_equal(item["ys"].numpy(), pair["ys"][:, 0])
        np.testing.assert_array_equal(item["labels"].numpy(), pair["ys"][:, 0] < 1e-4)
        assert item["labels"].dtype == torch.bool and item["labels"].shape == (n,)
        np.testing.assert_array_equal(item["side"].numpy(), np.stack([pair["ratios"], pair["mutuals"]], axis=1))
        np.testing.assert_array_equal(item["R"].numpy(), pair["Rs"])
        np.testing.assert_array_equal(item["t"].numpy(), pair["ts"])
        np.testing.assert_array_equal(item["K0"].numpy(), intrinsics(pair["f1s"], pair["cx1s"], pair["cy1s"]))
        np.testing.assert_array_equal(item["K1"].numpy(), intrinsics(pair["f2s"], pair["cx2s"], pair["cy2s"]))
        for key in ("xs", "ys", "side", "R", "t", "K0", "K1"):
            assert item[key].dtype == torch.float32, key
    assert dataset[-1]["index"] == len(pairs) - 1
    with pytest.raises(IndexError):
        dataset[len(pairs)]


def test_labels_follow_threshold(raw_file):
    path, pairs = raw_file
    item = OANetPairs(path, label_threshold=1e-3)[0]
    np.testing.assert_array_equal(item["labels"].numpy(), pairs[0]["ys"][:, 0] < 1e-3)


def test_tolerant_shapes(tmp_path):
    pairs = known_pairs()
    pairs[0]["ratios"] = pairs[0]["ratios"].reshape(-1, 1)
    pairs[0]["mutuals"] = pairs[0]["mutuals"].reshape(-1, 1)
    pairs[0]["f1s"] = np.array([800.0], np.float32)  # one focal: fx = fy
    pairs[1]["f2s"] = np.array([700.0, 710.0], np.float32)
    dataset = OANetPairs(write_raw(tmp_path / "tolerant.hdf5", pairs))
    first, second = dataset[0], dataset[1]
    assert first["side"].shape == (SIZES[0], 2)
    np.testing.assert_array_equal(first["side"][:, 0].numpy(), pairs[0]["ratios"][:, 0])
    assert first["K0"][0, 0] == 800.0 and first["K0"][1, 1] == 800.0
    assert second["K1"][0, 0] == 700.0 and second["K1"][1, 1] == 710.0


def test_side_info_subset_and_none(tmp_path):
    pairs = known_pairs()
    path = write_raw(tmp_path / "no-side.hdf5", pairs, skip_keys=("ratios", "mutuals"))
    item = OANetPairs(path, side_info=())[1]
    assert item["side"].shape == (SIZES[1], 0)
    with pytest.raises(OANetFormatError, match=r"no-side\.hdf5.*missing key 'ratios'"):
        OANetPairs(path)
    full = write_raw(tmp_path / "full.hdf5", pairs)
    mutual_only = OANetPairs(full, side_info=("mutuals",))[0]
    np.testing.assert_array_equal(mutual_only["side"][:, 0].numpy(), pairs[0]["mutuals"])


def test_missing_key_names_file_and_key(tmp_path):
    path = write_raw(tmp_path / "broken-layout.hdf5", known_pairs(), skip_keys=("ys",))
    with pytest.raises(OANetFormatError, match=r"broken-layout\.hdf5: missing key 'ys'"):
        OANetPairs(path)


def test_pair_counts_must_agree(tmp_path):
    path = write_raw(tmp_path / "counts.hdf5", known_pairs())
    with h5py.File(path, "a") as file:
        del file["Rs"]["2"]
    with pytest.raises(OANetFormatError, match=r"counts\.hdf5: key 'Rs' holds 2 pairs but key 'xs' holds 3"):
        OANetPairs(path)


def test_wrong_shape_names_file_pair_and_key(tmp_path):
    pairs = known_pairs()
    pairs[1]["ys"] = pairs[1]["ys"][:-1]
    dataset = OANetPairs(write_raw(tmp_path / "yfcc-train.hdf5", pairs))
    dataset[0]
    expected = re.escape("yfcc-train.hdf5: pair 1, key 'ys': expected shape (N, 1) with N=7 from 'xs', got (6, 1)")
    with pytest.raises(CorruptPairError, match=expected):
        dataset[1]


def test_nan_is_reported(tmp_path):
    pairs = known_pairs()
    pairs[2]["xs"][0, 1, 2] = np.nan
    dataset = OANetPairs(write_raw(tmp_path / "nan.hdf5", pairs))
    with pytest.raises(CorruptPairError, match=r"nan\.hdf5: pair 2, key 'xs': 1 non-finite value"):
        dataset[2]


@pytest.mark.parametrize("view", [0, 1])
def test_pixel_coordinates_in_xs_are_refused_and_normalized_ones_at_the_image_edge_are_read(tmp_path, view):
    pairs = known_pairs()
    K = intrinsics(pairs[1]["f1s" if view == 0 else "f2s"], pairs[1]["cx1s" if view == 0 else "cx2s"],
                   pairs[1]["cy1s" if view == 0 else "cy2s"])
    corners = np.array([[0.0, 0.0], [2 * K[0, 2], 2 * K[1, 2]]], np.float32)  # the image's corners, in pixels
    normalized = (corners - K[:2, 2]) / np.diag(K)[:2]
    edge = known_pairs()
    edge[1]["xs"][0, :2, 2 * view:2 * view + 2] = normalized
    assert OANetPairs(write_raw(tmp_path / "edge.hdf5", edge))[1]["xs"].abs().max() > 0.3
    pairs[1]["xs"][0, :2, 2 * view:2 * view + 2] = corners  # pixels where normalized coordinates belong
    dataset = OANetPairs(write_raw(tmp_path / "pixels.hdf5", pairs))
    with pytest.raises(CorruptPairError, match=rf"pair 1, key 'xs': image {view + 1}'s coordinates reach .* look like "
                                               r"pixels; OANet's xs are normalized by the intrinsics"):
        dataset[1]
    assert dataset[0]["index"] == 0


def test_an_index_that_is_no_integer_is_a_type_error_and_integer_ones_of_any_kind_are_read(raw_file):
    path, pairs = raw_file
    dataset = OANetPairs(path, on_error="skip")
    assert dataset[torch.tensor(1)]["index"] == dataset[np.int64(1)]["index"] == 1
    for index in (1.0, True, slice(0, 2), torch.tensor(1.0), "1"):
        with pytest.raises(TypeError, match="a pair index is an integer"):
            dataset[index]
    assert dataset.num_skipped == 0  # not a skipped pair


def test_truncated_file_names_the_file(tmp_path):
    path = write_raw(tmp_path / "truncated.hdf5", known_pairs())
    size = path.stat().st_size
    with open(path, "r+b") as handle:
        handle.truncate(size // 2)
    with pytest.raises(UnreadableFileError, match=r"truncated\.hdf5: cannot open as HDF5.*truncated"):
        OANetPairs(path)
    with pytest.raises(FileNotFoundError, match=r"absent\.hdf5"):
        OANetPairs(tmp_path / "absent.hdf5")


def test_skip_counts_and_collate_drops(tmp_path):
    pairs = known_pairs()
    pairs[1]["mutuals"] = pairs[1]["mutuals"][:3]
    dataset = OANetPairs(write_raw(tmp_path / "skip.hdf5", pairs), on_error="skip")
    items = [dataset[i] for i in range(len(dataset))]
    assert items[1] is None and dataset.num_skipped == 1
    batch = collate_pairs(items)
    assert batch["index"].tolist() == [0, 2]
    assert collate_pairs([None, None]) is None


def test_max_pairs(raw_file):
    path, _ = raw_file
    assert len(OANetPairs(path, max_pairs=2)) == 2


def test_lazy_handle_and_pickle(raw_file):
    path, pairs = raw_file
    dataset = OANetPairs(path)
    assert dataset._file is None, "the file must not stay open after validation"
    first = dataset[0]
    assert dataset._file is not None and dataset._pid == os.getpid()
    clone = pickle.loads(pickle.dumps(dataset))
    assert clone._file is None
    torch.testing.assert_close(clone[0]["xs"], first["xs"])
    opened = dataset._file
    dataset._pid = -1  # as if this object had been inherited through fork
    dataset[1]
    assert dataset._file is not opened and dataset._pid == os.getpid()
    dataset.close()


def test_workers_read_the_same_data(raw_file):
    path, _ = raw_file
    dataset = OANetPairs(path)
    collate = functools.partial(collate_pairs, mode="pad")
    multi = list(DataLoader(dataset, batch_size=2, num_workers=2, collate_fn=collate))
    assert dataset._file is None, "workers open their own handles, the main process none"
    single = list(DataLoader(dataset, batch_size=2, num_workers=0, collate_fn=collate))
    assert dataset._file is not None
    # Workers now inherit an open handle from the main process and must reopen their own.
    inherited = list(DataLoader(dataset, batch_size=2, num_workers=2, collate_fn=collate))
    assert len(single) == len(multi) == len(inherited) == 2
    for a, b, c in zip(single, multi, inherited):
        assert a.keys() == b.keys() == c.keys()
        for key in a:
            torch.testing.assert_close(a[key], b[key])
            torch.testing.assert_close(a[key], c[key])


@pytest.fixture
def items(raw_file):
    path, _ = raw_file
    dataset = OANetPairs(path)
    return [dataset[i] for i in range(len(dataset))]


def test_collate_pad_keeps_every_match(items):
    batch = collate_pairs(items, mode="pad")
    assert batch["xs"].shape == (3, 7, 4) and batch["side"].shape == (3, 7, 2)
    assert batch["num_correspondences"].tolist() == list(SIZES)
    assert batch["mask"].sum(1).tolist() == list(SIZES)
    for b, item in enumerate(items):
        n = SIZES[b]
        torch.testing.assert_close(batch["xs"][b, :n], item["xs"])
        torch.testing.assert_close(batch["ys"][b, :n], item["ys"])
        assert torch.equal(batch["labels"][b, :n], item["labels"])
        assert batch["mask"][b, :n].all() and not batch["mask"][b, n:].any()
        assert (batch["xs"][b, n:] == 0).all() and not batch["labels"][b, n:].any()
    assert batch["R"].shape == (3, 3, 3) and batch["t"].shape == (3, 3, 1)
    assert batch["K0"].shape == batch["K1"].shape == (3, 3, 3)
    assert batch["index"].dtype == batch["num_correspondences"].dtype == torch.long
    assert batch["mask"].dtype == batch["labels"].dtype == torch.bool


def rows_are_subset(sub: torch.Tensor, full: torch.Tensor) -> bool:
    return all((row == full).all(1).any() for row in sub)


def test_collate_subsample_to_batch_min(items):
    batch = collate_pairs(items, mode="subsample", generator=torch.Generator().manual_seed(0))
    assert batch["xs"].shape == (3, 3, 4) and batch["mask"].all()
    assert batch["num_correspondences"].tolist() == [3, 3, 3]
    for b, item in enumerate(items):
        assert rows_are_subset(batch["xs"][b], item["xs"])
    capped = collate_pairs(items, mode="subsample", num_correspondences=2)
    assert capped["xs"].shape == (3, 2, 4)


def test_collate_pad_with_cap(items):
    batch = collate_pairs(items, mode="pad", num_correspondences=4)
    assert batch["xs"].shape == (3, 4, 4)
    assert batch["num_correspondences"].tolist() == [4, 4, 3]
    assert batch["mask"].sum(1).tolist() == [4, 4, 3]
    for b, item in enumerate(items):
        n = int(batch["num_correspondences"][b])
        assert rows_are_subset(batch["xs"][b, :n], item["xs"])
    torch.testing.assert_close(batch["xs"][2, :3], items[2]["xs"])  # short pairs are kept whole


def test_collate_seeded_subsample_is_repeatable(items):
    a = collate_pairs(items, mode="subsample", seed=7)
    b = collate_pairs(items, mode="subsample", seed=7)
    torch.testing.assert_close(a["xs"], b["xs"])
    with pytest.raises(ValueError, match="collate mode"):
        collate_pairs(items, mode="crop")


@pytest.mark.parametrize("key, value, stored", [
    ("xs", lambda pair: np.arange(pair["xs"].size, dtype=np.int64).reshape(pair["xs"].shape), "int64"),
    ("ys", lambda pair: pair["ys"].astype(np.complex64), "complex64"),
    ("Rs", lambda pair: np.array([b"identity"]), "|S8"),
    ("ratios", lambda pair: (pair["ratios"] > 0.5), "bool"),
])
def test_datasets_that_are_not_floating_point_are_refused(tmp_path, key, value, stored):
    pairs = known_pairs()
    pairs[1][key] = value(pairs[1])
    dataset = OANetPairs(write_raw(tmp_path / "dtypes.hdf5", pairs))
    dataset[0]
    with pytest.raises(CorruptPairError, match=rf"dtypes\.hdf5: pair 1, key '{key}': stored as {re.escape(stored)} "
                                               r"\(floating point expected, OANet writes float32\); it is not cast"):
        dataset[1]


def test_mutual_flags_may_be_bool_or_integer(tmp_path):
    pairs = known_pairs()
    pairs[0]["mutuals"] = pairs[0]["mutuals"].astype(bool)
    pairs[1]["mutuals"] = pairs[1]["mutuals"].astype(np.uint8)
    dataset = OANetPairs(write_raw(tmp_path / "flags.hdf5", pairs))
    for i in (0, 1):
        np.testing.assert_array_equal(dataset[i]["side"][:, 1].numpy(), pairs[i]["mutuals"].astype(np.float32))


@pytest.mark.parametrize("key, value, message", [
    ("Rs", np.zeros((3, 3), np.float32), "the matrix is not a rotation: .*det R is 0"),
    ("Rs", 2 * np.eye(3, dtype=np.float32), "the matrix is not a rotation"),
    ("Rs", np.diag([1.0, 1.0, -1.0]).astype(np.float32), "the matrix is not a rotation: .*det R is -1"),
    ("ts", np.zeros((3, 1), np.float32), "the translation is zero"),
])
def test_a_pose_that_is_not_one_names_the_pair(tmp_path, key, value, message):
    pairs = known_pairs()
    pairs[2][key] = value
    dataset = OANetPairs(write_raw(tmp_path / "pose.hdf5", pairs))
    with pytest.raises(CorruptPairError, match=rf"pose\.hdf5: pair 2, key '{key}': {message}"):
        dataset[2]
    skipping = OANetPairs(tmp_path / "pose.hdf5", on_error="skip")
    assert skipping[2] is None and skipping.num_skipped == 1


@pytest.mark.parametrize("key, value, expected", [
    ("f1s", np.array([[-1000.0, 1000.0]], np.float32), r"key 'f1s': the focal length must be positive"),
    ("f2s", np.array([[0.0, 900.0]], np.float32), r"key 'f2s': the focal length must be positive"),
    ("mutuals", 2.0, r"key 'mutuals': values must lie in \[0, 1\], got 0 to 2"),
    ("ratios", -3.0, r"key 'ratios': values must lie in \[0, 1\], got -3 to"),
    ("mutuals", 0.5, r"key 'mutuals': flags must be 0 or 1, got 1 value\(s\) between, e\.g\. 0\.5"),
    ("ys", -1.0, r"key 'ys': epipolar distances cannot be negative, got -1"),
])
def test_intrinsics_and_side_information_out_of_range_name_the_pair_and_key(tmp_path, key, value, expected):
    pairs = known_pairs()
    if key in ("mutuals", "ratios", "ys"):
        pairs[1][key][0] = value
    else:
        pairs[1][key] = value
    data = OANetPairs(write_raw(tmp_path / "range.hdf5", pairs), on_error="raise")
    data[0]  # the other pairs are fine
    with pytest.raises(CorruptPairError, match=r"range\.hdf5: pair 1, " + expected):
        data[1]


def test_concatenate_keeps_every_file_in_order_and_its_first_pairs(tmp_path: Path):
    from kornia_fn.data.oanet import concatenate_oanet_files
    from kornia_fn.errors import InputError

    first, second = known_pairs(), known_pairs((4, 6))
    files = [write_raw(tmp_path / "a.hdf5", first), write_raw(tmp_path / "b.hdf5", second)]
    out = tmp_path / "both.hdf5"
    assert concatenate_oanet_files(out, files, max_pairs=[None, 1]) == 4
    expected = first + second[:1]
    with h5py.File(out, "r") as file:
        assert sorted(file) == sorted(first[0])
        for index, pair in enumerate(expected):
            for key, value in pair.items():
                np.testing.assert_array_equal(file[key][str(index)][()].reshape(value.shape), value, err_msg=key)
    with pytest.raises(InputError, match="2 files"):
        concatenate_oanet_files(tmp_path / "no.hdf5", files, max_pairs=[1])
    with pytest.raises(InputError, match="not a positive integer"):
        concatenate_oanet_files(tmp_path / "no.hdf5", files, max_pairs=[0, None])
    assert not (tmp_path / "no.hdf5").exists()
