"""Synthetic generator and OANet-format writer (training/synthetic.py)."""

from __future__ import annotations

import dataclasses

import h5py
import numpy as np
import pytest

from kornia_fn.errors import InputError, OutputPathError
from kornia_fn.data.oanet import OANET_KEYS, OANetPairs, summarize_oanet_file, write_oanet_hdf5
from kornia_fn.data.synthetic import INLIER, UNIFORM, SyntheticConfig, generate_synthetic_split, iter_synthetic_pairs

SMALL = SyntheticConfig(num_correspondences=100)
VARIABLE = SyntheticConfig(num_correspondences=80, min_correspondences=40)

PUBLISHED_SHAPES = {
    "xs": lambda n: (1, n, 4), "ys": lambda n: (n, 1), "Rs": lambda n: (3, 3), "ts": lambda n: (3, 1),
    "ratios": lambda n: (n,), "mutuals": lambda n: (n,), "cx1s": lambda n: (1,), "cy1s": lambda n: (1,),
    "cx2s": lambda n: (1,), "cy2s": lambda n: (1,), "f1s": lambda n: (1, 2), "f2s": lambda n: (1, 2),
}


def pairs_of(count: int, config: SyntheticConfig = SMALL, seed: int = 0, start: int = 0) -> list[dict]:
    return list(iter_synthetic_pairs(count, config, seed, start=start))


def test_writer_follows_published_layout(tmp_path):
    path = generate_synthetic_split(tmp_path / "syn.hdf5", 4, VARIABLE, seed=1, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["syn.hdf5"], "no temporary file left behind"
    with h5py.File(path, "r") as file:
        assert set(file.keys()) == set(OANET_KEYS) == set(PUBLISHED_SHAPES)
        sizes = [file["xs"][str(i)].shape[1] for i in range(4)]
        assert len(set(sizes)) > 1 and all(40 <= n <= 80 for n in sizes)
        for key, shape in PUBLISHED_SHAPES.items():
            group = file[key]
            assert isinstance(group, h5py.Group)
            assert sorted(group.keys()) == ["0", "1", "2", "3"]
            for i, n in enumerate(sizes):
                assert group[str(i)].dtype == np.float32, key
                assert group[str(i)].shape == shape(n), key


def test_reader_reads_writer_output(tmp_path):
    pairs = pairs_of(3)
    write_oanet_hdf5(tmp_path / "rt.hdf5", pairs)
    dataset = OANetPairs(tmp_path / "rt.hdf5")
    for i, pair in enumerate(pairs):
        item = dataset[i]
        np.testing.assert_array_equal(item["xs"].numpy(), pair["xs"][0])
        np.testing.assert_array_equal(item["ys"].numpy(), pair["ys"][:, 0])
        np.testing.assert_array_equal(item["side"].numpy(), np.stack([pair["ratios"], pair["mutuals"]], 1))
        assert item["K0"][0, 2] == pair["cx1s"][0] and item["K1"][1, 1] == pair["f2s"][0, 1]


def test_writer_rejects_incomplete_pairs(tmp_path):
    pair = pairs_of(1)[0]
    del pair["ys"]
    with pytest.raises(KeyError, match="lacks key"):
        write_oanet_hdf5(tmp_path / "bad.hdf5", [pair])
    assert not list(tmp_path.iterdir()), "a failed write leaves nothing"


def assert_pairs_equal(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_deterministic_by_seed():
    first, again, other = pairs_of(3, seed=5), pairs_of(3, seed=5), pairs_of(3, seed=6)
    for a, b in zip(first, again):
        assert_pairs_equal(a, b)
    for a, c in zip(first, other):
        assert not np.array_equal(a["xs"], c["xs"])


def test_pair_does_not_depend_on_count():
    few, many = pairs_of(2, VARIABLE), pairs_of(5, VARIABLE)
    for a, b in zip(few, many):
        assert_pairs_equal(a, b)
    assert_pairs_equal(pairs_of(1, VARIABLE, start=3)[0], many[3])


def test_labels_agree_with_generator_truth():
    pairs = pairs_of(8, SyntheticConfig(num_correspondences=300))
    kinds = np.concatenate([p["kinds"] for p in pairs])
    ys = np.concatenate([p["ys"][:, 0] for p in pairs])
    assert (ys[kinds == INLIER] < 1e-4).mean() > 0.95
    assert (ys[kinds == UNIFORM] < 1e-4).mean() < 0.1


def test_label_inlier_ratio_within_band():
    config = SyntheticConfig(num_correspondences=200)
    for pair in pairs_of(20, config):
        configured = float(pair["inlier_ratio"])
        assert config.min_inlier_ratio <= configured <= config.max_inlier_ratio
        by_rule = float((pair["ys"] < 1e-4).mean())
        # The rule keeps (almost) every true match and adds outliers that fall near their epipolar line.
        assert configured - 0.03 <= by_rule <= configured + 0.35


def test_noise_free_inliers_are_exact():
    config = SyntheticConfig(num_correspondences=200, noise_sigma_range_px=(0.0, 0.0))
    for pair in pairs_of(4, config):
        inliers = pair["kinds"] == INLIER
        assert inliers.any()
        assert pair["ys"][inliers, 0].max() < 1e-10


def test_geometry_is_consistent():
    config = SyntheticConfig(num_correspondences=200)
    for pair in pairs_of(6, config):
        R, t = pair["Rs"].astype(np.float64), pair["ts"].astype(np.float64)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-5)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-5)
        assert np.linalg.norm(t) == pytest.approx(1.0, abs=1e-5)
        scene = pair["kinds"] != UNIFORM
        assert (pair["depth0"][scene] > 0).all() and (pair["depth1"][scene] > 0).all()
        low, high = config.depth_range
        assert (pair["depth0"][scene] >= low - 1e-9).all() and (pair["depth0"][scene] <= high + 1e-9).all()
        for image, keypoints in ((0, pair["keypoints0"]), (1, pair["keypoints1"])):
            width, height = pair[f"image_size{image}"]
            assert (keypoints >= 0).all() and (keypoints[:, 0] <= width - 1).all()
            assert (keypoints[:, 1] <= height - 1).all()
        f, c = pair["f1s"][0], np.array([pair["cx1s"][0], pair["cy1s"][0]])
        np.testing.assert_allclose(pair["xs"][0, :, :2], (pair["keypoints0"] - c) / f, rtol=1e-5, atol=1e-6)
        width0 = pair["image_size0"][0]
        assert 0.8 * width0 - 1e-3 <= f[0] <= 1.6 * width0 + 1e-3 and f[0] == f[1]


def test_side_information_is_informative():
    pairs = pairs_of(6, SyntheticConfig(num_correspondences=300))
    kinds = np.concatenate([p["kinds"] for p in pairs])
    ratios = np.concatenate([p["ratios"] for p in pairs])
    mutuals = np.concatenate([p["mutuals"] for p in pairs])
    assert (ratios > 0).all() and (ratios <= 1).all()
    assert set(np.unique(mutuals)) <= {0.0, 1.0}
    inlier = kinds == INLIER
    assert ratios[inlier].mean() < ratios[~inlier].mean() - 0.1
    assert mutuals[inlier].mean() > mutuals[~inlier].mean() + 0.2


def test_config_is_validated():
    with pytest.raises(ValueError, match="max_inlier_ratio"):
        SyntheticConfig(min_inlier_ratio=0.6, max_inlier_ratio=0.5)
    with pytest.raises(ValueError, match="outlier_mix"):
        SyntheticConfig(outlier_mix=(0.0, 0.0, 0.0))
    assert dataclasses.replace(SMALL, num_correspondences=50).num_correspondences == 50


def test_summary_of_a_file(tmp_path):
    path = generate_synthetic_split(tmp_path / "s.hdf5", 5, SMALL, seed=0, progress=False)
    summary = summarize_oanet_file(path)
    assert summary["num_pairs"] == 5
    assert summary["correspondences"]["median"] == 100
    assert 0.0 <= summary["inlier_ratio"]["median"] <= 1.0
    assert summary["ratio_mean"]["inlier"] < summary["ratio_mean"]["outlier"]


def test_writer_keeps_an_existing_file_unless_overwrite(tmp_path):
    path = generate_synthetic_split(tmp_path / "s.hdf5", 2, SMALL, seed=0, progress=False)
    before = path.read_bytes()
    with pytest.raises(OutputPathError, match=r"s\.hdf5 exists; pass --overwrite"):
        generate_synthetic_split(path, 3, SMALL, seed=1, progress=False)
    with pytest.raises(InputError, match=r"no pair to write, so no file was written"):
        write_oanet_hdf5(path, [], overwrite=True)
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["s.hdf5"]
    generate_synthetic_split(path, 3, SMALL, seed=1, progress=False, overwrite=True)
    assert len(OANetPairs(path)) == 3
    with pytest.raises(InputError, match="num_pairs must be a positive integer, got 0"):
        generate_synthetic_split(tmp_path / "none.hdf5", 0, SMALL, progress=False)
    assert not (tmp_path / "none.hdf5").exists()


@pytest.mark.parametrize("pairs", ["0", "-3"])
def test_generate_refuses_a_count_below_one(tmp_path, capsys, pairs):
    from kornia_fn.tools.generate import main

    existing = generate_synthetic_split(tmp_path / "g.hdf5", 2, SMALL, seed=0, progress=False)
    before = existing.read_bytes()
    with pytest.raises(SystemExit) as done:
        main([str(existing), "--pairs", pairs, "--overwrite"])
    assert done.value.code == 2 and f"--pairs: must be at least 1, got {pairs}" in capsys.readouterr().err
    assert existing.read_bytes() == before


def test_generate_checks_its_path_first_and_overwrites_on_request(tmp_path, capsys, monkeypatch):
    from kornia_fn.data import synthetic
    from kornia_fn.tools.generate import main

    existing = generate_synthetic_split(tmp_path / "g.hdf5", 2, SMALL, seed=0, progress=False)
    made, real = [], synthetic.synthesize_pair

    def counted(*args):
        made.append(args)
        return real(*args)

    monkeypatch.setattr(synthetic, "synthesize_pair", counted)
    for argv, message in (([str(existing)], "g.hdf5 exists; pass --overwrite"), ([str(tmp_path)], "is a folder")):
        with pytest.raises(SystemExit) as done:
            main([*argv, "--pairs", "2", "--correspondences", "20"])
        assert done.value.code == 2 and message in capsys.readouterr().err
    assert made == [], "no pair is made before the path is known to be writable"
    assert main([str(existing), "--pairs", "3", "--correspondences", "20", "--overwrite"]) == 0
    assert "pairs: 3" in capsys.readouterr().out and len(OANetPairs(existing)) == 3
    with pytest.raises(SystemExit, match=r"kornia-fn generate: OANet HDF5 file not found: .*absent\.hdf5"):
        main([str(tmp_path / "absent.hdf5"), "--summary-only"])
