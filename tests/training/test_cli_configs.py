"""The ``kornia-fn`` command: ``fit -c NAME`` finds the configs shipped inside the package, by name, beside paths;
the tools run without Lightning, and ``fit`` without the train extra says how to install it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from kornia_fn.tools.cli import TRAIN_EXTRA_MODULES, main
from kornia_fn_training.cli import CONFIG_DIR, resolve_config, shipped_configs

REPO = Path(__file__).resolve().parents[2]


def test_every_checkout_config_is_shipped_by_name() -> None:
    names = {path.stem for path in (REPO / "training" / "configs").glob("*.yaml")}
    assert {"synthetic", "yfcc", "shipped", "shipped_any", "finetune", "tiny", "quick"} <= names
    assert set(shipped_configs()) == names
    for name in names:
        for spelling in (name, f"{name}.yaml"):
            assert Path(resolve_config(spelling)) == CONFIG_DIR / f"{name}.yaml"


def test_paths_keep_working_and_win_over_names(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(REPO)
    assert resolve_config("training/configs/synthetic.yaml") == "training/configs/synthetic.yaml"
    own = tmp_path / "synthetic.yaml"
    own.write_text("seed_everything: 1\n")
    monkeypatch.chdir(tmp_path)
    assert resolve_config("synthetic.yaml") == "synthetic.yaml"  # the user's file, not the shipped one
    # Outside a checkout, the README's checkout path still finds the shipped file.
    assert Path(resolve_config("training/configs/yfcc.yaml")) == CONFIG_DIR / "yfcc.yaml"
    assert resolve_config("trainer: {max_steps: 1}") == "trainer: {max_steps: 1}"  # inline YAML goes through


@pytest.mark.parametrize("value, what", [("synthetc", "no shipped config 'synthetc'"),
                                         ("nope.yaml", "no config file 'nope.yaml'"),
                                         ("some/dir/synthetic.yaml", "no config file 'some/dir/synthetic.yaml'")])
def test_unknown_config_names_the_shipped_ones(value: str, what: str, capsys) -> None:
    with pytest.raises(SystemExit) as done:
        main(["fit", "-c", value])
    message = capsys.readouterr().err
    assert done.value.code == 2  # a usage error, as every other of fit's
    assert message.startswith(f"kornia-fn: -c {value}: {what}")
    assert "adapt, finetune, finetune_aliked, labels, labels_sift, quick, shipped, shipped_any, shipped_any_wide, shipped_sift_real, synthetic, tiny, yfcc" in message


def test_fit_by_name_reads_the_shipped_config(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)  # no checkout here: only the package's copy can be found
    for argv in (["fit", "-c", "tiny", "--print_config"], ["fit", "-c", "quick", "--print_config"],
                 ["fit", "--config=shipped_any", "--print_config"]):
        with pytest.raises(SystemExit) as done:
            main(argv)
        assert done.value.code in (0, None)
        printed = capsys.readouterr().out
        assert "kornia_fn_training.module.FNNetModule" in printed
    assert "save_dir: runs/shipped_any" in printed and "side_channels: 0" in printed
    assert os.listdir(tmp_path) == []


#: What a shipped config needs from the command line before it parses (the rest is in the file).
REQUIRED = {"adapt": ["--data.images", "photos"]}


@pytest.mark.parametrize("name", sorted(shipped_configs()))
def test_every_shipped_config_parses(name: str, tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as done:
        main(["fit", "-c", name, *REQUIRED.get(name, []), "--print_config"])
    assert done.value.code in (0, None), capsys.readouterr().err
    assert "class_path: kornia_fn_training." in capsys.readouterr().out
    assert os.listdir(tmp_path) == []  # parsed, nothing made


@pytest.mark.parametrize("missing", TRAIN_EXTRA_MODULES)
def test_fit_without_the_train_extra_says_how_to_install_it(missing: str, monkeypatch, capsys) -> None:
    monkeypatch.setitem(sys.modules, missing, None)  # what `import lightning` meets where it is not installed
    with pytest.raises(SystemExit) as done:
        main(["fit", "-c", "tiny"])
    assert done.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"({missing} is not installed): pip install 'kornia-fn[train]'" in err and err.startswith("kornia-fn fit: ")


_BLOCK_LIGHTNING = """
import sys
class Blocker:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("lightning", "jsonargparse"):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
sys.meta_path.insert(0, Blocker())
"""


def test_the_tools_import_neither_lightning_nor_the_training_package() -> None:
    code = _BLOCK_LIGHTNING + """
import kornia_fn.tools.match, kornia_fn.tools.match_collection, kornia_fn.tools.cli
from kornia_fn.tools.cli import main
try:
    main(["match", "--help"])
except SystemExit as done:
    assert done.code in (0, None), done.code
loaded = sorted(m for m in sys.modules if m.split(".")[0] in ("lightning", "kornia_fn_training", "pytorch_lightning"))
print("LOADED", loaded)
try:
    main(["fit", "-c", "tiny"])
except SystemExit as done:
    print("FIT", done.code)
"""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "LOADED []" in result.stdout and "FIT 2" in result.stdout
    assert result.stderr.strip().splitlines()[-1] == ("kornia-fn fit: the training subcommands need the train extra "
                                                     "(lightning is not installed): pip install 'kornia-fn[train]'")



# A config is code: the values that name an import path may name only the project's trusted modules.
_CALLBACK = "trainer:\n  callbacks:\n    - class_path: {path}\n{rest}"


def _config(tmp_path: Path, path: str, rest: str = "") -> str:
    config = tmp_path / "hostile.yaml"
    config.write_text(_CALLBACK.format(path=path, rest=rest))
    return str(config)


@pytest.mark.parametrize("path, rest", [
    ("this.Foo", ""),  # importing `this` prints the Zen of Python: the refusal comes before the import
    ("lightning.pytorch.callbacks.LambdaCallback", "      init_args:\n        on_fit_start: builtins.print\n"),
])
def test_a_config_naming_an_import_path_outside_the_allow_list_is_refused_before_the_import(
        tmp_path: Path, monkeypatch, capsys, path: str, rest: str) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.delitem(sys.modules, "this", raising=False)
    with pytest.raises(SystemExit) as done:
        main(["fit", "-c", "tiny", "-c", _config(tmp_path, path, rest), "--trainer.max_steps", "1"])
    refused = "this.Foo" if path == "this.Foo" else "builtins.print"
    err = capsys.readouterr().err.strip()
    assert done.value.code == 2 and len(err.splitlines()) == 1
    assert f"names the import path {refused!r}" in err and "hostile.yaml" in err and "--allow-any-class-path" in err
    assert "this" not in sys.modules
    assert os.listdir(tmp_path) == ["hostile.yaml"]  # nothing ran


def test_the_allow_list_is_lifted_by_the_flag_and_restored_after(tmp_path: Path, monkeypatch, capsys) -> None:
    from jsonargparse import _common

    before = dict(_common.parsing_settings["import_path_verdicts"])
    monkeypatch.chdir(tmp_path)
    config = _config(tmp_path, "lightning.pytorch.callbacks.LambdaCallback",
                     "      init_args:\n        on_fit_start: builtins.print\n")
    with pytest.raises(SystemExit) as done:  # print_config: parsed (the import allowed), nothing trained
        main(["fit", "-c", "tiny", "-c", config, "--allow-any-class-path", "--print_config"])
    assert done.value.code in (0, None) and "on_fit_start: builtins.print" in capsys.readouterr().out
    assert _common.parsing_settings["import_path_verdicts"] == before


def _torch_file(path: Path, content) -> str:
    import torch

    torch.save(content, path)
    return str(path)


@pytest.mark.parametrize("kind, message", [
    ("missing", r"--ckpt_path checkpoint not found: .*nope\.ckpt"),
    ("text", r"--ckpt_path checkpoint .*text\.ckpt could not be read: it is not a torch file"),
    ("truncated", r"--ckpt_path checkpoint .*cut\.ckpt could not be read: the file is truncated"),
    ("crafted", r"--ckpt_path checkpoint .*crafted\.ckpt could not be read"),
    ("list", r"--ckpt_path .*list\.ckpt: not a checkpoint of kornia-fn fit \(no 'state_dict' entry\)"),
    ("exported", r"--ckpt_path .*fn_net_any\.pt: FNFilter weights .* pass --model\.init_args\.init_weights .*fn_net_any"),
])
def test_a_bad_ckpt_path_is_one_line_naming_it(tmp_path: Path, monkeypatch, capsys, kind: str, message: str) -> None:
    import re

    monkeypatch.chdir(tmp_path)
    marker = tmp_path / "ran"

    class Crafted:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    if kind == "text":
        path = tmp_path / "text.ckpt"
        path.write_text("not a checkpoint")
    elif kind == "truncated":
        whole = Path(_torch_file(tmp_path / "whole.ckpt", {"state_dict": {"w": list(range(10000))}}))
        path = tmp_path / "cut.ckpt"
        path.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])
    elif kind == "crafted":
        path = Path(_torch_file(tmp_path / "crafted.ckpt", {"state_dict": {}, "x": Crafted()}))
    elif kind == "list":
        path = Path(_torch_file(tmp_path / "list.ckpt", [1, 2]))
    elif kind == "exported":
        from kornia_fn.pretrained import PRETRAINED_WEIGHTS

        path = PRETRAINED_WEIGHTS["any"]
    else:
        path = tmp_path / "nope.ckpt"
    for command in ("validate", "test", "fit"):
        with pytest.raises(SystemExit) as done:
            main([command, "-c", "tiny", f"--ckpt_path={path}" if command == "fit" else "--ckpt_path", *(
                [] if command == "fit" else [str(path)])])
        err = capsys.readouterr().err.strip()
        assert done.value.code == 2 and len(err.splitlines()) == 1 and err.startswith(f"kornia-fn {command}: ")
        assert re.search(message, err), err
    assert not marker.exists()


@pytest.mark.parametrize("command, value", [("fit", "last"), ("test", "best"), ("validate", "last")])
def test_ckpt_path_last_or_best_is_refused_with_the_file_to_pass(command: str, value: str, capsys) -> None:
    with pytest.raises(SystemExit) as done:
        main([command, "-c", "tiny", f"--ckpt_path={value}"])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert done.value.code == 2 and err.startswith(f"kornia-fn {command}: --ckpt_path {value}: ")
    assert "holds no checkpoint yet" in err and "lightning_logs/version_N/checkpoints/" in err


@pytest.mark.parametrize("arguments, cause", [
    (["--model.init_args.learning_rate", "0.1"], "Option 'learning_rate' is not accepted"),
    (["--data.init_args.batch_size", "four"], "Parser key \"batch_size\": Expected a <class 'int'>. Got value: four"),
    (["--data.init_args.roll_probability", "-1"], "roll_probability must be in [0, 1], got -1.0"),
    (["--data.init_args.num_workers", "-1"], "num_workers must be an integer >= 0"),
])
def test_a_wrong_option_of_a_class_names_its_cause(arguments: list, cause: str, capsys) -> None:
    with pytest.raises(SystemExit) as done:
        main(["fit", "-c", "tiny", *arguments])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert done.value.code == 2 and err.startswith("kornia-fn fit: error") and cause in err, err
    assert "Union subtypes" not in err


@pytest.mark.skipif(__import__("torch").cuda.is_available(), reason="a GPU is there")
def test_an_accelerator_the_machine_lacks_is_one_line(capsys) -> None:
    with pytest.raises(SystemExit) as done:
        main(["fit", "-c", "tiny", "--trainer.accelerator", "gpu"])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert done.value.code == 2 and err == "kornia-fn fit: MisconfigurationException: No supported gpu backend found!"


def test_a_save_dir_that_cannot_be_made_is_one_line_naming_it(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a_file").write_text("")
    with pytest.raises(SystemExit) as done:
        main(["fit", "-c", "tiny", "--trainer.logger.init_args.save_dir", "a_file/runs", "--trainer.max_steps", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert done.value.code == 2 and err[-1].startswith("kornia-fn fit: NotADirectoryError") and "a_file" in err[-1]


def test_one_knob_of_the_synthetic_generator_on_the_command_line_keeps_the_others(capsys) -> None:
    import yaml

    with pytest.raises(SystemExit) as done:
        main(["fit", "-c", "tiny", "--data.init_args.config.min_inlier_ratio", "0.02", "--print_config"])
    assert done.value.code in (0, None)
    config = yaml.safe_load(capsys.readouterr().out)["data"]["init_args"]["config"]
    assert config["min_inlier_ratio"] == 0.02 and config["num_correspondences"] == 128  # tiny.yaml's
