"""torch.compile: the network is one graph (no breaks), the compiled filter gives the eager outputs."""

from pathlib import Path

import pytest
import torch
from conftest import TINY, make_two_view

from kornia_fn import FNFilter, FNNet

#: Files of the network and what it runs: a graph break in any of them is one "in the network".
NETWORK_FILES = {"model.py", "layers.py", "geometry.py"}


def _filter_input(batch=2, n=300, seed=0):
    g = make_two_view(batch=batch, n=n, dtype=torch.float32, outliers=0.5, seed=seed)
    return {"keypoints0": g["kp0"], "keypoints1": g["kp1"], "K0": g["K"], "K1": g["K"]}


@pytest.mark.parametrize("level2", ["fn", "oa"])
@pytest.mark.parametrize("training", [False, True])
@pytest.mark.parametrize("padded", [False, True])
def test_network_has_no_graph_breaks(level2, training, padded):
    torch._dynamo.reset()
    net = FNNet(side_channels=2, level2=level2, **TINY).train(training)
    xs, side = torch.rand(2, 300, 4), torch.rand(2, 300, 2)
    mask = (torch.arange(300)[None] < torch.tensor([[300], [200]])) if padded else None
    with torch.set_grad_enabled(training):
        explanation = torch._dynamo.explain(net)(xs, side, mask)
    assert explanation.graph_break_count == 0 and explanation.graph_count == 1, explanation.break_reasons


def test_filter_graph_breaks_are_outside_the_network():
    """The input checks and the choice of the pairs to run read values (``.item()``, ``nonzero``); the network does not."""
    torch._dynamo.reset()
    fn = FNFilter(**TINY).eval()
    with torch.inference_mode():
        explanation = torch._dynamo.explain(fn)(_filter_input())
    places = {Path(reason.user_stack[-1].filename).name for reason in explanation.break_reasons}
    assert explanation.graph_break_count > 0 and places and not places & NETWORK_FILES, places


def test_compiled_filter_matches_eager():
    """The whole FNFilter under torch.compile (AOT autograd, no C++ compiler: seconds): same outputs to 1e-5."""
    torch._dynamo.reset()
    torch.manual_seed(0)
    fn = FNFilter(**TINY).eval()
    compiled = torch.compile(fn, backend="aot_eager")
    with torch.inference_mode():
        for n in (300, 257):  # a second size: the compiled graphs are shape-generic or recompile, both fine
            data = _filter_input(n=n, seed=n)
            eager, fast = fn(data), compiled(data)
            assert torch.equal(eager["inliers"], fast["inliers"]) and torch.equal(eager["valid"], fast["valid"])
            for key in ("logits", "weights", "E", "R", "t"):
                assert torch.allclose(eager[key], fast[key], atol=1e-5, rtol=0), key


@pytest.mark.slow
def test_inductor_compiled_filter_matches_eager():
    """The default backend (inductor, C++ code generation): 1 to 2 minutes on the 2-core machine with a cold
    compile cache, hence ``slow``."""
    torch._dynamo.reset()
    torch.manual_seed(0)
    fn = FNFilter(**TINY).eval()
    compiled = torch.compile(fn)
    data = _filter_input()
    with torch.inference_mode():
        eager, fast = fn(data), compiled(data)
    assert torch.equal(eager["inliers"], fast["inliers"])
    assert torch.allclose(eager["logits"], fast["logits"], atol=1e-4, rtol=0)
