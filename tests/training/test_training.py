"""Lightning training: loss goes down, exact resume, skipped steps, export to FNFilter (DDP: test_ddp.py)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import lightning as L
import pytest
import torch

from kornia_fn import FNFilter, FNNet
from kornia_fn.errors import InputError, OutputPathError
from kornia_fn.losses import FNNetLoss
from kornia_fn.pretrained import CheckpointReadError
from kornia_fn.tools.cli import main
from kornia_fn_training.data import SyntheticDataModule
from kornia_fn_training.export_weights import export_lightning_checkpoint
from kornia_fn_training.module import FNNetModule, validation_line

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


def test_a_skipped_step_leaves_the_normalization_statistics_as_they_were(tmp_path, cache):
    dm = SyntheticDataModule(cache_dir=str(cache), **TINY_DATA)
    module = FNNetModule(tiny_net())
    forward = module.forward

    def wild_at_step_1(batch):  # coordinates of 1e30: the loss is not finite, nor, after the forward, the statistics
        return forward({**batch, "xs": batch["xs"] * 1e30} if module.global_step == 1 else batch)

    module.forward = wild_at_step_1
    with pytest.warns(UserWarning, match="step 1 skipped: non-finite loss"):
        _trainer(tmp_path, 3).fit(module, datamodule=dm)
    assert module.skipped_steps == 1
    assert all(bool(torch.isfinite(buffer).all()) for buffer in module.net.buffers())


def test_side_info_mismatch_is_reported(tmp_path, cache):
    dm = SyntheticDataModule(cache_dir=str(cache), side_info=("ratios",), **TINY_DATA)
    module = FNNetModule(tiny_net(), side_info=("ratios", "mutuals"))
    with pytest.raises(ValueError, match="set --model.side_info to match --data.side_info"):
        _trainer(tmp_path, 1).fit(module, datamodule=dm)


def test_the_validation_line_is_in_percent_as_the_tools_summaries():
    assert validation_line(100, {"mAP@5": 0.28, "mAP@20": 0.512, "f_score": 1.0}) == \
        "step 100 validation (percent): mAP@5 28.0, mAP@20 51.2, f_score 100.0"


def _cli_overrides(tmp_path, cache):
    return ["-c", str(TINY_CONFIG), "--data.init_args.cache_dir", str(cache),
            "--trainer.default_root_dir", str(tmp_path), "--trainer.logger.init_args.save_dir", str(tmp_path)]


def test_cli_fit_test_and_export_to_fnfilter(tmp_path, cache, capsys):
    main(["fit", *_cli_overrides(tmp_path, cache)])
    last = next(tmp_path.rglob("last.ckpt"))
    printed = capsys.readouterr()
    assert re.search(r"step 3 validation \(percent\): mAP@5 \d+\.\d, mAP@20 \d+\.\d", printed.out)
    assert f"the run's checkpoints and metrics are in {last.parents[1]} (best: {last.parent}/best-step=" in printed.err
    main(["test", *_cli_overrides(tmp_path, cache), "--ckpt_path", str(last)])
    exported = tmp_path / "fn.pt"
    export_lightning_checkpoint(last, exported)
    fn = FNFilter(pretrained=exported).eval()
    assert fn.side_info == ("ratio", "mutual")
    K = torch.tensor([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    out = fn({"keypoints0": torch.rand(50, 2) * 400, "keypoints1": torch.rand(50, 2) * 400, "K0": K, "K1": K,
              "ratio": torch.rand(50), "mutual": torch.ones(50)})
    assert out["weights"].shape == (50,)
    # The output is never replaced unasked, and checked before the checkpoint is read.
    before = exported.read_bytes()
    with pytest.raises(OutputPathError, match=r"fn\.pt exists; pass --overwrite"):
        export_lightning_checkpoint(tmp_path / "missing.ckpt", exported)
    with pytest.raises(SystemExit, match=r"kornia-fn export: .*fn\.pt exists; pass --overwrite"):
        main(["export", str(last), str(exported)])
    assert exported.read_bytes() == before
    export_lightning_checkpoint(last, exported, half=True, overwrite=True)
    stored = torch.load(exported, weights_only=True)["state_dict"].values()
    assert {v.dtype for v in stored if v.is_floating_point()} == {torch.float16}
    # Truncated copies name the file and say so; other files are not fit checkpoints.
    data = last.read_bytes()
    for name, content in (("half.ckpt", data[: len(data) // 2]), ("empty.ckpt", b"")):
        (tmp_path / name).write_bytes(content)
        with pytest.raises(CheckpointReadError, match=f"{name} .*truncated"):
            export_lightning_checkpoint(tmp_path / name, tmp_path / "never.pt")
    (tmp_path / "notes.ckpt").write_text("not a checkpoint")
    for path in (tmp_path / "notes.ckpt", exported):
        with pytest.raises(InputError, match=f"not a kornia-fn fit checkpoint: {path}"):
            export_lightning_checkpoint(path, tmp_path / "never.pt")
    assert not (tmp_path / "never.pt").exists()


class _RunsCode:
    """Pickles as a call that writes a marker file: what a malicious checkpoint would do when loaded."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({str(self.marker)!r}, 'w').write('ran')",))


def test_export_refuses_a_checkpoint_whose_pickle_runs_code(tmp_path, capsys):
    marker = tmp_path / "marker"
    crafted = tmp_path / "crafted.ckpt"
    torch.save({"state_dict": {"net.w": torch.ones(1)}, "net_config": {}, "payload": _RunsCode(marker)}, crafted)
    with pytest.raises(InputError, match=rf"not a kornia-fn fit checkpoint: {crafted} .*refused.*run code.*exec"):
        export_lightning_checkpoint(crafted, tmp_path / "fn.pt")
    with pytest.raises(SystemExit, match="kornia-fn export: not a kornia-fn fit checkpoint"):
        main(["export", str(crafted), str(tmp_path / "fn.pt")])
    assert not marker.exists() and not (tmp_path / "fn.pt").exists()
    torch.load(crafted, weights_only=False)  # what export must never do: this load runs the payload
    assert marker.read_text() == "ran"


def test_cli_resume_continues_the_step_count(tmp_path, cache):
    main(["fit", *_cli_overrides(tmp_path, cache), "--trainer.max_steps", "3"])
    last = next(tmp_path.rglob("last.ckpt"))
    assert torch.load(last, weights_only=False)["global_step"] == 3
    main(["fit", *_cli_overrides(tmp_path / "resumed", cache), "--trainer.max_steps", "5", "--ckpt_path", str(last)])
    assert torch.load(next((tmp_path / "resumed").rglob("last.ckpt")), weights_only=False)["global_step"] == 5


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
    last = next(tmp_path.rglob("last.ckpt"))
    assert torch.load(last, weights_only=False)["global_step"] == 2
    # Export gives the filter network of the fine-tuned pipeline.
    with pytest.raises(SystemExit) as done:
        main(["export", str(last), str(tmp_path / "fn.pt")])
    assert done.value.code == 0
    fn = FNFilter(pretrained=tmp_path / "fn.pt")
    trained = torch.load(last, weights_only=True)["state_dict"]
    assert fn.side_info == ("ratio", "mutual") and fn.model.config["channels"] == 16
    for key, value in fn.model.state_dict().items():
        torch.testing.assert_close(value, trained[f"pipeline.fn_filter.model.{key}"], rtol=0, atol=0)
    # A checkpoint without the stored config (older runs) is rebuilt from its hyper-parameters.
    older = torch.load(last, weights_only=True)
    del older["net_config"], older["filter_side_info"]
    torch.save(older, tmp_path / "older.ckpt")
    export_lightning_checkpoint(tmp_path / "older.ckpt", tmp_path / "older.pt")
    rebuilt = FNFilter(pretrained=tmp_path / "older.pt")
    assert rebuilt.side_info == fn.side_info and rebuilt.model.config == fn.model.config
    for a, b in zip(rebuilt.model.state_dict().values(), fn.model.state_dict().values()):
        assert torch.equal(a, b)


def test_fit_writes_checkpoints_atomically(tmp_path, cache, monkeypatch):
    from kornia_fn_training.resumable import AtomicCheckpointIO

    saved, real_save = [], AtomicCheckpointIO.save_checkpoint

    def spy(self, checkpoint, path, storage_options=None):
        saved.append(Path(path).name)
        real_save(self, checkpoint, path, storage_options)

    monkeypatch.setattr(AtomicCheckpointIO, "save_checkpoint", spy)
    main(["fit", *_cli_overrides(tmp_path, cache), "--trainer.max_steps", "2"])
    assert "last.ckpt" in saved
    last = next(tmp_path.rglob("last.ckpt"))
    before = last.read_bytes()

    def failing_save(content, path):
        Path(path).write_bytes(b"half a checkpoint")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", failing_save)
    with pytest.raises(OSError, match="disk full"):
        real_save(AtomicCheckpointIO(), {"global_step": 3}, last)
    assert last.read_bytes() == before and not list(last.parent.glob(".*partial*"))


def _fit_process(folder: Path, cache: Path, max_steps: int, *extra: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    command = [sys.executable, "-m", "kornia_fn.tools.cli", "fit", *_cli_overrides(folder, cache),
               "--trainer.max_steps", str(max_steps), *extra]
    return subprocess.Popen(command, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _finished(process: subprocess.Popen) -> None:
    _, err = process.communicate(timeout=300)
    assert process.returncode == 0, err[-3000:]


def _net_weights(folder: Path) -> dict[str, torch.Tensor]:
    state = torch.load(next(folder.rglob("last.ckpt")), weights_only=True)["state_dict"]
    return {k: v for k, v in state.items() if k.startswith("net.")}


def test_kill_9_loses_only_the_steps_since_the_last_checkpoint(tmp_path, cache):
    """``kill -9`` during ``kornia-fn fit``, then ``--ckpt_path .../last.ckpt``: the run ends as if never killed."""
    import signal
    import time

    steps = 40
    full = _fit_process(tmp_path / "full", cache, steps)
    killed = _fit_process(tmp_path / "killed", cache, steps)
    deadline = time.monotonic() + 240
    while not list((tmp_path / "killed").rglob("last.ckpt")):
        assert killed.poll() is None and time.monotonic() < deadline, "the run ended before it could be killed"
        time.sleep(0.01)
    time.sleep(0.3)  # into the next steps, perhaps mid-write of the next checkpoint
    assert killed.poll() is None, "the run ended before it could be killed"
    os.kill(killed.pid, signal.SIGKILL)
    killed.wait()
    assert killed.returncode == -signal.SIGKILL
    last = next((tmp_path / "killed").rglob("last.ckpt"))
    kept_step = torch.load(last, weights_only=True)["global_step"]  # whole: it loads
    assert 1 <= kept_step < steps
    _finished(_fit_process(tmp_path / "resumed", cache, steps, "--ckpt_path", str(last)))
    _finished(full)
    assert torch.load(next((tmp_path / "resumed").rglob("last.ckpt")), weights_only=True)["global_step"] == steps
    resumed, uninterrupted = _net_weights(tmp_path / "resumed"), _net_weights(tmp_path / "full")
    assert resumed.keys() == uninterrupted.keys()
    for key in resumed:
        torch.testing.assert_close(resumed[key], uninterrupted[key], atol=1e-6, rtol=0)


def test_export_lightning_checkpoint_takes_str_paths_and_names_a_missing_file(tmp_path):
    from kornia_fn_training.export_weights import export_lightning_checkpoint

    with pytest.raises(FileNotFoundError, match=r"a\.ckpt"):
        export_lightning_checkpoint(str(tmp_path / "a.ckpt"), str(tmp_path / "b.pt"))
    assert not (tmp_path / "b.pt").exists()


def test_export_refuses_to_write_over_the_checkpoint_it_reads(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    checkpoint = run / "last.ckpt"
    torch.save({"state_dict": {"net.w": torch.ones(1)}, "net_config": {}}, checkpoint)
    before = checkpoint.read_bytes()
    (tmp_path / "link.ckpt").symlink_to(checkpoint)
    for output in (checkpoint, run / "." / "last.ckpt", tmp_path / "link.ckpt"):
        with pytest.raises(OutputPathError, match=r"is the input .*last\.ckpt"):
            export_lightning_checkpoint(checkpoint, output, overwrite=True)
        with pytest.raises(SystemExit, match=r"kornia-fn export: .* is the input .*give another output path"):
            main(["export", str(checkpoint), str(output), "--overwrite"])
    assert checkpoint.read_bytes() == before and (tmp_path / "link.ckpt").is_symlink()


def test_export_refuses_a_diverged_checkpoint_and_names_the_weights(tmp_path):
    module = FNNetModule(tiny_net())
    state = module.state_dict()
    key = next(name for name in state if name.endswith("running_var"))
    state[key] = torch.full_like(state[key], float("inf"))
    checkpoint = tmp_path / "diverged.ckpt"
    torch.save({"state_dict": state, "net_config": dict(module.net.config), "hyper_parameters": dict(module.hparams),
                "pytorch-lightning_version": L.__version__}, checkpoint)
    with pytest.raises(InputError, match=rf"diverged\.ckpt: NaN or inf in \[{key[len('net.'):]!r}\]"):
        export_lightning_checkpoint(checkpoint, tmp_path / "fn.pt")
    assert not (tmp_path / "fn.pt").exists()


def test_init_weights_start_from_the_shipped_network_and_refuse_another_shape() -> None:
    from kornia_fn.pretrained import load_checkpoint

    shipped, _ = load_checkpoint("any")
    module = FNNetModule(net=FNNet(**dict(shipped.config)), side_info=[], init_weights="any")
    for name, value in shipped.state_dict().items():
        torch.testing.assert_close(module.net.state_dict()[name], value, rtol=0, atol=0)
    with pytest.raises(ValueError, match=r"channels: 64 there, 32 here"):
        FNNetModule(net=FNNet(**{**dict(shipped.config), "channels": 32}), side_info=[], init_weights="any")
    with pytest.raises(ValueError, match=r"side_info: \[\] there, \['ratios', 'mutuals'\] here"):
        FNNetModule(net=FNNet(**{**dict(shipped.config), "side_channels": 2}), init_weights="any")
    sift, _ = load_checkpoint("sift")  # its side inputs are FNFilter's names, the data's are the files' names
    module = FNNetModule(net=FNNet(**dict(sift.config)), side_info=["ratios", "mutuals"], init_weights="sift")
    for name, value in sift.state_dict().items():
        torch.testing.assert_close(module.net.state_dict()[name], value, rtol=0, atol=0)
    with pytest.raises(ValueError, match=r"side_info: \['ratios', 'mutuals'\] there, \['mutuals', 'ratios'\] here"):
        FNNetModule(net=FNNet(**dict(sift.config)), side_info=["mutuals", "ratios"], init_weights="sift")


def test_a_fit_that_fails_before_its_first_step_leaves_no_run_folder(tmp_path, capsys):
    """Issue #32: missing YFCC files left runs/yfcc/lightning_logs/version_N/ behind; a folder that was there stays."""
    kept = tmp_path / "kept"
    kept.mkdir()
    (kept / "mine.txt").write_text("mine")
    for runs in (tmp_path / "runs" / "yfcc", kept):
        with pytest.raises(SystemExit) as exit_:
            main(["fit", "-c", "yfcc", "--data.init_args.root", str(tmp_path / "no_data"),
                  "--trainer.default_root_dir", str(runs), "--trainer.logger.init_args.save_dir", str(runs),
                  "--trainer.accelerator", "cpu"])
        assert exit_.value.code == 2 and "no_data" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()
    assert sorted(path.name for path in kept.iterdir()) == ["mine.txt"]


def _norm_statistics(module) -> dict[str, torch.Tensor]:
    return {name: value.clone() for name, value in module.net.state_dict().items() if "running_" in name}


@pytest.mark.parametrize("freeze", [False, True])
def test_freeze_norm_statistics_keeps_the_running_statistics_and_trains_the_rest(tmp_path, cache, freeze):
    torch.manual_seed(0)
    dm = SyntheticDataModule(cache_dir=str(cache), roll_probability=0.5, **TINY_DATA)
    dm.prepare_data()
    module = FNNetModule(tiny_net(), FNNetLoss(essential_warmup_steps=0), lr=3e-3, freeze_norm_statistics=freeze)
    statistics, weights = _norm_statistics(module), {k: v.clone() for k, v in module.net.named_parameters()}
    _trainer(tmp_path, 3).fit(module, datamodule=dm)
    after = _norm_statistics(module)
    assert statistics and set(after) == set(statistics)
    moved = [name for name in statistics if not torch.equal(after[name], statistics[name])]
    assert (not moved) if freeze else (len(moved) == len(statistics)), moved
    assert any(not torch.equal(p, weights[k]) for k, p in module.net.named_parameters())
    assert module.train().net.stages[0].level2[0].shrinkage.training is not freeze  # a later train() keeps it



class _WorseEachValidation(FNNetModule):
    def on_validation_epoch_end(self):
        super().on_validation_epoch_end()
        self.log("val/worse", -float(self.global_step))


class _RecordLastCheckpoint(L.Callback):
    """The step of ``last.ckpt`` seen at the start of each training step."""

    def __init__(self, folder: Path):
        self.folder, self.seen = folder, {}

    def on_train_batch_start(self, trainer, module, batch, batch_idx):
        if (self.folder / "last.ckpt").is_file():
            self.seen[trainer.global_step] = torch.load(self.folder / "last.ckpt", weights_only=False)["global_step"]


def test_last_checkpoint_is_the_last_validation_whatever_the_monitored_metric(tmp_path, cache):
    from kornia_fn_training.cli import keep_last_checkpoints_current

    # A metric worse at each validation: Lightning alone writes last.ckpt only with the first top-k checkpoint.
    checkpoint = L.pytorch.callbacks.ModelCheckpoint(dirpath=tmp_path / "ckpt", monitor="val/worse", mode="max",
                                                     save_last=True)
    record = _RecordLastCheckpoint(tmp_path / "ckpt")
    trainer = L.Trainer(accelerator="cpu", max_steps=7, val_check_interval=2, check_val_every_n_epoch=None,
                        logger=False, enable_progress_bar=False, enable_model_summary=False, default_root_dir=tmp_path,
                        callbacks=[checkpoint, record], use_distributed_sampler=False)
    keep_last_checkpoints_current(trainer)
    trainer.fit(_WorseEachValidation(tiny_net()), datamodule=SyntheticDataModule(cache_dir=str(cache), **TINY_DATA))
    assert record.seen == {2: 2, 3: 2, 4: 4, 5: 4, 6: 6}  # Lightning alone: 2 throughout
    assert sorted(path.name for path in (tmp_path / "ckpt").iterdir()) == ["epoch=0-step=2.ckpt", "last.ckpt"]


def test_resuming_another_network_or_a_bad_learning_rate_is_one_line(tmp_path, cache, capsys):
    main(["fit", *_cli_overrides(tmp_path, cache), "--trainer.max_steps", "1"])
    last = next(tmp_path.rglob("last.ckpt"))
    capsys.readouterr()
    with pytest.raises(SystemExit) as done:
        main(["fit", *_cli_overrides(tmp_path, cache), "--model.init_args.net.init_args.channels", "8",
              "--ckpt_path", str(last)])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert done.value.code == 2 and err.startswith("kornia-fn fit: --ckpt_path holds another network than the config")
    assert "size mismatch" in err and len(err) < 700
    with pytest.raises(SystemExit) as done:
        main(["fit", *_cli_overrides(tmp_path, cache), "--model.init_args.lr", "-1"])
    assert capsys.readouterr().err.strip().splitlines()[-1] == \
        "kornia-fn fit: error: FNNetModule: lr must be a positive finite learning rate, got -1.0"


def test_a_resume_takes_the_command_lines_settings_not_the_checkpoints(tmp_path, cache, capsys):
    main(["fit", *_cli_overrides(tmp_path / "a", cache), "--trainer.max_steps", "1"])
    last = next((tmp_path / "a").rglob("last.ckpt"))
    with pytest.warns(UserWarning, match="the checkpoint's learning rate 0.003 replaced by the config's lr 0.001"):
        main(["fit", *_cli_overrides(tmp_path / "b", cache), "--trainer.max_steps", "2", "--model.init_args.lr",
              "0.001", "--model.init_args.test_robust", "[ransac]", "--ckpt_path", str(last)])
    resumed = torch.load(next((tmp_path / "b").rglob("last.ckpt")), weights_only=False)
    assert resumed["global_step"] == 2 and resumed["hyper_parameters"]["lr"] == 0.001
    assert resumed["hyper_parameters"]["test_robust"] == ["ransac"]
    assert resumed["optimizer_states"][0]["param_groups"][0]["lr"] == 0.001
