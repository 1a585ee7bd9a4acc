"""Lightning training: loss goes down, exact resume, skipped steps, DDP on CPU, export to FNFilter."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import lightning as L
import pytest
import torch

from kornia_fn import FNFilter, FNNet
from kornia_fn.losses import FNNetLoss
from kornia_fn_training.cli import main
from kornia_fn_training.data import SyntheticDataModule
from kornia_fn_training.export import export_lightning_checkpoint
from kornia_fn_training.module import FNNetModule

ROOT = Path(__file__).resolve().parents[2]
TINY_CONFIG = ROOT / "training" / "configs" / "tiny.yaml"
TINY_MODEL = dict(channels=16, clusters=8, depth=2, level2_blocks=1)
TINY_DATA = dict(train_pairs=24, val_pairs=8, test_pairs=8, config={"num_correspondences": 128}, batch_size=4,
                 progress=False)


def tiny_net(side_channels: int = 2) -> FNNet:
    return FNNet(side_channels=side_channels, **TINY_MODEL)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    folder = tmp_path_factory.mktemp("synthetic")
    dm = SyntheticDataModule(cache_dir=str(folder), **TINY_DATA)
    dm.prepare_data()
    return folder


class RecordBatches(L.Callback):
    def __init__(self):
        self.indices = []

    def on_train_batch_start(self, trainer, module, batch, batch_idx):
        self.indices.append(batch["index"].tolist())


def _trainer(tmp_path, max_steps, callbacks=(), **kwargs):
    return L.Trainer(
        accelerator="cpu", max_steps=max_steps, logger=False, enable_progress_bar=False, enable_model_summary=False,
        default_root_dir=tmp_path, callbacks=list(callbacks), limit_val_batches=0, use_distributed_sampler=False,
        **kwargs,
    )


def _fixed_batch_loss(module, dm):
    batch = next(iter(dm.val_dataloader()))
    module.eval()
    with torch.no_grad():
        total, _ = module.loss(module(batch), batch["ys"], batch["R"], batch["t"], batch["mask"], step=0)
    return float(total)


def test_a_few_steps_lower_the_loss(tmp_path, cache):
    torch.manual_seed(0)
    dm = SyntheticDataModule(cache_dir=str(cache), **TINY_DATA)
    dm.prepare_data()
    dm.setup("fit")
    module = FNNetModule(tiny_net(), FNNetLoss(essential_warmup_steps=10**9), lr=3e-3)
    before = _fixed_batch_loss(module, dm)
    _trainer(tmp_path, 30).fit(module, datamodule=dm)
    after = _fixed_batch_loss(module, dm)
    assert after < before - 0.02, (before, after)


def test_resume_mid_epoch_is_exact(tmp_path, cache):
    def run(max_steps, ckpt_path=None, folder="a"):
        torch.manual_seed(0)
        dm = SyntheticDataModule(cache_dir=str(cache), **TINY_DATA)
        module = FNNetModule(tiny_net(), FNNetLoss(essential_warmup_steps=2))
        record = RecordBatches()
        checkpoint = L.pytorch.callbacks.ModelCheckpoint(dirpath=tmp_path / folder, save_last=True, every_n_train_steps=1)
        trainer = _trainer(tmp_path / folder, max_steps, callbacks=[record, checkpoint])
        trainer.fit(module, datamodule=dm, ckpt_path=ckpt_path)
        return module, trainer, record.indices

    # 24 pairs / batch 4 = 6 batches per epoch: stop at step 4 (mid-epoch), resume to step 9 (into epoch 2).
    full, full_trainer, full_order = run(9, folder="full")
    _, _, first = run(4, folder="cut")
    resumed, resumed_trainer, second = run(9, ckpt_path=tmp_path / "cut" / "last.ckpt", folder="cut")
    assert resumed_trainer.global_step == full_trainer.global_step == 9
    assert first + second == full_order
    for a, b in zip(full.parameters(), resumed.parameters()):
        assert torch.allclose(a, b, atol=1e-6)


def test_non_finite_loss_skips_the_step(tmp_path, cache):
    dm = SyntheticDataModule(cache_dir=str(cache), **TINY_DATA)
    module = FNNetModule(tiny_net())
    original = module.loss.forward

    def poisoned(outputs, ys, R, t, mask=None, step=0):
        total, parts = original(outputs, ys, R, t, mask, step)
        return (total * float("nan") if step == 1 else total), parts

    module.loss.forward = poisoned
    before = {k: v.clone() for k, v in module.state_dict().items()}
    with pytest.warns(UserWarning, match="step 1 skipped: non-finite loss"):
        _trainer(tmp_path, 3).fit(module, datamodule=dm)
    assert module.skipped_steps == 1
    assert all(torch.isfinite(p).all() for p in module.parameters())
    assert any(not torch.equal(before[k], v) for k, v in module.state_dict().items())


def test_side_info_mismatch_is_reported(tmp_path, cache):
    dm = SyntheticDataModule(cache_dir=str(cache), side_info=("ratios",), **TINY_DATA)
    module = FNNetModule(tiny_net(), side_info=("ratios", "mutuals"))
    with pytest.raises(ValueError, match="set --model.side_info to match --data.side_info"):
        _trainer(tmp_path, 1).fit(module, datamodule=dm)


def _cli_overrides(tmp_path, cache):
    return ["-c", str(TINY_CONFIG), "--data.init_args.cache_dir", str(cache),
            "--trainer.default_root_dir", str(tmp_path), "--trainer.logger.init_args.save_dir", str(tmp_path)]


def test_cli_fit_test_and_export_to_fnfilter(tmp_path, cache, capsys):
    main(["fit", *_cli_overrides(tmp_path, cache)])
    last = next(tmp_path.rglob("last.ckpt"))
    assert "validation: mAP@5" in capsys.readouterr().out
    main(["test", *_cli_overrides(tmp_path, cache), "--ckpt_path", str(last)])
    exported = tmp_path / "fn.pt"
    export_lightning_checkpoint(last, exported)
    fn = FNFilter(pretrained=exported).eval()
    assert fn.side_info == ("ratio", "mutual")
    K = torch.tensor([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    out = fn({"keypoints0": torch.rand(50, 2) * 400, "keypoints1": torch.rand(50, 2) * 400, "K0": K, "K1": K,
              "ratio": torch.rand(50), "mutual": torch.ones(50)})
    assert out["weights"].shape == (50,)


def test_cli_resume_continues_the_step_count(tmp_path, cache):
    main(["fit", *_cli_overrides(tmp_path, cache), "--trainer.max_steps", "3"])
    last = next(tmp_path.rglob("last.ckpt"))
    assert torch.load(last, weights_only=False)["global_step"] == 3
    main(["fit", *_cli_overrides(tmp_path / "resumed", cache), "--trainer.max_steps", "5", "--ckpt_path", str(last)])
    assert torch.load(next((tmp_path / "resumed").rglob("last.ckpt")), weights_only=False)["global_step"] == 5


def test_ddp_with_two_cpu_processes(tmp_path, cache):
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    command = [sys.executable, "-m", "kornia_fn_training.cli", "fit", *_cli_overrides(tmp_path, cache),
               "--trainer.strategy", "ddp", "--trainer.devices", "2", "--trainer.accelerator", "cpu",
               "--trainer.max_steps", "3"]
    result = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "Initializing distributed: GLOBAL_RANK: 1, MEMBER: 2/2" in result.stderr + result.stdout
    assert torch.load(next(tmp_path.rglob("last.ckpt")), weights_only=False)["global_step"] == 3


def test_cli_finetune_config_runs(tmp_path):
    temple = ROOT / "tests" / "data" / "temple"
    main(["fit", "-c", str(ROOT / "training" / "configs" / "finetune.yaml"),
          "--model.filter_checkpoint", "null",
          "--model.filter_kwargs", '{"channels": 16, "clusters": 4, "depth": 2, "level2_blocks": 1}',
          "--data.images", str(temple), "--data.calibration", str(temple / "templeSR_par.txt"),
          "--data.max_size", "160", "--data.num_features", "128", "--trainer.max_steps", "2",
          "--trainer.val_check_interval", "2", "--trainer.limit_val_batches", "1",
          "--trainer.default_root_dir", str(tmp_path), "--trainer.logger.init_args.save_dir", str(tmp_path),
          "--trainer.enable_progress_bar", "false"])
    assert torch.load(next(tmp_path.rglob("last.ckpt")), weights_only=False)["global_step"] == 2
