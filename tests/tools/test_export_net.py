"""``kornia-fn export-net``: nothing replaced without --overwrite (checked before the weights are read, written
through kornia_fn.atomic), and one line naming the file for weights it cannot use."""

from __future__ import annotations

import os

import pytest
import torch

from kornia_fn.tools.export_net import main

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_torchscript_is_not_replaced_without_overwrite(tmp_path, tiny_checkpoints, capsys):
    output = tmp_path / "fn.pt"
    output.write_bytes(b"keep me")
    with pytest.raises(SystemExit) as exit_:
        main([str(tiny_checkpoints()), str(output), "--format", "torchscript"])
    assert exit_.value.code == 2 and "fn.pt exists; pass --overwrite" in capsys.readouterr().err
    assert output.read_bytes() == b"keep me"
    assert main([str(tiny_checkpoints()), str(output), "--format", "torchscript", "--overwrite"]) == 0
    assert torch.jit.load(str(output))(torch.rand(1, 20, 4), torch.rand(1, 20, 0))[0].shape == (1, 20)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fn.pt"]  # no temporary left beside it


def test_onnx_stage_graphs_are_not_replaced_without_overwrite(tmp_path, tiny_checkpoints, capsys):
    (tmp_path / "stage1.onnx").write_bytes(b"keep me")
    with pytest.raises(SystemExit) as exit_:
        main([str(tiny_checkpoints()), str(tmp_path)])
    assert exit_.value.code == 2 and "stage1.onnx exists; pass --overwrite" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["stage1.onnx"]
    assert (tmp_path / "stage1.onnx").read_bytes() == b"keep me"


def test_export_onnx_refuses_existing_graphs_before_any_export(tmp_path, tiny_checkpoints):
    from kornia_fn import FNFilter
    from kornia_fn.deploy import export_onnx
    from kornia_fn.errors import OutputPathError

    (tmp_path / "stage0.onnx").write_bytes(b"keep me")
    with pytest.raises(OutputPathError, match="stage0.onnx exists"):
        export_onnx(FNFilter(pretrained=tiny_checkpoints()), tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["stage0.onnx"]


def _nan_weights(path, source):
    checkpoint = torch.load(source, weights_only=True)
    state = checkpoint["state_dict"]
    name = next(key for key, value in state.items() if value.is_floating_point())
    state[name] = torch.full_like(state[name], float("nan"))
    torch.save(checkpoint, path)
    return path


@pytest.mark.parametrize("kind", ["missing", "text", "nan", "unknown name", "empty"])
def test_unusable_weights_give_one_line_naming_them(tmp_path, tiny_checkpoints, kind, capsys):
    weights = {"missing": tmp_path / "nope.pt", "text": tmp_path / "notes.pt", "empty": tmp_path / "empty.pt",
               "nan": tmp_path / "nan.pt", "unknown name": "nope"}[kind]
    if kind == "text":
        weights.write_text("not weights")
    elif kind == "empty":
        weights.write_bytes(b"")
    elif kind == "nan":
        _nan_weights(weights, tiny_checkpoints())
    for command in (["export-net", str(weights), str(tmp_path / "out.pt"), "--format", "torchscript"],
                    ["demo", "--pretrained", str(weights), "--pairs", "1", "--quiet"]):
        module = __import__(f"kornia_fn.tools.{command[0].replace('-', '_')}", fromlist=["main"])
        with pytest.raises(SystemExit) as exit_:
            module.main(command[1:])
        message = str(exit_.value.code)
        assert message.startswith(f"kornia-fn {command[0]}: ") and "\n" not in message
        assert str(weights) in message or repr(str(weights)) in message
    assert not (tmp_path / "out.pt").exists()


def test_an_output_that_is_a_folder_or_read_only_is_a_usage_error(tmp_path, tiny_checkpoints, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([str(tiny_checkpoints()), str(tmp_path), "--format", "torchscript"])
    assert exit_.value.code == 2 and "is a folder" in capsys.readouterr().err
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if os.access(locked, os.W_OK):
            pytest.skip("running as a user who can write anywhere")
        for extra in (["--format", "torchscript"], []):
            target = locked / "fn.pt" if extra else locked
            with pytest.raises(SystemExit) as exit_:
                main([str(tiny_checkpoints()), str(target), *extra])
            assert exit_.value.code == 2 and "no write permission" in capsys.readouterr().err
    finally:
        locked.chmod(0o700)


def test_demo_refuses_zero_pairs_as_usage(capsys):
    from kornia_fn.tools.demo import main as demo

    with pytest.raises(SystemExit) as exit_:
        demo(["--pairs", "0"])
    assert exit_.value.code == 2 and "--pairs: must be at least 1, got 0" in capsys.readouterr().err


def test_torchscript_over_the_weights_it_reads_is_refused(tmp_path, tiny_checkpoints, capsys):
    weights = tmp_path / "fn.pt"
    weights.write_bytes(tiny_checkpoints().read_bytes())
    before = weights.read_bytes()
    with pytest.raises(SystemExit) as exit_:
        main([str(tmp_path / "." / "fn.pt"), "--pretrained", str(weights), "--format", "torchscript", "--overwrite"])
    assert exit_.value.code == 2 and "is the input" in capsys.readouterr().err
    assert weights.read_bytes() == before


def test_an_opset_the_exporter_does_not_write_is_refused(tmp_path, capsys):
    from kornia_fn.deploy import MIN_OPSET, _check_opset
    from kornia_fn.errors import InputError

    with pytest.raises(SystemExit) as usage:
        main([str(tmp_path / "out"), "--opset", "7"])
    assert usage.value.code == 2 and f"must be at least {MIN_OPSET}" in capsys.readouterr().err
    _check_opset(20, 20)
    _check_opset(18, None)  # torch.onnx's own choice
    with pytest.raises(InputError, match="could not write opset 99 \\(it wrote 18\\)"):
        _check_opset(18, 99)


@pytest.mark.parametrize("value", ["1", "7", "1000000000000"])
def test_an_example_size_out_of_range_is_a_usage_error(value, tmp_path, capsys):
    with pytest.raises(SystemExit) as usage:
        main([str(tmp_path / "out.pt"), "--format", "torchscript", "--example-n", value])
    assert usage.value.code == 2 and "argument --example-n: must be from 8" in capsys.readouterr().err
    assert not (tmp_path / "out.pt").exists()
