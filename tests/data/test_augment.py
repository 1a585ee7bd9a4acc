"""Rolled cameras (kornia_fn.data.augment): the keypoints and the ground truth move together."""

from __future__ import annotations

import math

import pytest
import torch
from conftest import known_pairs, write_raw
from kornia.geometry.epipolar import symmetrical_epipolar_distance

from kornia_fn.data.augment import random_roll_batch, roll_views
from kornia_fn.data.synthetic import make_two_view
from kornia_fn.geometry import essential_from_pose
from kornia_fn_training.data import OANetDataModule


def _residuals(xs: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    E = essential_from_pose(R, t)
    ones = torch.ones_like(xs[..., :1])
    return symmetrical_epipolar_distance(torch.cat([xs[..., :2], ones], -1), torch.cat([xs[..., 2:], ones], -1), E)


def _pairs(outliers: float = 0.3):
    g = make_two_view(batch=3, n=50, outliers=outliers)
    return torch.cat([g["x0"], g["x1"]], dim=-1), g["R"], g["t"], g["inlier"]


def test_roll_keeps_every_epipolar_residual():
    xs, R, t, inlier = _pairs()
    angles0, angles1 = torch.tensor([0.3, -2.0, math.pi]), torch.tensor([1.1, 0.0, -0.7])
    rolled, R2, t2 = roll_views(xs, R, t, angles0, angles1)
    before, after = _residuals(xs, R, t), _residuals(rolled, R2, t2)
    assert not torch.allclose(rolled, xs)
    torch.testing.assert_close(after, before, rtol=1e-9, atol=1e-12)
    assert float(after[inlier].max()) < 1e-20 < float(after[~inlier].min())  # exact matches stay exact
    torch.testing.assert_close(R2 @ R2.transpose(1, 2), torch.eye(3, dtype=R.dtype).expand(3, 3, 3))


def test_roll_turns_the_image_plane_and_undoes():
    xs, R, t, _ = _pairs(0.0)
    quarter = torch.full((3,), math.pi / 2)
    rolled, _, _ = roll_views(xs, R, t, quarter, -quarter)
    torch.testing.assert_close(rolled[..., 0], -xs[..., 1])  # camera 0 a quarter turn: (x, y) -> (-y, x)
    torch.testing.assert_close(rolled[..., 1], xs[..., 0])
    torch.testing.assert_close(rolled[..., 2], xs[..., 3])  # camera 1 the other way: (x, y) -> (y, -x)
    back = roll_views(*roll_views(xs, R, t, quarter, 2 * quarter), -quarter, -2 * quarter)
    for ours, theirs in zip(back, (xs, R, t)):
        torch.testing.assert_close(ours, theirs)


def test_roll_checks_its_shapes():
    xs, R, t, _ = _pairs()
    with pytest.raises(ValueError, match=r"xs must be \(B, N, 4\)"):
        roll_views(xs[..., :2], R, t, torch.zeros(3), torch.zeros(3))
    with pytest.raises(ValueError, match=r"angle1 must be \(3,\), one angle per pair"):
        roll_views(xs, R, t, torch.zeros(3), torch.zeros(2))
    with pytest.raises(ValueError, match="xs must be floating point"):
        roll_views(xs.long(), R, t, torch.zeros(3), torch.zeros(3))
    with pytest.raises(ValueError, match="angle0 holds NaN or infinite angles"):
        roll_views(xs, R, t, torch.tensor([0.0, float("nan"), 0.0]), torch.zeros(3))
    with pytest.raises(ValueError, match=r"roll probability must be in \[0, 1\]"):
        random_roll_batch({"xs": xs, "R": R, "t": t}, 1.5)


def test_random_roll_batch_rolls_the_chosen_share_and_keeps_the_loss():
    xs, R, t, inlier = _pairs()
    batch = {"xs": xs.float(), "R": R.float(), "t": t.float(), "labels": inlier,
             "ys": _residuals(xs, R, t).float(), "mask": torch.ones_like(inlier)}
    assert random_roll_batch(batch, 0.0) is batch and random_roll_batch(None, 1.0) is None
    rolled = random_roll_batch(batch, 1.0, generator=torch.Generator().manual_seed(0))
    assert all(not torch.allclose(rolled["xs"][b], xs[b].float()) for b in range(3))
    assert rolled["labels"] is batch["labels"] and rolled["ys"] is batch["ys"]
    small = random_roll_batch(batch, 1.0, max_roll_deg=1.0, generator=torch.Generator().manual_seed(0))
    assert float((small["xs"] - batch["xs"]).abs().max()) < 0.05  # at most a degree: a small move
    # the labels are still the residuals of the rolled geometry
    torch.testing.assert_close(_residuals(rolled["xs"].double(), rolled["R"].double(), rolled["t"].double()).float(),
                               batch["ys"], rtol=1e-3, atol=1e-6)


def test_datamodule_rolls_training_batches_only(tmp_path):
    for split in ("train", "val", "test"):
        write_raw(tmp_path / f"yfcc-sift-2000-{split}.hdf5", known_pairs((9, 11, 8)))
    plain = OANetDataModule(str(tmp_path), batch_size=3)
    rolled = OANetDataModule(str(tmp_path), batch_size=3, roll_probability=1.0)
    for dm in (plain, rolled):
        dm.setup("fit")
    torch.manual_seed(0)
    a = next(iter(plain.train_dataloader()))
    torch.manual_seed(0)
    b = next(iter(rolled.train_dataloader()))
    order = torch.argsort(a["index"]), torch.argsort(b["index"])
    a_xs, b_xs = a["xs"][order[0]], b["xs"][order[1]]
    assert not torch.allclose(a_xs, b_xs)
    torch.testing.assert_close(a_xs[..., :2].norm(dim=-1), b_xs[..., :2].norm(dim=-1))  # a turn keeps lengths
    torch.testing.assert_close(a["ys"][order[0]], b["ys"][order[1]])
    val = [next(iter(dm.val_dataloader()))["xs"] for dm in (plain, rolled)]
    torch.testing.assert_close(val[0], val[1])
    with pytest.raises(ValueError, match="roll_probability must be in"):
        OANetDataModule(str(tmp_path), roll_probability=-0.1)
    with pytest.raises(ValueError, match="max_roll_deg must be in"):
        OANetDataModule(str(tmp_path), max_roll_deg=0.0)
