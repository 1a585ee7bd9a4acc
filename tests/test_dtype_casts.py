"""The network changes no dtype on its hot path (issue #12: no dtype round trips).

Every ATen op of one ``FNFilter`` forward is seen through a ``TorchDispatchMode``; a copy between float dtypes of a
tensor (not a 0-dim scalar) whose nearest kornia_fn frame is ``layers.py`` or ``model.py`` would be a round trip of
the features. The float64 ones of the eight-point (``geometry.py``) and of Kornia's pose are by design.
"""

import sys
from pathlib import Path

import kornia
import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

import kornia_fn
from kornia_fn import FNFilter

FLOATS = (torch.float16, torch.bfloat16, torch.float32, torch.float64)
SMALL = {"channels": 32, "clusters": 16}  # both level-2 kinds below: FN blocks and OAFilters


#: The folders of the two packages, from their modules: a path's text (``/kornia_fn/`` in it) would count a virtual
#: environment inside a checkout named ``kornia_fn`` as the project's code (issue #32).
PACKAGES = {name: Path(module.__file__).resolve().parent for name, module in (("kornia_fn", kornia_fn),
                                                                                 ("kornia", kornia))}


def _package_file(filename: str) -> str:
    """``filename`` as ``kornia_fn/layers.py`` or ``kornia/...`` where it lies in one of the packages, else ``""``."""
    path = Path(filename).resolve()
    for name, folder in PACKAGES.items():
        if path.is_relative_to(folder):
            return f"{name}/{path.relative_to(folder).as_posix()}"
    return ""


def _caller() -> str:
    """The file of the nearest frame in kornia_fn (or kornia) above the op, e.g. ``kornia_fn/layers.py``."""
    frame = sys._getframe(2)
    while frame is not None:
        found = _package_file(frame.f_code.co_filename)
        if found:
            return found
        frame = frame.f_back
    return ""


def test_only_the_packages_own_files_are_theirs(tmp_path):
    venv_torch = tmp_path / "kornia_fn" / ".venv" / "lib" / "site-packages" / "torch" / "_dynamo" / "eval_frame.py"
    assert _package_file(str(venv_torch)) == ""
    assert _package_file(str(PACKAGES["kornia_fn"] / "layers.py")) == "kornia_fn/layers.py"
    assert _package_file(str(PACKAGES["kornia"] / "geometry" / "epipolar" / "essential.py")) == \
        "kornia/geometry/epipolar/essential.py"


class FloatCasts(TorchDispatchMode):
    """Records ``(source dtype, destination dtype, shape, caller)`` of every copy that changes a float dtype."""

    def __init__(self):
        super().__init__()
        self.casts: list[tuple[torch.dtype, torch.dtype, tuple[int, ...], str]] = []
        self.copies = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        packet = func.overloadpacket
        if packet in (torch.ops.aten._to_copy, torch.ops.aten.to):  # .to(dtype) is seen as one or the other
            src, dst = args[0].dtype, out.dtype
        elif packet is torch.ops.aten.copy_:
            src, dst = args[1].dtype, args[0].dtype
        else:
            return out
        self.copies += 1
        if src != dst and src in FLOATS and dst in FLOATS:
            self.casts.append((src, dst, tuple(out.shape), _caller()))
        return out


def _forward_casts(dtype, level2="fn", batch=2, n=64, seed=0) -> FloatCasts:
    from kornia_fn.data.synthetic import make_two_view

    torch.manual_seed(seed)
    fn = FNFilter(pretrained=False, level2=level2, **SMALL).eval().to(dtype)
    g = make_two_view(batch=batch, n=n, dtype=dtype, seed=seed, outliers=0.8)
    data = {"keypoints0": g["kp0"], "keypoints1": g["kp1"], "K0": g["K"], "K1": g["K"]}
    with torch.inference_mode():
        fn(data)  # the first call may build caches
        with FloatCasts() as seen:
            fn(data)
    return seen


@pytest.mark.parametrize("level2", ["fn", "oa"])
def test_float32_features_stay_float32_in_the_network(level2):
    seen = _forward_casts(torch.float32, level2)
    assert seen.copies > 0  # the mode saw the forward
    casts = [cast for cast in seen.casts if cast[2] != ()]
    assert casts, "the eight-point runs in float64: its casts must be seen"
    assert all(caller.startswith(("kornia_fn/geometry.py", "kornia/")) for *_, caller in casts), casts
    assert not [cast for cast in casts if cast[3] in ("kornia_fn/layers.py", "kornia_fn/model.py")]


def test_float64_runs_without_any_float_cast():
    assert _forward_casts(torch.float64, batch=1).casts == []


def test_a_round_trip_in_a_layer_is_seen_and_named(monkeypatch):
    """The detector would fail the tests above: a round trip compiled as code of layers.py is blamed on layers.py."""
    from kornia_fn import layers

    namespace = {"original": layers.PointCN.forward}
    source = "def forward(self, x, *args, **kwargs):\n    return original(self, x.double().float(), *args, **kwargs)\n"
    exec(compile(source, layers.__file__, "exec"), namespace)
    monkeypatch.setattr(layers.PointCN, "forward", namespace["forward"])
    casts = _forward_casts(torch.float32).casts
    assert (torch.float32, torch.float64, (2, 32, 64), "kornia_fn/layers.py") in casts, casts
    assert (torch.float64, torch.float32, (2, 32, 64), "kornia_fn/layers.py") in casts
