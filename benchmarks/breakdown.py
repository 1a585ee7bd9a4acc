"""Where FNFilter's time goes: wall time per part of the network, FN-Net beside the OANet-shaped network.

    python benchmarks/breakdown.py                      # N = 2000, batch 1 and 32, FNNet() and FNNet(level2="oa")
    python benchmarks/breakdown.py --batch 1 --threads 1

Each part (embedding, level-1 PointCNs before / after pooling, pooling, level 2, unpooling, head, eight-point)
is timed by wrapping its ``forward``; "rest" is everything else: FNFilter's own work (checks, normalization, pose,
F, validity) and the glue inside the network (concatenations, masking the logits, weights). Times are
means over ``--repeats`` calls after two warm-up calls, in milliseconds.
"""

from __future__ import annotations

import argparse
import collections
import json
import time
from typing import Callable

import torch


def _timed(function: Callable, totals: dict, name: str) -> Callable:
    def wrapper(*args, **kwargs):
        begin = time.perf_counter()
        result = function(*args, **kwargs)
        totals[name] += time.perf_counter() - begin
        return result

    return wrapper


def breakdown(level2: str, batch: int, n: int, repeats: int) -> dict[str, float]:
    """Milliseconds per call of each part of ``FNFilter(model=FNNet(level2=level2))`` on ``batch x n`` matches."""
    import kornia_fn.model as model_module
    from kornia_fn import FNFilter, FNNet
    from kornia_fn.data.synthetic import make_two_view

    torch.manual_seed(0)
    fn = FNFilter(model=FNNet(level2=level2)).eval()
    totals: dict[str, float] = collections.defaultdict(float)
    for stage in fn.model.stages:
        parts = {"embed": [stage.embed], "level1_down": list(stage.level1_down), "pool": [stage.pool],
                 "level2_layers": [stage.level2], "unpool": [stage.unpool], "level1_up": list(stage.level1_up),
                 "head": [stage.head]}
        for name, modules in parts.items():
            for module in modules:
                module.forward = _timed(module.forward, totals, name)
    original = model_module.stage_essential, model_module.previous_stage_channels
    model_module.stage_essential = _timed(original[0], totals, "eight_point")
    model_module.previous_stage_channels = _timed(original[1], totals, "residual")
    g = make_two_view(batch=batch, n=n, dtype=torch.float32, outliers=0.8, seed=0)
    data = {"keypoints0": g["kp0"], "keypoints1": g["kp1"], "K0": g["K"], "K1": g["K"]}
    try:
        with torch.inference_mode():
            for _ in range(2):
                fn(data)
            totals.clear()
            begin = time.perf_counter()
            for _ in range(repeats):
                fn(data)
            total = (time.perf_counter() - begin) / repeats
    finally:
        model_module.stage_essential, model_module.previous_stage_channels = original
    parts_ms = {name: 1000 * value / repeats for name, value in totals.items()}
    return {"total": 1000 * total, **parts_ms, "rest": 1000 * total - sum(parts_ms.values())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=2000)
    parser.add_argument("--batch", type=int, nargs="+", default=[1, 32])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    for batch in args.batch:
        for level2 in ("fn", "oa"):
            row = breakdown(level2, batch, args.n, args.repeats)
            print(json.dumps({"network": level2, "batch": batch, "n": args.n,
                              **{k: round(v, 1) for k, v in row.items()}}), flush=True)


if __name__ == "__main__":
    main()
