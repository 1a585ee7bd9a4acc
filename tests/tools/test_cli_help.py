"""What a new user meets on the command line: --version, the help texts (defaults shown by the formatter, no reST),
one vocabulary for the weights (--pretrained), and the hints for the usual mistakes (#19)."""

from __future__ import annotations

import builtins
import json
import re
from pathlib import Path

import pytest

import kornia_fn
from kornia_fn.tools.cli import TOOLS, main as cli_main
from conftest import TEMPLE, temple_image

IMG0, IMG1 = TEMPLE / temple_image(1), TEMPLE / temple_image(2)


def _help(tool: str, capsys) -> str:
    with pytest.raises(SystemExit) as done:
        cli_main([tool, "--help"])
    assert done.value.code == 0
    return capsys.readouterr().out


def test_version(capsys) -> None:
    cli_main(["--version"])
    assert capsys.readouterr().out == f"kornia-fn {kornia_fn.__version__}\n"
    cli_main(["--help"])
    assert "kornia-fn --version" in capsys.readouterr().out


@pytest.mark.parametrize("tool", sorted(TOOLS))
def test_help_has_no_rest_markup_and_shows_the_defaults(tool: str, capsys) -> None:
    if tool == "export":
        pytest.importorskip("lightning")
    text = _help(tool, capsys)
    assert not re.search(r"``|:(mod|func|class|data|meth):`|^\s*\.\. ", text, re.MULTILINE), text
    assert "(default " not in text  # hand-written defaults, beside the formatter's "(default: ...)"
    expected = {"evaluate": ["(default: ratio-poselib,ratio-mutual-poselib,poselib,usac,magsac,ransac,eight-point)", "(default: poselib,usac)",
                             "(default: strong)", "(default: 8)", "(default: runs/evaluate)"],
                "export-net": ["(default: onnx)", "(default: 64)", "(default: any)"],
                "match": ["(default: opencv-sift)", "(default: 2000)", "(default: auto)",
                          "(default: essential)"],
                "demo": ["(default: 8)", "(default: 2000)", "(default: any)"]}.get(tool, [])
    flat = re.sub(r"(?<=\w-) ", "", re.sub(r"\s+", " ", text))  # argparse wraps at hyphens: "ratio-\nposelib"
    for default in expected:
        assert default in flat, (tool, default)


def test_plain_text_strips_rest_from_docstrings() -> None:
    from kornia_fn.tools import plain_text

    text = ".. note:: hidden\nuses :func:`~kornia_fn.ransac.guided_ransac`, :mod:`kornia_fn.atomic` and ``--post``\n"
    assert plain_text(text) == "uses kornia_fn.ransac.guided_ransac, kornia_fn.atomic and --post\n"


def test_spaced_intrinsics_get_the_comma_hint(capsys) -> None:
    from kornia_fn.tools.match import main

    for argv in ([str(IMG0), str(IMG1), "--K0", "1520", "1520", "302", "246"],
                 ["--K1", "1520.5", "1520", "302", "246", str(IMG0), str(IMG1)]):
        with pytest.raises(SystemExit) as done:
            main(argv)
        assert done.value.code == 2
        assert re.search(r"--K[01] takes fx,fy,cx,cy with commas and no spaces, e\.g\. --K[01] 1520,1520,302,246",
                         capsys.readouterr().err)


def test_calib_given_a_colmap_file_says_pass_the_folder(tmp_path: Path) -> None:
    from kornia_fn.tools.match import main

    model = tmp_path / "sparse"
    model.mkdir()
    (model / "cameras.txt").write_text("")
    (model / "images.txt").write_text("")
    with pytest.raises(SystemExit, match=rf"images\.txt is a file of a COLMAP model: pass the model's folder, "
                                         rf"{re.escape(str(model))}"):
        main([str(IMG0), str(IMG1), "--calib", str(model / "images.txt")])


def test_export_net_takes_pretrained_and_the_deprecated_positional(tmp_path: Path, tiny_checkpoints, capsys) -> None:
    from kornia_fn.tools.export_net import main

    checkpoint = tiny_checkpoints(("ratio", "mutual"))
    out = tmp_path / "net.pt"
    assert main([str(out), "--pretrained", str(checkpoint), "--format", "torchscript"]) == 0
    assert json.loads(capsys.readouterr().out)["side_info"] == ["ratio", "mutual"]
    legacy = tmp_path / "legacy.pt"
    with pytest.warns(FutureWarning, match="export-net WEIGHTS OUTPUT is deprecated"):
        assert main([str(checkpoint), str(legacy), "--format", "torchscript"]) == 0
    assert json.loads(capsys.readouterr().out)["side_info"] == ["ratio", "mutual"]
    with pytest.raises(SystemExit) as done:
        main([str(checkpoint), str(legacy), "--pretrained", "any"])
    assert done.value.code == 2 and "give the weights once" in capsys.readouterr().err


@pytest.fixture(scope="module")
def small_file(tmp_path_factory) -> Path:
    from kornia_fn.data.synthetic import SyntheticConfig, generate_synthetic_split

    path = tmp_path_factory.mktemp("eval") / "small.hdf5"
    generate_synthetic_split(path, 2, SyntheticConfig(num_correspondences=100), seed=3, progress=False)
    return path


def test_evaluate_takes_pretrained_named_by_the_file(tmp_path: Path, small_file: Path, tiny_checkpoints,
                                                    capsys) -> None:
    from kornia_fn.tools.evaluate import main

    checkpoint = tiny_checkpoints(("ratio", "mutual"))
    assert main([str(small_file), "--pretrained", str(checkpoint), "--baselines", "", "--post", "",
                 "--out", str(tmp_path / "a")]) == 0
    assert set(json.loads((tmp_path / "a" / "results.json").read_text())) >= {"tiny", "tiny+guided"}
    with pytest.raises(SystemExit) as done:
        main([str(small_file), "--pretrained", str(checkpoint), "--checkpoint", f"tiny={checkpoint}",
              "--out", str(tmp_path / "b")])
    assert done.value.code == 2 and "two checkpoints named 'tiny'" in capsys.readouterr().err


def test_evaluate_without_poselib_says_so_before_any_work(tmp_path: Path, small_file: Path, monkeypatch) -> None:
    from kornia_fn.tools import evaluate

    real_import = builtins.__import__

    def no_poselib(name, *args, **kwargs):
        if name == "poselib":
            raise ImportError("No module named 'poselib'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_poselib)
    monkeypatch.setattr(evaluate, "evaluate_file", lambda *a, **k: pytest.fail("evaluated without poselib"))
    with pytest.raises(SystemExit, match=r"method 'poselib' needs the `poselib` package \(pip install "
                                         r"'kornia-fn\[robust\]'\), or leave it out of --baselines and --post"):
        evaluate.main([str(small_file), "--out", str(tmp_path / "c")])


def test_json_summaries_are_in_percent_and_say_so(tmp_path: Path, small_file: Path, capsys) -> None:
    """One unit everywhere: the tables print percent, and so do the JSON files, labelled (``units``)."""
    from kornia_fn.tools import PERCENT_UNITS
    from kornia_fn.tools.evaluate import evaluate_file, main

    fractions = evaluate_file(small_file, {}, baselines=("ransac",), post=(), progress=False)["ransac"]
    assert main([str(small_file), "--baselines", "ransac", "--post", "", "--out", str(tmp_path / "e")]) == 0
    table = capsys.readouterr().out
    written = json.loads((tmp_path / "e" / "results.json").read_text())["ransac"]
    assert written["units"] == PERCENT_UNITS and "percent" in PERCENT_UNITS
    for key in ("mAP@5", "AUC@20", "acc@10", "failure_rate"):
        assert written[key] == pytest.approx(100 * fractions[key], abs=1e-3), key
    assert written["median_error"] == pytest.approx(fractions["median_error"])  # degrees stay degrees
    assert f"| {100 * fractions['mAP@5']:.2f} |" in table


def test_demo_summary_is_in_percent(capsys) -> None:
    from kornia_fn.tools import PERCENT_UNITS
    from kornia_fn.tools.demo import main

    assert main(["--pairs", "2", "--correspondences", "200", "--quiet", "--device", "cpu"]) == 0
    summary = json.loads(capsys.readouterr().out.split("\n", 2)[2])
    assert summary["units"] == PERCENT_UNITS
    for method in ("fn_net", "fn_net+ransac", "ransac_all_matches"):
        assert summary[method]["mAP@5"] in (0.0, 50.0, 100.0)  # 2 pairs: a share of 0, 1 or 2 of them, in percent


def test_an_unknown_subcommand_is_a_usage_error(capsys) -> None:
    with pytest.raises(SystemExit) as usage:
        cli_main(["labl"])
    err = capsys.readouterr().err
    assert usage.value.code == 2 and "unknown subcommand 'labl'" in err and "label" in err


def test_the_console_script_skips_the_last_collections_and_a_caller_keeps_them(monkeypatch, capsys) -> None:
    """The console script freezes what is alive when its tool returns (the interpreter's collections at exit walk
    torch's objects for half a second), also after an error; a caller of ``main(argv)`` keeps its collections."""
    import gc
    import signal
    import sys

    frozen = []
    monkeypatch.setattr(gc, "freeze", lambda: frozen.append(True))
    handler = signal.getsignal(signal.SIGTERM)
    try:
        monkeypatch.setattr(sys, "argv", ["kornia-fn", "demo", "--help"])
        with pytest.raises(SystemExit) as done:
            cli_main()
        assert done.value.code == 0 and frozen == [True]
        monkeypatch.setattr(sys, "argv", ["kornia-fn", "demo", "--pairs", "0"])
        with pytest.raises(SystemExit) as done:
            cli_main()
        assert done.value.code == 2 and frozen == [True, True]  # argparse's refusal passes through the freeze
    finally:
        signal.signal(signal.SIGTERM, handler)  # the console script's SIGTERM handler is not this process's
    with pytest.raises(SystemExit):
        cli_main(["demo", "--help"])
    assert frozen == [True, True]
    capsys.readouterr()
