"""``kornia-fn fit -c adapt``: the split by image, its refusals, the config, and a tiny run on temple views (Seitz et
al., CVPR 2006) with their true cameras as the given COLMAP model, printing the held-out pairs' before / after."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("lightning")

from conftest import temple_folder, temple_image, temple_model  # noqa: E402
from kornia_fn.errors import InputError  # noqa: E402
from kornia_fn.pretrained import load_torch_file  # noqa: E402
from kornia_fn.tools.cli import main  # noqa: E402
from kornia_fn_training.adapt import AdaptDataModule, held_out_line, split_images, split_pairs  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_torch_thread")

VIEWS = [temple_image(v) for v in range(1, 7)]
FAST = dict(num_features=300, max_size=None, progress=False, min_train_pairs=1, min_held_out_pairs=1)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("holdout", [0.2, 0.3, 0.5])
def test_no_held_out_image_is_in_a_training_pair(seed: int, holdout: float) -> None:
    rng = np.random.default_rng(seed)
    names = [f"{i:02d}.jpg" for i in range(int(rng.integers(5, 30)))]
    pairs = [pair for pair in itertools.combinations(names, 2) if rng.random() < 0.5]
    train_images, held = split_images(names[::-1], holdout, seed)  # the order given does not matter
    assert (train_images, held) == split_images(names, holdout, seed)
    assert sorted(train_images + held) == names and len(held) == max(1, round(holdout * len(names)))
    train, held_pairs = split_pairs(pairs, held)
    assert sorted(train + held_pairs) == list(range(len(pairs)))  # every pair once
    assert not {name for i in train for name in pairs[i]} & set(held)  # a split by pair fails here
    assert all(set(pairs[i]) & set(held) for i in held_pairs)
    assert split_images(names, holdout, seed + 1) != (train_images, held) or len(names) < 6  # the seed draws


def test_split_refusals() -> None:
    for holdout in (0.0, 1.0, -0.1):
        with pytest.raises(InputError, match=r"holdout must be a share in \(0, 1\)"):
            split_images(["a", "b", "c"], holdout)
    with pytest.raises(InputError, match=r"3 registered image\(s\): holding out 2 \(holdout 0.5\) leaves 1 to train on"):
        split_images(["a", "b", "c"], 0.5)
    with pytest.raises(InputError, match=r"holdout must be a share"):
        AdaptDataModule(images="x", holdout=1.5)
    with pytest.raises(InputError, match=r"\['root'\] are set by the module"):
        AdaptDataModule(images="x", root="y")


@pytest.fixture
def temple(tmp_path: Path) -> tuple[Path, Path]:
    """Six temple views and their true cameras as a COLMAP model (5 neighbour pairs share 200 points, 4 share 100)."""
    return temple_folder(tmp_path / "temple", VIEWS), temple_model(tmp_path / "model", VIEWS)


def test_the_module_refuses_with_the_numbers(temple, tmp_path: Path) -> None:
    images, model = temple
    with pytest.raises(InputError, match=r"--data.images .*nowhere: no such folder"):
        AdaptDataModule(images=str(tmp_path / "nowhere"), work_dir=str(tmp_path / "w0")).prepare_data()
    few = AdaptDataModule(images=str(images), model=str(model), work_dir=str(tmp_path / "w1"), **FAST,
                          min_registered=7)
    with pytest.raises(InputError, match=r"registers 6 image\(s\) .* fewer than --data.min_registered 7"):
        few.prepare_data()
    # min_shared 150: the 5 neighbour pairs; views 3 and 4 held out (seed 0) leave 2 training pairs, 3 held out.
    dm = AdaptDataModule(images=str(images), model=str(model), work_dir=str(tmp_path / "w2"),
                         **{**FAST, "min_train_pairs": 3}, min_shared=150)
    with pytest.raises(InputError, match=r"2 train pair\(s\) of 5 \(the model registers 6 images, 2 held out, pairs "
                                         r"sharing at least 150 3D points\), fewer than --data.min_train_pairs 3: "
                                         r"lower --data.min_shared"):
        dm.prepare_data()


def test_prepare_data_splits_the_labelled_pairs_by_image(temple, tmp_path: Path) -> None:
    images, model = temple
    dm = AdaptDataModule(images=str(images), model=str(model), work_dir=str(tmp_path / "work"), **FAST)
    dm.prepare_data()
    dm.setup("fit")
    split = dm.split
    assert split["held_out_images"] == split_images(VIEWS, 0.3)[1] and len(split["held_out_images"]) == 2
    assert len(split["train_pairs"]) + len(split["held_out_pairs"]) == 9  # 5 + 4 covisible pairs
    assert not {name for pair in split["train_pairs"] for name in pair} & set(split["held_out_images"])
    assert len(dm.datasets["train"]) == len(split["train_pairs"]) and len(dm.datasets["val"]) == len(
        split["held_out_pairs"])
    assert json.loads((tmp_path / "work" / "label" / "label.json").read_text())["settings"]["num_features"] == 300


def test_adapt_config_parses_with_data_images(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as done:
        main(["fit", "-c", "adapt", "--data.images", "photos", "--print_config"])
    assert done.value.code in (0, None)
    printed = capsys.readouterr().out
    assert "kornia_fn_training.adapt.AdaptDataModule" in printed and "images: photos" in printed
    assert "init_weights: sift" in printed and "kornia_fn_training.adapt.HeldOutReport" in printed


def test_a_tiny_adapt_run_prints_the_held_out_pairs_before_and_after(temple, tmp_path: Path, monkeypatch, capsys,
                                                                     tiny_checkpoints) -> None:
    images, model = temple
    monkeypatch.chdir(tmp_path)
    net = {f"--model.net.init_args.{key}": str(value)
           for key, value in dict(channels=16, clusters=4, depth=2, level2_blocks=1).items()}
    argv = ["fit", "-c", "adapt", "--data.images", str(images), "--data.model", str(model),
            "--data.work_dir", str(tmp_path / "work"), "--trainer.max_steps", "2", "--trainer.val_check_interval", "1",
            "--trainer.accelerator", "cpu", "--model.init_weights", str(tiny_checkpoints(("ratio", "mutual"))),
            *itertools.chain.from_iterable(net.items())]
    argv += [f"--data.{key}={value}" for key, value in FAST.items() if value is not None]
    argv += ["--data.max_size=null", "--data.batch_size=2"]
    assert main(argv) in (0, None)
    captured = capsys.readouterr()
    out = captured.out
    lines = [line for line in out.splitlines() if line.startswith("held-out pairs (")]
    held = ", ".join(split_images(VIEWS, 0.3)[1])
    assert len(lines) == 4, out  # before and after, for the network's E and for PoseLib on its inliers
    assert lines[2].startswith(f"held-out pairs (7, images {held}), the network's own E: before mAP@5 ")
    assert " -> after " in lines[2] and " -> after " in lines[3] and "poselib on its inliers" in lines[3]
    assert lines[0] in lines[2]  # the before of the last line is the one printed at the start
    assert list((tmp_path / "runs" / "adapt").rglob("last.ckpt"))
    assert "the run's checkpoints and metrics are in " in captured.err
    assert "(best: " not in captured.err  # no checkpoint is chosen on the held-out pairs


def test_held_out_line() -> None:
    assert held_out_line("poselib", 2, ["a", "b"], {"mAP@5": 0.5, "AUC@5": 0.25}) == (
        "held-out pairs (2, images a, b), poselib on its inliers: before mAP@5 50.0 / AUC@5 25.0")


def test_a_resumed_run_reports_the_before_of_its_first_start(temple, tmp_path: Path, monkeypatch, capsys,
                                                             tiny_checkpoints) -> None:
    images, model = temple
    monkeypatch.chdir(tmp_path)
    argv = ["fit", "-c", "adapt", "--data.images", str(images), "--data.model", str(model),
            "--data.work_dir", str(tmp_path / "work"), "--trainer.val_check_interval", "2",
            "--trainer.accelerator", "cpu", "--model.init_weights", str(tiny_checkpoints(("ratio", "mutual"))),
            "--model.lr", "0.05", "--data.batch_size=2", "--data.max_size=null",
            *(f"--model.net.init_args.{key}={value}" for key, value in dict(channels=16, clusters=4, depth=2,
                                                                              level2_blocks=1).items()),
            *(f"--data.{key}={value}" for key, value in FAST.items() if value is not None)]
    main([*argv, "--trainer.max_steps", "2"])
    first = [line for line in capsys.readouterr().out.splitlines() if line.startswith("held-out pairs (")]
    last = next((tmp_path / "runs" / "adapt").rglob("last.ckpt"))
    kept = [state for state in load_torch_file(last, "checkpoint")["callbacks"].values() if "before" in state]
    assert len(kept) == 1 and set(kept[0]["before"]) == {"own", "poselib"} and kept[0]["pairs"] == 7
    main([*argv, "--trainer.max_steps", "4", "--ckpt_path", str(last)])
    second = [line for line in capsys.readouterr().out.splitlines() if line.startswith("held-out pairs (")]
    assert second[:2] == first[:2]  # not the before of the resumed (trained) network
    assert [line.split(" -> ")[0] for line in second[2:]] == first[:2]
