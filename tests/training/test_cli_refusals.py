"""kornia-fn fit against a hostile user: runs that could never take a step, checkpoints that cannot resume, a new run
over an earlier one's files, a batch size changed on resume; each ends with one line or does the right thing."""

from __future__ import annotations

import hashlib
from pathlib import Path
from types import SimpleNamespace

import lightning as L
import pytest
import torch
from lightning.pytorch.callbacks import ModelCheckpoint

from kornia_fn import FNNet
from kornia_fn.data.oanet import CorruptPairError
from kornia_fn.errors import InputError
from kornia_fn.tools.cli import main
from kornia_fn_training.cli import _check_ckpt_path, _one_line, keep_last_checkpoints_current
from kornia_fn_training.data import OANetDataModule, SyntheticDataModule
from kornia_fn_training.module import MAX_BATCHES_WITHOUT_A_STEP, FNNetModule
from kornia_fn_training.resumable import ResumableDataLoader

ROOT = Path(__file__).resolve().parents[2]
TINY_CONFIG = ROOT / "training" / "configs" / "tiny.yaml"
TINY_DATA = dict(train_pairs=24, val_pairs=8, test_pairs=8, config={"num_correspondences": 128}, batch_size=4,
                 num_workers=0, progress=False)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    folder = tmp_path_factory.mktemp("synthetic")
    SyntheticDataModule(cache_dir=str(folder), **TINY_DATA).prepare_data()
    return folder


def _overrides(folder: Path, cache: Path) -> list[str]:
    return ["-c", str(TINY_CONFIG), "--data.init_args.cache_dir", str(cache), "--trainer.default_root_dir",
            str(folder), "--trainer.logger.init_args.save_dir", str(folder)]


def _last_line(capsys) -> str:
    return capsys.readouterr().err.strip().splitlines()[-1]


def _tiny_module() -> FNNetModule:
    return FNNetModule(FNNet(channels=16, clusters=8, depth=2, level2_blocks=1, side_channels=2))


@pytest.fixture(scope="module")
def checkpoint(cache, tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("run")
    main(["fit", *_overrides(folder, cache), "--trainer.max_steps", "1"])
    return next(folder.rglob("last.ckpt"))


def test_a_checkpoint_with_nan_weights_or_without_training_state_is_refused(checkpoint, tmp_path, cache,
                                                                           capsys) -> None:
    content = torch.load(checkpoint, weights_only=False)
    nan = {**content, "state_dict": {k: v * float("nan") if v.is_floating_point() else v
                                     for k, v in content["state_dict"].items()}}
    torch.save(nan, tmp_path / "nan.ckpt")
    with pytest.raises(SystemExit) as done:
        main(["fit", *_overrides(tmp_path / "a", cache), "--ckpt_path", str(tmp_path / "nan.ckpt")])
    assert done.value.code == 2 and "NaN or inf in its weights (net." in _last_line(capsys)
    weights_only = {k: v for k, v in content.items() if k not in ("optimizer_states", "loops")}
    torch.save(weights_only, tmp_path / "weights.ckpt")
    with pytest.raises(SystemExit) as done:
        main(["fit", *_overrides(tmp_path / "b", cache), "--ckpt_path", str(tmp_path / "weights.ckpt")])
    line = _last_line(capsys)
    assert done.value.code == 2 and "weights without the training state fit resumes (optimizer_states, loops" in line
    _check_ckpt_path(str(tmp_path / "weights.ckpt"), "test")  # testing needs the weights only
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_a_ckpt_path_in_a_config_file_gets_the_command_lines_checks(tmp_path, cache, capsys) -> None:
    (tmp_path / "last.yaml").write_text("ckpt_path: last\n")
    (tmp_path / "notes.ckpt").write_text("my notes")
    (tmp_path / "text.yaml").write_text(f"ckpt_path: {tmp_path / 'notes.ckpt'}\n")
    with pytest.raises(SystemExit) as done:
        main(["fit", *_overrides(tmp_path / "a", cache), "-c", str(tmp_path / "last.yaml")])
    assert done.value.code == 2 and "--ckpt_path last: Lightning looks for it" in _last_line(capsys)
    with pytest.raises(SystemExit) as done:
        main(["fit", *_overrides(tmp_path / "b", cache), "-c", str(tmp_path / "text.yaml")])
    line = _last_line(capsys)
    assert done.value.code == 2 and "notes.ckpt" in line and "weights_only" not in line
    assert (tmp_path / "notes.ckpt").read_text() == "my notes"


def test_a_new_run_never_writes_over_an_earlier_runs_files(tmp_path, cache, capsys) -> None:
    without_logger = [*_overrides(tmp_path, cache), "--trainer.logger", "false", "--trainer.max_steps", "1"]
    main(["fit", *without_logger])
    files = {path: hashlib.sha256(path.read_bytes()).hexdigest() for path in tmp_path.rglob("*") if path.is_file()}
    assert tmp_path / "config.yaml" in files and tmp_path / "checkpoints" / "last.ckpt" in files
    capsys.readouterr()
    with pytest.raises(SystemExit) as done:
        main(["fit", *without_logger, "--seed_everything", "5"])
    assert done.value.code == 2 and "holds an earlier run's config.yaml" in _last_line(capsys)
    assert {path: hashlib.sha256(path.read_bytes()).hexdigest()
            for path in tmp_path.rglob("*") if path.is_file()} == files


def test_a_user_checkpoint_setting_reaches_last_ckpt() -> None:
    trainer = L.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False,
                        callbacks=[ModelCheckpoint(monitor="val/mAP@20", save_last=True, save_weights_only=True,
                                                   enable_version_counter=True)])
    keep_last_checkpoints_current(trainer)
    last = [c for c in trainer.checkpoint_callbacks if c.filename == ModelCheckpoint.CHECKPOINT_NAME_LAST]
    assert len(last) == 1 and last[0].save_weights_only and last[0]._enable_version_counter


def test_val_check_interval_zero_is_one_line(tmp_path, cache, capsys) -> None:
    with pytest.raises(SystemExit) as done:
        main(["fit", *_overrides(tmp_path, cache), "--trainer.val_check_interval", "0"])
    assert done.value.code == 2 and "--trainer.val_check_interval must be > 0" in _last_line(capsys)


def test_batches_without_a_step_end_the_run_after_an_epoch() -> None:
    module = _tiny_module()
    module._trainer = SimpleNamespace(num_training_batches=3)
    module.training_step(None, 0)
    module.training_step(None, 1)
    with pytest.raises(InputError, match="3 batches in a row without a step"):
        module.training_step(None, 2)
    module = _tiny_module()  # no trainer (an iterable loader's epoch is unknown): the fixed bound
    for index in range(MAX_BATCHES_WITHOUT_A_STEP - 1):
        module.training_step(None, index)
    with pytest.raises(InputError, match="the training data gives nothing to learn from"):
        module.training_step(None, MAX_BATCHES_WITHOUT_A_STEP)


def test_a_split_of_only_skipped_pairs_is_named_not_the_metric() -> None:
    module = _tiny_module()
    module._trainer = SimpleNamespace(world_size=1, sanity_checking=True)
    assert module._log_evaluation("val") == {}  # the sanity check's two batches may be the corrupt ones
    module._trainer = SimpleNamespace(world_size=1, sanity_checking=False)
    with pytest.raises(InputError, match="every pair of the validation split was skipped as corrupt"):
        module._log_evaluation("val")


def test_a_corrupt_pair_in_a_loader_worker_is_one_line() -> None:
    from torch._utils import ExceptionWrapper

    try:
        raise CorruptPairError("train.hdf5", 3, "ys", "NaN in the labels")
    except CorruptPairError:
        wrapped = ExceptionWrapper(where="in DataLoader worker process 0")
    with pytest.raises(CorruptPairError) as raised:  # rebuilt as itself, not as a RuntimeError
        wrapped.reraise()
    assert _one_line("fit", raised.value) == "kornia-fn fit: train.hdf5: pair 3, key 'ys': NaN in the labels"


def test_a_resume_with_another_batch_size_neither_repeats_nor_skips_a_pair() -> None:
    data = list(range(24))
    first = ResumableDataLoader(data, batch_size=4, seed=3)
    seen = []
    for batch in first:
        seen += batch.tolist()
        if len(seen) == 12:
            break
    state = first.state_dict()
    resumed = ResumableDataLoader(data, batch_size=5, seed=3)
    resumed.load_state_dict(state)
    rest = [index for batch in resumed for index in batch.tolist()]
    assert sorted(seen + rest) == data  # each pair of the epoch once
    assert resumed.state_dict()["batches_delivered"] == 3 + 3  # ceil(12 / 5) before the resume, 3 batches of it


@pytest.mark.parametrize("knob, value, message", [
    ("batch_size", 0, "batch_size must be an integer >= 1"),
    ("num_correspondences", 3, "num_correspondences must be None (every correspondence) or an integer >= 8"),
])
def test_data_settings_are_checked_when_the_module_is_built(knob, value, message, tmp_path) -> None:
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        OANetDataModule(root=str(tmp_path), **{knob: value})


@pytest.mark.parametrize("fraction", [0, 2, -0.5])
def test_cheirality_top_fraction_is_checked(fraction) -> None:
    with pytest.raises(InputError, match="cheirality_top_fraction must be in"):
        FNNetModule(FNNet(channels=16, clusters=8, depth=2, level2_blocks=1, side_channels=2),
                    cheirality_top_fraction=fraction)


def test_predict_writes_its_predictions(checkpoint, tmp_path, cache, capsys) -> None:
    main(["predict", *_overrides(tmp_path, cache), "--ckpt_path", str(checkpoint)])
    written = next(tmp_path.rglob("predictions.pt"))
    assert f"8 pairs' logits and essential matrices in {written}" in capsys.readouterr().err
    predictions = torch.load(written, weights_only=True)
    assert predictions["index"].tolist() == list(range(8)) and predictions["E"].shape == (8, 3, 3)
    assert [len(row) for row in predictions["logits"]] == [128] * 8
    assert torch.isfinite(predictions["E"]).all()


def test_a_resume_names_the_earlier_best_where_it_is_better(tmp_path, cache, capsys) -> None:
    main(["fit", *_overrides(tmp_path / "a", cache), "--trainer.max_steps", "3"])
    last = next((tmp_path / "a").rglob("last.ckpt"))
    content = torch.load(last, weights_only=False)
    key = next(k for k in content["callbacks"] if "'monitor': 'val/mAP@20'" in k)
    content["callbacks"][key].update(best_model_score=torch.tensor(0.99),  # an earlier best no later step reaches
                                     best_model_path=str(tmp_path / "earlier" / "best-step=2.ckpt"))
    torch.save(content, tmp_path / "resume.ckpt")
    capsys.readouterr()
    main(["fit", *_overrides(tmp_path / "b", cache), "--trainer.max_steps", "6", "--ckpt_path",
          str(tmp_path / "resume.ckpt")])
    line = [text for text in capsys.readouterr().err.splitlines() if "the run's checkpoints" in text][-1]
    assert "val/mAP@20 0.99, of the run it resumed; this run's best: " in line
    assert content["callbacks"][key]["best_model_path"] in line
