"""DDP on two CPU processes (gloo): the training loader shards itself, validation and test share the pairs out
(each pair once) and gather the per-pair records, and the metrics equal those of one process to the last digit."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import lightning as L
import pytest
import torch

from kornia_fn.errors import InputError
from kornia_fn_training.data import ShardedBatchSampler, SyntheticDataModule

ROOT = Path(__file__).resolve().parents[2]
TINY_CONFIG = ROOT / "training" / "configs" / "tiny.yaml"
#: This file as a module of the checkout, so that the processes Lightning launches can import WriteMetrics.
MODULE = ".".join(Path(__file__).resolve().relative_to(ROOT).with_suffix("").parts)
#: 8 val pairs in batches of 3: one process gets two batches (5 pairs), the other one (3 pairs). The test runs use
#: the first 3 test pairs: one batch, which both processes evaluate (one as a repeat, counted once).
BATCH = 3


class WriteMetrics(L.Callback):
    """Writes what every process logged and which pairs it evaluated, per stage, to ``folder/STAGE-rankR.json``."""

    def __init__(self, folder: str) -> None:
        self.folder = Path(folder)
        self.indices: list[int] = []

    def _record(self, trainer: L.Trainer, batch: dict) -> None:
        if not trainer.sanity_checking:
            self.indices += batch["index"].tolist()

    def on_validation_batch_start(self, trainer, module, batch, batch_idx, dataloader_idx=0) -> None:
        self._record(trainer, batch)

    def on_test_batch_start(self, trainer, module, batch, batch_idx, dataloader_idx=0) -> None:
        self._record(trainer, batch)

    def _write(self, trainer: L.Trainer) -> None:
        if trainer.sanity_checking:
            return
        record = {"metrics": {key: float(value) for key, value in trainer.callback_metrics.items()},
                  "indices": self.indices}
        self.folder.mkdir(parents=True, exist_ok=True)
        (self.folder / f"{trainer.state.fn.value}-rank{trainer.global_rank}.json").write_text(json.dumps(record))
        self.indices = []

    def on_fit_end(self, trainer, module) -> None:
        best = trainer.checkpoint_callback.best_model_score
        (self.folder / f"best-rank{trainer.global_rank}.json").write_text(json.dumps(float(best)))

    def on_validation_end(self, trainer, module) -> None:
        self._write(trainer)

    def on_test_end(self, trainer, module) -> None:
        self._write(trainer)


def test_sharded_batches_are_the_one_process_batches_each_once():
    for num_items in range(0, 11):
        for batch_size in (1, 3, 4):
            alone = list(ShardedBatchSampler(num_items, batch_size, 0, 1))
            assert [i for b in alone for i in b] == list(range(num_items))
            assert all(len(b) == batch_size for b in alone[:-1])
            for world in (2, 3):
                shares = [list(ShardedBatchSampler(num_items, batch_size, rank, world)) for rank in range(world)]
                assert [len(share) for share in shares] == [len(ShardedBatchSampler(num_items, batch_size, rank,
                                                                                    world)) for rank in range(world)]
                owned = shares[: len(alone)]  # the processes with batches of their own
                assert sorted(b for share in owned for b in share) == alone
                for rank in range(len(alone), world):  # the others repeat one batch, so that none is empty
                    assert shares[rank] == ([alone[rank % len(alone)]] if alone else [])
    with pytest.raises(InputError, match="batch_size must be at least 1"):
        ShardedBatchSampler(4, 0)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    folder = tmp_path_factory.mktemp("synthetic")
    SyntheticDataModule(cache_dir=str(folder), train_pairs=24, val_pairs=8, test_pairs=8,
                        config={"num_correspondences": 128}, batch_size=4, progress=False).prepare_data()
    return folder


def _run(subcommand: str, folder: Path, cache: Path, devices: int, *extra: str) -> subprocess.Popen:
    """``kornia-fn SUBCOMMAND -c tiny.yaml`` on ``devices`` CPU processes (``ddp`` for two), one torch thread each."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    callback = {"class_path": f"{MODULE}.WriteMetrics", "init_args": {"folder": str(folder / "metrics")}}
    # the test's own callback lies outside the modules a config may name: lifted for this trusted config
    command = [sys.executable, "-m", "kornia_fn.tools.cli", subcommand, "--allow-any-class-path", "-c", str(TINY_CONFIG),
               "--data.init_args.cache_dir", str(cache), "--data.init_args.batch_size", str(BATCH),
               "--trainer.default_root_dir", str(folder), "--trainer.logger.init_args.save_dir", str(folder),
               f"--trainer.callbacks+={json.dumps(callback)}", "--trainer.accelerator", "cpu",
               "--trainer.devices", str(devices), "--trainer.strategy", "ddp" if devices > 1 else "auto", *extra]
    return subprocess.Popen(command, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _finished(process: subprocess.Popen) -> str:
    out, _ = process.communicate(timeout=600)
    assert process.returncode == 0, out[-3000:]
    return out


def _written(folder: Path, stage: str, rank: int) -> dict | float:
    return json.loads((folder / "metrics" / f"{stage}-rank{rank}.json").read_text())


def _val_metrics(record: dict) -> dict:
    return {key: value for key, value in record["metrics"].items() if key.startswith("val/")}


def test_ddp_metrics_equal_one_process_to_the_last_digit(tmp_path, cache):
    fit = _finished(_run("fit", tmp_path / "fit", cache, 2, "--trainer.max_steps", "3"))
    assert "Initializing distributed: GLOBAL_RANK: 1, MEMBER: 2/2" in fit
    assert "sync_dist=True" not in fit  # Lightning's warning that a metric is one process's own
    last = next((tmp_path / "fit").rglob("last.ckpt"))
    assert torch.load(last, weights_only=False)["global_step"] == 3
    # The weights of step 3 (last.ckpt): validated by the fit's two processes, by one process, and tested by one
    # and by two.
    runs = [_run(stage, tmp_path / f"{stage}{devices}", cache, devices, "--ckpt_path", str(last), *extra)
            for stage, devices, extra in (("validate", 1, ()), ("test", 1, ("--data.init_args.max_test_pairs", "3")),
                                          ("test", 2, ("--data.init_args.max_test_pairs", "3")))]
    for process in runs:
        _finished(process)
    fit_ranks = [_written(tmp_path / "fit", "fit", rank) for rank in (0, 1)]
    for rank in fit_ranks:  # the fit also logged its training losses, each process its own
        rank["metrics"] = {key: value for key, value in rank["metrics"].items() if key.startswith("val/")}
    compared = {"validate": (_written(tmp_path / "validate1", "validate", 0), fit_ranks),
                "test": (_written(tmp_path / "test1", "test", 0),
                         [_written(tmp_path / "test2", "test", rank) for rank in (0, 1)])}
    for stage, (alone, shares) in compared.items():
        if stage == "validate":
            assert alone["indices"] == list(range(8))
            assert sorted(shares[0]["indices"] + shares[1]["indices"]) == alone["indices"]  # each pair once
            assert sorted(len(share["indices"]) for share in shares) == [3, 5]
        else:
            assert alone["indices"] == shares[0]["indices"] == shares[1]["indices"] == [0, 1, 2]
        assert shares[0]["metrics"] == shares[1]["metrics"] == alone["metrics"]  # every key, every digit
        assert len(alone["metrics"]) >= 15
    # Both processes of the fit logged the same validation metrics, so their ModelCheckpoints agree.
    best = [_written(tmp_path / "fit", "best", rank) for rank in (0, 1)]
    assert best[0] == best[1] == fit_ranks[0]["metrics"]["val/mAP@20"]
    # Values that depend on every pair's errors, so the equalities above are not vacuous.
    tested = compared["test"][0]["metrics"]
    assert tested["test/ransac_median_error"] > 0 and tested["test/guided_median_error"] > 0
    assert 0 < tested["test/precision"] < 1 and fit_ranks[0]["metrics"]["val/median_error"] > 0
