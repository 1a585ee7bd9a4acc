"""Copies in one FNFilter forward: how many ``aten::copy_`` / ``aten::_to_copy`` calls, their share of the self time,
and which of them change the dtype (round trips), with the code that makes them.

    python benchmarks/copies.py                          # FNFilter(pretrained=False), N = 2000, batch 1, float32
    python benchmarks/copies.py --n 2000 --batch 32 --dtype float64 --threads 1

Two profiles of the same call (``torch.profiler``, CPU) after two warm-up calls: one plain, for the counts and the
self times; one with Python stacks (slower, so no times from it), to name the caller of each copy. A copy "changes
the dtype" when its source and destination dtypes differ (``.to(dtype)``, ``.double()``, a mixed-dtype
``copy_``); the others are same-dtype copies (a broadcast bias written into ``baddbmm``'s output, ``.contiguous()``,
``clone``).
"""

from __future__ import annotations

import argparse
import collections
import json
from typing import Optional

import torch
from torch.profiler import ProfilerActivity, profile

COPY_OPS = ("aten::copy_", "aten::_to_copy")


def _caller(event) -> tuple[str, str]:
    """The nearest ATen op above a copy, and the nearest frame of kornia_fn (or kornia) above it."""
    op, frame, parent = "", "", event.cpu_parent
    while parent is not None and not frame:
        name = parent.name
        if not op and name.startswith("aten::") and name not in COPY_OPS and name != "aten::to":
            op = name
        if ".py(" in name and ("kornia_fn/" in name or "kornia/" in name):
            frame = name[name.index("kornia"):]
        parent = parent.cpu_parent
    return op, frame


def profile_copies(n: int = 2000, batch: int = 1, dtype: str = "float32", seed: int = 0, **model_kwargs) -> dict:
    """Counts and self times of the copies in one ``FNFilter(pretrained=False, **model_kwargs)`` forward (see the
    module doc)."""
    from kornia_fn import FNFilter
    from kornia_fn.data.synthetic import make_two_view

    torch.manual_seed(seed)
    kind = getattr(torch, dtype)
    fn = FNFilter(pretrained=False, **model_kwargs).eval().to(kind)
    g = make_two_view(batch=batch, n=n, dtype=kind, seed=seed, outliers=0.8)
    data = {"keypoints0": g["kp0"], "keypoints1": g["kp1"], "K0": g["K"], "K1": g["K"]}
    with torch.inference_mode():
        for _ in range(2):
            fn(data)
        with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as plain:
            fn(data)
        with profile(activities=[ProfilerActivity.CPU], record_shapes=True, with_stack=True) as stacked:
            fn(data)
    averages = plain.key_averages()
    total = sum(event.self_cpu_time_total for event in averages)
    result: dict = {"n": n, "batch": batch, "dtype": dtype, "self_time_ms": total / 1e3, "ops": {}}
    for name in COPY_OPS:
        events = [event for event in averages if event.key == name]
        count = events[0].count if events else 0
        self_time = events[0].self_cpu_time_total if events else 0.0
        result["ops"][name] = {"calls": count, "self_ms": self_time / 1e3, "share_of_self_time": self_time / total}
    dtype_changes: collections.Counter = collections.Counter()
    dtype_change_us: collections.Counter = collections.Counter()
    for event in plain.events():
        dtypes = event.input_dtypes
        if event.name == "aten::copy_" and len(dtypes) >= 2 and dtypes[0] != dtypes[1]:
            key = f"{event.input_dtypes[1]} -> {event.input_dtypes[0]} {event.input_shapes[1]}"
            dtype_changes[key] += 1
            dtype_change_us[key] += event.self_cpu_time_total
    result["dtype_changing_copies"] = {
        "calls": sum(dtype_changes.values()), "self_ms": sum(dtype_change_us.values()) / 1e3,
        "share_of_self_time": sum(dtype_change_us.values()) / total,
        "by_shape": {key: {"calls": count, "self_ms": dtype_change_us[key] / 1e3}
                     for key, count in dtype_changes.most_common()},
    }
    callers: collections.Counter = collections.Counter()
    for event in stacked.events():
        if event.name == "aten::copy_":
            src, dst = (event.input_dtypes[1], event.input_dtypes[0]) if len(event.input_dtypes) >= 2 else ("?", "?")
            op, frame = _caller(event)
            change = f"{src} -> {dst}" if src != dst else "same dtype"
            callers[(change, op, frame, str(event.input_shapes[0]) if event.input_shapes else "")] += 1
    result["copy_calls_by_caller"] = [
        {"dtype": change, "inside": op, "caller": frame, "shape": shape, "calls": count}
        for (change, op, frame, shape), count in callers.most_common()
    ]
    return result


def main(argv: Optional[list[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=2000)
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--top", type=int, default=15, help="callers shown (all are in --json)")
    parser.add_argument("--json", action="store_true", help="print the whole result as JSON")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    result = profile_copies(args.n, args.batch, args.dtype)
    if args.json:
        print(json.dumps(result, indent=1))
        return
    print(f"FNFilter(pretrained=False), N = {args.n}, batch {args.batch}, {args.dtype}: "
          f"self time {result['self_time_ms']:.1f} ms")
    for name, row in result["ops"].items():
        share = 100 * row["share_of_self_time"]
        print(f"  {name:16s} {row['calls']:5d} calls  {row['self_ms']:7.2f} ms  {share:5.1f} %")
    changes = result["dtype_changing_copies"]
    print(f"  dtype-changing copy_ {changes['calls']} calls  {changes['self_ms']:.2f} ms  "
          f"{100 * changes['share_of_self_time']:.1f} %")
    for key, row in changes["by_shape"].items():
        print(f"    {row['calls']:4d} x {key}  {row['self_ms']:.3f} ms")
    print("  copy_ calls by caller (profile with stacks):")
    for row in result["copy_calls_by_caller"][: args.top]:
        inside = row["inside"] or "-"
        print(f"    {row['calls']:4d}  {row['dtype']:18s} in {inside:24s} {row['shape']:18s} {row['caller']}")


if __name__ == "__main__":
    main()
