"""The Lightning data modules (training/data.py) over OANet files and the synthetic generator."""

from __future__ import annotations

import re

import pytest
import torch
from conftest import known_pairs, write_raw

from kornia_fn_training.data import OANetDataModule, SyntheticDataModule


def test_datamodule_reads_folder(tmp_path):
    for split in ("train", "val", "test"):
        write_raw(tmp_path / f"yfcc-sift-2000-{split}.hdf5", known_pairs((9, 11, 8)))
    dm = OANetDataModule(str(tmp_path), batch_size=2, max_val_pairs=2)
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    assert batch["xs"].shape[0] == 2 and batch["mask"].dtype == torch.bool
    assert sum(b["xs"].shape[0] for b in dm.val_dataloader()) == 2
    dm.setup("test")
    assert [b["index"].tolist() for b in dm.predict_dataloader()] == [[0, 1], [2]]
    orders = [torch.cat([b["index"] for b in OANetDataModule(str(tmp_path), batch_size=1, seed=s)
                         .train_dataloader()]).tolist() for s in (0, 0)]
    assert orders[0] == orders[1]


def test_datamodule_missing_file_hint(tmp_path):
    dm = OANetDataModule(str(tmp_path))
    expected = re.escape(str((tmp_path / "yfcc-sift-2000-train.hdf5").resolve()))
    with pytest.raises(FileNotFoundError, match=expected + r".*docs/training\.md"):
        dm.setup("fit")


def test_a_pair_too_small_for_the_eight_point_is_corrupt_and_a_file_without_pairs_refused(tmp_path):
    from kornia_fn.data.oanet import CorruptPairError, OANetFormatError

    pairs = known_pairs((20, 5, 20, 20))
    for split in ("train", "val", "test"):
        write_raw(tmp_path / f"yfcc-sift-2000-{split}.hdf5", pairs)
    dm = OANetDataModule(str(tmp_path), batch_size=4, collate_mode="subsample", num_correspondences=20)
    dm.setup("fit")
    with pytest.raises(CorruptPairError, match=r"train\.hdf5.*pair 1.*'xs'.*5 correspondences, fewer than the 8"):
        next(iter(dm.train_dataloader()))
    skipping = OANetDataModule(str(tmp_path), batch_size=4, collate_mode="subsample", num_correspondences=20,
                               on_error="skip")
    skipping.setup("fit")
    batch = next(iter(skipping.train_dataloader()))
    assert batch["xs"].shape == (3, 20, 4)
    with pytest.raises(OANetFormatError, match=r"train file .*train\.hdf5 holds no pair within max_train_pairs"):
        OANetDataModule(str(tmp_path), max_train_pairs=0).setup("fit")
    import h5py

    with h5py.File(tmp_path / "empty.hdf5", "w") as file:
        for key in pairs[0]:
            file.create_group(key)
    with pytest.raises(OANetFormatError, match=r"val file .*empty\.hdf5 holds no pair$"):
        OANetDataModule(str(tmp_path), val_file="empty.hdf5").setup("fit")


TINY = dict(train_pairs=6, val_pairs=3, test_pairs=3, config={"num_correspondences": 100}, progress=False,
            batch_size=4)


def test_synthetic_datamodule_generates_once(tmp_path):
    dm = SyntheticDataModule(cache_dir=str(tmp_path), **TINY)
    dm.prepare_data()
    files = sorted(tmp_path.glob("*.hdf5"))
    assert len(files) == 3 and not list(tmp_path.glob(".*partial*"))
    mtimes = {path: path.stat().st_mtime_ns for path in files}
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    expected_shapes = {"xs": (4, 100, 4), "ys": (4, 100), "labels": (4, 100), "side": (4, 100, 2),
                       "mask": (4, 100), "R": (4, 3, 3), "t": (4, 3, 1), "K0": (4, 3, 3), "K1": (4, 3, 3),
                       "num_correspondences": (4,), "index": (4,)}
    assert {key: tuple(value.shape) for key, value in batch.items()} == expected_shapes
    assert len(dm.datasets["train"]) == 6

    again = SyntheticDataModule(cache_dir=str(tmp_path), **TINY)
    again.prepare_data()
    assert {path: path.stat().st_mtime_ns for path in sorted(tmp_path.glob("*.hdf5"))} == mtimes

    changed = SyntheticDataModule(cache_dir=str(tmp_path), **{**TINY, "config": {"num_correspondences": 100,
                                                                                  "min_inlier_ratio": 0.2}})
    assert changed.split_path("train") != dm.split_path("train")
    changed.prepare_data()
    assert len(list(tmp_path.glob("*.hdf5"))) == 6
    assert {path: path.stat().st_mtime_ns for path in files} == mtimes


def test_synthetic_datamodule_cache_env(tmp_path, monkeypatch):
    monkeypatch.setenv("KORNIA_FN_CACHE", str(tmp_path / "cache"))
    dm = SyntheticDataModule(**TINY)
    assert dm.root == tmp_path / "cache" / "synthetic"
    with pytest.raises(TypeError, match="unknown generator knob"):
        SyntheticDataModule(cache_dir=str(tmp_path), config={"not_a_knob": 1})
