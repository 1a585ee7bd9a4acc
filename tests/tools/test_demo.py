"""``kornia-fn demo``: its JSON on stdout, its progress on stderr (a line per stage), nothing on stderr with --quiet."""

from __future__ import annotations

import json

import pytest

from kornia_fn.tools.demo import main

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_demo_prints_results_and_progress(capsys) -> None:
    assert main(["--pairs", "1", "--correspondences", "200"]) == 0
    captured = capsys.readouterr()
    row, summary = captured.out.split("\n", 1)
    assert json.loads(row)["matches"] == 200
    summary = json.loads(summary)
    assert summary["weights"].endswith("fn_net_any.pt")
    for method in ("fn_net", "fn_net+ransac", "ransac_all_matches"):  # rounded as the shares, not 5.514213562
        assert all(round(value, 2) == value for value in summary[method].values()), summary[method]
    stages = [line for line in captured.err.splitlines() if line.startswith("kornia-fn demo: [")]
    assert [line.split("] ", 1)[1].split(" ")[0] for line in stages] == ["loading", "generating", "FNFilter,"]
    assert "1/1" in captured.err  # the bar (or the plain counter) over the pairs


def test_demo_quiet_prints_no_progress(capsys) -> None:
    assert main(["--pairs", "1", "--correspondences", "200", "--quiet"]) == 0
    captured = capsys.readouterr()
    assert captured.err == "" and len(captured.out.splitlines()) > 1


@pytest.mark.parametrize("tool", ["demo", "generate"])
def test_a_negative_seed_is_a_usage_error(tool: str, tmp_path, capsys) -> None:
    from kornia_fn.tools import generate

    run = main if tool == "demo" else generate.main
    argv = ["--seed", "-1"] if tool == "demo" else [str(tmp_path / "g.hdf5"), "--pairs", "1", "--seed", "-1"]
    with pytest.raises(SystemExit) as usage:
        run(argv)
    assert usage.value.code == 2 and "argument --seed: must be at least 0, got -1" in capsys.readouterr().err
    assert not (tmp_path / "g.hdf5").exists()


@pytest.mark.parametrize("raised", [MemoryError, KeyboardInterrupt])
def test_generate_out_of_memory_or_interrupted_is_one_line_and_keeps_the_file(raised, tmp_path, monkeypatch,
                                                                              capsys) -> None:
    import kornia_fn.data.synthetic as synthetic
    from kornia_fn.tools import generate

    def fails(*args, **kwargs):
        raise raised()

    monkeypatch.setattr(synthetic, "generate_synthetic_split", fails)
    path = tmp_path / "g.hdf5"
    path.write_text("the user's")
    argv = [str(path), "--pairs", "1", "--overwrite"]
    if raised is MemoryError:
        with pytest.raises(SystemExit, match=r"not enough memory for pairs of 2,000 correspondences.*was not written"):
            generate.main(argv + ["--correspondences", "2000"])
    else:
        assert generate.main(argv) == 130
        assert "interrupted" in capsys.readouterr().err
    assert path.read_text() == "the user's"


def test_sigterm_ends_a_tool_with_its_clean_up_and_keeps_the_file(tmp_path) -> None:
    """``kill`` (SIGTERM) mid-write: the atomic write's clean-up runs (no ``.partial`` file left), the file that was
    there is kept, and the exit status is 128 + 15."""
    import os
    import signal
    import subprocess
    import sys
    import time

    path = tmp_path / "g.hdf5"
    path.write_text("the user's")
    script = "import sys; from kornia_fn.tools.cli import main; sys.argv[0] = 'kornia-fn'; main()"
    process = subprocess.Popen([sys.executable, "-c", script, "generate", str(path), "--pairs", "100000",
                                "--overwrite"], stderr=subprocess.PIPE, env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        deadline = time.monotonic() + 120
        while not list(tmp_path.glob("*.partial*")) and time.monotonic() < deadline and process.poll() is None:
            time.sleep(0.05)
        assert list(tmp_path.glob("*.partial*")), "the write never started"
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=60) == 128 + signal.SIGTERM
    finally:
        process.kill()
    assert path.read_text() == "the user's" and sorted(p.name for p in tmp_path.iterdir()) == ["g.hdf5"]
