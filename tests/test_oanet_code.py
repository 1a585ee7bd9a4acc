"""benchmarks/oanet_code.py and run.py --oanet-code on a fake checkout of zjhthu/OANet (no OANet code here).

The fake ``core/oan.py`` has the published interface (``OANet(config)``, ``forward(data)`` on ``data["xs"]``
``(B, 1, N, 4)``, returning the logits and essential matrices per stage), imports a sibling module as the
published file does (``from loss import batch_episym``) and calls what torch 2.x lacks on a CPU build
(``torch.symeig``, ``.cuda()``) in ``batch_symeig``, so the loader's shims are exercised.
"""

import importlib.util
import json
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from kornia_fn.errors import InputError

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def _load(name, file):
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / file)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


oanet_code = _load("oanet_code_under_test", "oanet_code.py")
bench = _load("benchmarks_run_for_oanet_code", "run.py")

FAKE_OAN = '''
import torch
import torch.nn as nn
from loss import batch_episym

def design_matrix(xs):
    # rows kron([x1, y1, 1], [x0, y0, 1]) of the eight-point, xs (B, N, 4)
    ones = torch.ones_like(xs[..., :1])
    left, right = torch.cat([xs[..., 2:], ones], -1), torch.cat([xs[..., :2], ones], -1)
    return (left[..., :, None] * right[..., None, :]).flatten(-2)

def batch_symeig(X):
    # what torch 2.x on a CPU build lacks: torch.symeig and .cuda()
    return torch.stack([torch.symeig(matrix, True)[1] for matrix in X.cpu()]).cuda()

class OANet(nn.Module):
    def __init__(self, config):
        super().__init__()
        print("channels:", config.net_channels)   # the published network prints while it is built
        self.config = config
        self.side_channel = int(config.use_ratio == 2) + int(config.use_mutual == 2)
        self.score = nn.Linear(4 + self.side_channel, 1)    # tiny, whatever the config

    def forward(self, data):
        xs = data["xs"][:, 0]                              # (B, 1, N, 4) in
        logits = self.score(xs)[..., 0]
        X = design_matrix(xs)
        weights = torch.relu(torch.tanh(logits))
        e_hat = batch_symeig(X.transpose(1, 2) @ (weights[..., None] * X))[:, :, 0]
        e_hat = e_hat / e_hat.norm(dim=1, keepdim=True) + 0 * batch_episym(xs)
        stages = self.config.iter_num + 1
        return [logits] * stages, [e_hat] * stages
'''


def _fake_checkout(root: Path, oan: str = FAKE_OAN, loss: bool = True) -> Path:
    core = root / "core"
    core.mkdir(parents=True)
    (core / "oan.py").write_text(textwrap.dedent(oan))
    if loss:
        (core / "loss.py").write_text("def batch_episym(x):\n    return 0.0\n")
    return root


def test_loader_builds_the_published_config_in_eval_mode(tmp_path, monkeypatch, capsys):
    root = _fake_checkout(tmp_path / "OANet")
    outside_loss = object()
    monkeypatch.setitem(sys.modules, "loss", outside_loss)  # a module of the same name elsewhere: kept apart
    net = oanet_code.load_oanet(root)
    config = vars(net.config)
    assert config == {"net_channels": 128, "net_depth": 12, "clusters": 500, "iter_num": 1, "use_ratio": 0,
                      "use_mutual": 0}
    assert net.side_channel == 0 and not net.training
    assert sys.modules["loss"] is outside_loss and str(root / "core") not in sys.path
    assert "channels:" not in capsys.readouterr().out
    # The same checkout by its core folder or its file.
    for path in (root / "core", root / "core" / "oan.py"):
        assert vars(oanet_code.load_oanet(path).config) == config


def test_symeig_shim_gives_the_smallest_eigenvector(tmp_path):
    net = oanet_code.load_oanet(_fake_checkout(tmp_path / "OANet"))
    torch.manual_seed(0)
    xs = torch.randn(2, 1, 30, 4)
    with torch.inference_mode():
        logits, e_hat = net({"xs": xs})
    assert len(logits) == len(e_hat) == 2 and e_hat[-1].shape == (2, 9)
    # Against an eigen-decomposition done here: the published e_hat is the eigenvector of the smallest eigenvalue.
    assert net.forward.__globals__["batch_symeig"] is oanet_code._batch_symeig  # replaced in the loaded module
    for pair in range(2):
        X = torch.stack([torch.kron(torch.cat([m[2:], torch.ones(1)]), torch.cat([m[:2], torch.ones(1)]))
                         for m in xs[pair, 0]])
        w = torch.relu(torch.tanh(logits[-1][pair]))
        M = X.T @ (w[:, None] * X)
        smallest = torch.linalg.eigh(M.double()).eigenvectors[:, 0].float()
        assert torch.allclose((e_hat[-1][pair] @ smallest).abs(), torch.tensor(1.0), atol=1e-4)


def test_wrong_paths_name_the_path_and_what_is_missing(tmp_path):
    with pytest.raises(InputError, match=r"nowhere: no such file or folder.*core/oan.py"):
        oanet_code.load_oanet(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match=r"empty: it holds no core/oan.py"):
        oanet_code.load_oanet(tmp_path / "empty")
    _fake_checkout(tmp_path / "noloss", loss=False)
    with pytest.raises(InputError, match=r"noloss/core/oan.py failed: .*loss.py is not in .*noloss/core"):
        oanet_code.load_oanet(tmp_path / "noloss")
    _fake_checkout(tmp_path / "noclass", oan="import torch\nclass Other:\n    pass\n")
    with pytest.raises(InputError, match=r"noclass/core/oan.py has no class OANet"):
        oanet_code.load_oanet(tmp_path / "noclass")
    _fake_checkout(tmp_path / "other", oan="class OANet:\n    def __init__(self, config):\n        config.net_width\n")
    with pytest.raises(InputError, match=r"other/core/oan.py: OANet\(config\) with the published config .*net_width"):
        oanet_code.load_oanet(tmp_path / "other")


def test_run_with_a_wrong_path_stops_before_measuring(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        bench.main(["--oanet-code", str(tmp_path / "nowhere"), "--out", str(tmp_path / "r.json")])
    assert exit_info.value.code == 2
    assert "nowhere: no such file or folder" in capsys.readouterr().err
    assert not (tmp_path / "r.json").exists()


def test_interleaved_rows_of_the_published_code(tmp_path):
    root = _fake_checkout(tmp_path / "OANet")
    rows = dict(bench.published_code_rows(root, (4, 500)))
    assert list(rows) == ["published-oanet/N=2000", "published-oanet/B=4xN=500"]
    spec = rows["published-oanet/N=2000"]
    tiny = {"channels": 16, "clusters": 4, "depth": 2, "level2_blocks": 1}
    for name, work in spec["works"].items():  # tiny N and networks: the same rows, fast
        work.update(n=64)
        if work["kind"] != "oanet_code":
            work["model"] = {**tiny, **work.get("model", {})}
    result = bench.measure({**spec, "n": 64, "device": "cpu", "warmup": 0, "repeats": 1})
    assert set(result["medians_s"]) == {"oanet_code", "forward-oa", "forward", "filter", "filter-oa"}
    assert result["over_reference"]["oanet_code"] == 1.0
    assert all(len(times) == 1 for times in result["times_s"].values())
    derived = bench._derived({"published-oanet/N=2000": result}, bench.SIZES, (32, 2000))
    assert derived["filter_over_published_oanet/N=2000"] == pytest.approx(
        result["medians_s"]["filter"] / result["medians_s"]["oanet_code"])
    assert derived["interleaved_fn_over_oa/published-oanet/N=2000"] == pytest.approx(
        result["medians_s"]["filter"] / result["medians_s"]["filter-oa"])


def test_run_writes_the_published_rows(tmp_path):
    root = _fake_checkout(tmp_path / "OANet")
    out = tmp_path / "results.json"
    bench.main(["--oanet-code", str(root), "--only", "published-oanet/B=", "--quick", "--repeats", "1",
                "--warmup", "0", "--threads", "1", "--device", "cpu", "--out", str(out)])
    cpu = json.loads(out.read_text())["devices"]["cpu"]
    row = cpu["published-oanet/B=4xN=500"]
    assert "error" not in row, row
    assert set(row["medians_s"]) == {"oanet_code", "forward-oa", "forward", "filter", "filter-oa"}
    derived = cpu["derived"]["forward-oa_over_published_oanet/B=4xN=500"]
    assert derived == pytest.approx(row["over_reference"]["forward-oa"])
