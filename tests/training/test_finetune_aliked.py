"""Fine-tuning ALIKED's descriptor through FNFilter with Lightning: ALIKED's views cached on disk, several scenes in one
data module, ``fit -c finetune_aliked`` runs. ALIKED-T16's published weights from ../shared/weights (``aliked_hub``),
three temple views at 160 pixels with 100 keypoints."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from conftest import PAR, temple_folder, temple_image

from kornia_fn.errors import InputError
from kornia_fn.tools.cli import main
from kornia_fn_training.finetuning import CalibratedPairs, ImagePairsDataModule

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.usefixtures("one_torch_thread")
SMALL = dict(min_angle=0, max_angle=60, max_size=160, num_features=100)


def scene(folder: Path, views) -> Path:
    """``folder`` with the temple ``views`` and a Middlebury par file of theirs (``folder / "par.txt"``)."""
    names = [temple_image(i) for i in views]
    temple_folder(folder, names)
    lines = [line for line in PAR.read_text().splitlines()[1:] if line.split()[0] in names]
    (folder / "par.txt").write_text("\n".join([str(len(lines)), *lines]) + "\n")
    return folder


@pytest.fixture
def temple3(tmp_path) -> Path:
    return scene(tmp_path / "temple3", (1, 2, 3))


def test_aliked_views_are_samples_cached_on_disk(aliked_hub, temple3, tmp_path):
    pairs = CalibratedPairs(str(temple3), str(temple3 / "par.txt"), features="aliked-t16", cache_dir=str(tmp_path / "cache"), **SMALL)
    item = pairs[0]
    assert item["image0"].shape == (len(item["keypoints0"]), 16, 64) and 10 < len(item["keypoints0"]) <= 100
    assert len(list((tmp_path / "cache").glob("*.pt"))) == 2
    (aliked_hub / "aliked-t16.pth").unlink()  # a second dataset reads the files: ALIKED is not loaded again
    again = CalibratedPairs(str(temple3), str(temple3 / "par.txt"), features="aliked-t16", cache_dir=str(tmp_path / "cache"), **SMALL)
    assert torch.equal(again[0]["image0"], item["image0"]) and torch.equal(again[0]["keypoints1"], item["keypoints1"])


def test_several_scenes_in_one_data_module_split_each(temple3, tmp_path):
    other = scene(tmp_path / "other", (4, 5, 6, 7))
    data = ImagePairsDataModule([str(temple3), str(other)], [str(temple3 / "par.txt"), str(other / "par.txt")], features="kornia-sift",
                                val_every=2, **SMALL)
    data.setup()
    scenes = [len(p) for p in data.pairs.datasets]
    assert sum(scenes) == len(data.pairs) and len(scenes) == 2
    # every second pair of each scene: the second scene's first pair is held out too
    assert data.val_indices == list(range(0, scenes[0], 2)) + list(range(scenes[0], sum(scenes), 2))
    with pytest.raises(InputError, match="2 image folders but 1 calibrations"):
        ImagePairsDataModule([str(temple3), str(other)], str(PAR))
    with pytest.raises(InputError, match="unknown features 'aliked'"):
        CalibratedPairs(str(temple3), str(temple3 / "par.txt"), features="aliked", **SMALL)


def test_cli_finetune_aliked_config_runs(aliked_hub, temple3, tmp_path):
    main(["fit", "-c", str(ROOT / "training" / "configs" / "finetune_aliked.yaml"),
          "--model.descriptor", "aliked-t16", "--model.filter_checkpoint", "null",
          "--model.filter_kwargs", '{"channels": 16, "clusters": 4, "depth": 2, "level2_blocks": 1}',
          "--data.features", "aliked-t16", "--data.images", f"[{temple3}]", "--data.calibration", f"[{temple3 / 'par.txt'}]",
          "--data.cache_dir", str(tmp_path / "cache"), "--data.min_angle", "0", "--data.max_size", "160",
          "--data.num_features", "100", "--data.val_every", "0", "--trainer.max_steps", "2",
          "--trainer.val_check_interval", "2", "--trainer.limit_val_batches", "1",
          "--trainer.default_root_dir", str(tmp_path), "--trainer.logger.init_args.save_dir", str(tmp_path),
          "--trainer.enable_progress_bar", "false"])
    last = torch.load(next(tmp_path.rglob("last.ckpt")), weights_only=False)
    assert last["global_step"] == 2 and last["hyper_parameters"]["descriptor"] == "aliked-t16"
    state = last["state_dict"]
    from kornia_fn.matching import load_aliked

    pretrained = load_aliked("aliked-t16").state_dict()
    assert not torch.equal(state["pipeline.descriptor.agg_weights"], pretrained["desc_head.agg_weights"])
    assert torch.equal(state["pipeline.descriptor.backbone.block1.conv1.weight"], pretrained["block1.conv1.weight"])
    with pytest.raises(InputError, match="unknown descriptor 'aliked'"):
        from kornia_fn_training.finetuning import build_descriptor

        build_descriptor("aliked")


def test_a_batch_without_a_pair_of_eight_matches_is_skipped():
    from kornia_fn_training.finetuning import FinetuneModule

    module = FinetuneModule(filter_checkpoint=None, descriptor_dim=8, mutual_only=True,
                            filter_kwargs={"channels": 16, "clusters": 4, "depth": 2, "level2_blocks": 1})
    K = torch.tensor([[50.0, 0, 32], [0, 50.0, 32], [0, 0, 1]])
    batch = {"image0": [torch.rand(1, 1, 64, 64)], "image1": [torch.rand(1, 1, 64, 64)],
             "keypoints0": [torch.rand(5, 2) * 63], "keypoints1": [torch.rand(5, 2) * 63], "K0": K[None],
             "K1": K[None], "R": torch.eye(3)[None], "t": torch.tensor([[[1.0], [0.0], [0.0]]])}
    assert module.training_step(batch, 0) is None  # five keypoints: no pair the eight-point can fit
