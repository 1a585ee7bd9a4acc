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
    assert {"synthetic", "yfcc", "shipped", "shipped_any", "finetune", "tiny"} <= names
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
    message = str(done.value.code)
    assert message.startswith(f"kornia-fn: -c {value}: {what}")
    assert "finetune, shipped, shipped_any, synthetic, tiny, yfcc" in message


def test_fit_by_name_reads_the_shipped_config(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)  # no checkout here: only the package's copy can be found
    for argv in (["fit", "-c", "tiny", "--print_config"], ["fit", "--config=shipped_any", "--print_config"]):
        with pytest.raises(SystemExit) as done:
            main(argv)
        assert done.value.code in (0, None)
        printed = capsys.readouterr().out
        assert "kornia_fn_training.module.FNNetModule" in printed
    assert "save_dir: runs/shipped_any" in printed and "side_channels: 0" in printed
    assert os.listdir(tmp_path) == []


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

