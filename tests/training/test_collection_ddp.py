"""``kornia-fn match --images ... --devices 2 --strategy ddp`` on two CPU processes (gloo): a ``kill -9`` of a rank in
the middle, a rerun that merges its part files and does only the missing pairs, and a merged results file equal
(up to order and timings) to that of one process.

Run as ``python -m tests.training.test_collection_ddp ARGS`` this file is ``kornia-fn match ARGS``, with a rank
that kills itself (SIGKILL) after its first batch when ``KILL_RANK`` is set: Lightning starts the other rank with
the same command, so both carry the hook.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
MODULE = ".".join(Path(__file__).resolve().relative_to(ROOT).with_suffix("").parts)
TEMPLE = ROOT / "tests" / "data" / "temple"
VIEWS = [f"templeSR{index:04d}.jpg" for index in (1, 2, 3, 4)]  # 6 pairs
SMALL = ["--max-size", "240", "--num-features", "150", "--no-progress", "--batch-size", "1"]


def _kill_after_first_batch(rank: int) -> None:
    from kornia_fn_training.collection import CollectionModule

    step = CollectionModule.predict_step

    def predict_step(self, batch, batch_idx):
        step(self, batch, batch_idx)
        if self.trainer.global_rank == rank:
            os.kill(os.getpid(), signal.SIGKILL)

    CollectionModule.predict_step = predict_step


def _without_timings(path: Path) -> tuple[dict, list[dict]]:
    header, *records = [json.loads(line) for line in path.read_text().splitlines()]
    for record in records:
        record.pop("timings")
    return header, sorted(records, key=lambda record: (record["name0"], record["name1"]))


def _match_ddp(argv: list[str], **env: str) -> subprocess.CompletedProcess:
    environment = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1", **env)
    command = [sys.executable, "-m", MODULE, *argv, "--devices", "2", "--strategy", "ddp", "--accelerator", "cpu"]
    return subprocess.run(command, cwd=ROOT, env=environment, capture_output=True, text=True, timeout=600)


@pytest.mark.usefixtures("one_torch_thread")
def test_two_processes_killed_and_resumed_equal_one_process(tmp_path, tiny_checkpoints, capsys) -> None:
    from kornia_fn.collection import ResultsFile
    from kornia_fn.tools.match import MatchError, main

    images = tmp_path / "images"
    images.mkdir()
    for name in VIEWS:
        (images / name).symlink_to(TEMPLE / name)
    common = ["--images", str(images), "--exhaustive", "--calib", str(TEMPLE / "templeSR_par.txt"),
              "--pretrained", str(tiny_checkpoints()), *SMALL]
    alone = tmp_path / "alone.jsonl"
    assert main([*common, "--results", str(alone)]) == 0

    spread = tmp_path / "spread.jsonl"
    parts = tmp_path / "spread.jsonl.parts"
    killed = _match_ddp([*common, "--results", str(spread)], KILL_RANK="1")
    assert killed.returncode != 0, killed.stderr[-3000:]
    # Rank 1 recorded its first pair and died; rank 0 recorded what it could before Lightning ended it.
    records = {}
    for part in sorted(parts.glob("rank-*.jsonl")):
        with ResultsFile(part, json.loads(spread.read_text().splitlines()[0])["settings"]) as opened:
            records[part.name] = len(opened.done)
    assert records.get("rank-1.jsonl") == 1 and sum(records.values()) < 6, (records, killed.stderr[-3000:])
    assert len(spread.read_text().splitlines()) == 1  # only the header: nothing merged yet
    kept = sum(records.values())

    resumed = _match_ddp([*common, "--results", str(spread)])
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "Initializing distributed: GLOBAL_RANK: 1, MEMBER: 2/2" in resumed.stderr
    assert f"merged {kept} record(s)" in resumed.stderr
    assert f"holds {kept} of the 6 pairs already: skipping them, {6 - kept} to go" in resumed.stderr
    assert re.search(rf"pairs\s+6\n\s+done\s+{6 - kept}\n\s+skipped\s+{kept} \(.*\n\s+failed\s+0", resumed.stderr)
    assert not parts.exists()  # merged and removed
    header_alone, records_alone = _without_timings(alone)
    header_spread, records_spread = _without_timings(spread)
    assert header_spread["settings"] == header_alone["settings"]
    assert len(records_alone) == 6 and records_spread == records_alone  # each pair once, every value equal
    assert any(record["num_inliers"] > 0 for record in records_alone)

    # Through the Trainer on one process: a finished file is skipped whole, one of other settings is refused.
    finished = spread.read_text()
    single = ["--devices", "1", "--accelerator", "cpu"]
    capsys.readouterr()
    assert main([*common, "--results", str(spread), *single]) == 0
    assert "holds 6 of the 6 pairs already: skipping them, 0 to go" in capsys.readouterr().err
    assert spread.read_text() == finished and not parts.exists()
    with pytest.raises(MatchError, match=r"holds results of other settings \(num_features: 150 in the file, 100 now"):
        main([*common, "--results", str(spread), *single, "--num-features", "100"])
    assert spread.read_text() == finished


def test_without_lightning_the_options_say_what_to_install(tmp_path, monkeypatch) -> None:
    from kornia_fn.tools.match import MatchError, main

    for name in ("lightning", "kornia_fn_training.collection"):
        monkeypatch.setitem(sys.modules, name, None)  # what an import meets where the train extra is missing
    (tmp_path / "pairs.txt").write_text(f"{VIEWS[0]} {VIEWS[1]}\n")
    with pytest.raises(MatchError, match=r"--devices .* pip install 'kornia-fn\[train\]'"):
        main(["--images", str(TEMPLE), "--pairs", str(tmp_path / "pairs.txt"), "--results", str(tmp_path / "r.jsonl"),
              "--pretrained", "false", "--devices", "2"])
    assert not (tmp_path / "r.jsonl").exists()


if __name__ == "__main__":
    from kornia_fn.tools.match import main

    if "KILL_RANK" in os.environ:
        _kill_after_first_batch(int(os.environ["KILL_RANK"]))
    sys.exit(main(sys.argv[1:]))
