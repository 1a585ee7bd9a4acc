"""Speed and memory of FN-Net and the robust estimators, side by side in one run.

    python benchmarks/run.py                       # full run: writes benchmarks/results/latest.json and .png
    python benchmarks/run.py --quick               # small sizes, a smoke test
    python benchmarks/run.py --oanet-code ~/src/OANet --only published-oanet   # beside OANet's published code

Every measurement runs in its own subprocess, so its peak memory is its own: on CPU the growth of the
process's peak resident set over the set-up (``ru_maxrss``), on CUDA ``torch.cuda.max_memory_allocated``.
Times are medians over ``--repeats`` runs after ``--warmup`` runs. Ratios are computed between numbers of the
same run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Optional

ROOT = Path(__file__).resolve().parents[1]
from kornia_fn.pretrained import PRETRAINED_WEIGHTS

SHIPPED_WEIGHTS = PRETRAINED_WEIGHTS["sift"]

SIZES = (500, 1000, 2000, 4000, 8000, 16000)
#: The shape of the shipped weights (the defaults are FN-Net's published 128 channels / 500 clusters).
SHIPPED = {"channels": 64, "clusters": 250}


# ----------------------------------------------------------------------------- inside a measurement process
def _inputs(n: int, batch: int, device: str, seed: int = 0):
    import torch

    from kornia_fn.data.synthetic import make_two_view  # exact two-view geometry with outliers

    g = make_two_view(batch=batch, n=n, dtype=torch.float32, seed=seed, outliers=0.8)
    return {k: (v.to(device) if hasattr(v, "to") else v) for k, v in g.items()}


def _timed(fn: Callable[[], Any], warmup: int, repeats: int, sync: Callable[[], None]) -> list[float]:
    for _ in range(warmup):
        fn()
    sync()
    times = []
    for _ in range(repeats):
        begin = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - begin)
    return times


def measure(spec: dict) -> dict:
    """Runs one measurement described by ``spec`` in this process, leaving torch's thread count as it was."""
    import torch

    threads = torch.get_num_threads()
    try:
        return _measure_here(spec)
    finally:
        torch.set_num_threads(threads)  # an in-process call (the tests) must not change the caller's threads


def _measure_here(spec: dict) -> dict:
    """Runs one measurement described by ``spec``.

    ``kind="versus"`` times the specs ``spec["a"]`` and ``spec["b"]`` interleaved (a, b, b, a, ...) in one process,
    so that a change of the machine's load during the run affects both alike; it reports both medians.
    ``kind="interleaved"`` does the same for the named specs ``spec["works"]`` (forward order, then backward, ...)
    and reports each one's median and its ratio to ``spec["reference"]`` (default: the first).
    """
    import torch

    device = spec["device"]
    if spec.get("threads"):
        torch.set_num_threads(spec["threads"])
    sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)
    if spec["kind"] == "versus":
        times = _interleaved([_work({**spec, **spec[key]})[0] for key in ("a", "b")], spec, sync)
        medians = [statistics.median(t) for t in times]
        return {"median_s": medians[0], "times_s": times[0], "b_median_s": medians[1], "b_times_s": times[1],
                "a_over_b": medians[0] / medians[1]}
    if spec["kind"] == "interleaved":
        names = list(spec["works"])
        times = _interleaved([_work({**spec, "kind": None, **spec["works"][name]})[0] for name in names], spec, sync)
        medians = {name: statistics.median(t) for name, t in zip(names, times)}
        reference = medians[spec.get("reference", names[0])]
        return {"median_s": medians[names[0]], "medians_s": medians, "times_s": dict(zip(names, times)),
                "over_reference": {name: value / reference for name, value in medians.items()}}
    work, extra = _work(spec)
    if device == "cuda":
        torch.cuda.reset_peak_memory_stats()
    base_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    times_s = _timed(work, spec["warmup"], spec["repeats"], sync)
    peak = (torch.cuda.max_memory_allocated() if device == "cuda"
            else (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base_rss) * 1024)
    result = {"median_s": statistics.median(times_s), "times_s": times_s, "peak_memory_bytes": peak}
    if spec["kind"] == "forward" and spec.get("count_flops"):
        from torch.utils.flop_counter import FlopCounterMode

        with torch.inference_mode(), FlopCounterMode(display=False) as counter:
            extra["net"](extra["xs"])
        result["flops"] = counter.get_total_flops()
    if spec["kind"] == "matmul":
        result["flops"] = 2 * spec["batch"] * 128 * 128 * spec["n"]
    return result


def _interleaved(works: list, spec: dict, sync: Callable[[], None]) -> list[list[float]]:
    """Times of each of ``works``, run in turn (forward order in even repeats, backward in odd: a, b, b, a, ...)."""
    for work in works:
        _timed(work, spec["warmup"], 0, sync)
    times: list[list[float]] = [[] for _ in works]
    for repeat in range(spec["repeats"]):
        order = range(len(works)) if repeat % 2 == 0 else reversed(range(len(works)))
        for index in order:
            times[index] += _timed(works[index], 0, 1, sync)
    return times


def _oanet_code():
    """``benchmarks/oanet_code.py`` (the loader of OANet's published network), imported by its path."""
    import importlib.util

    if "benchmarks_oanet_code" not in sys.modules:
        file = Path(__file__).with_name("oanet_code.py")
        spec = importlib.util.spec_from_file_location("benchmarks_oanet_code", file)
        module = importlib.util.module_from_spec(spec)
        sys.modules["benchmarks_oanet_code"] = module
        spec.loader.exec_module(module)
    return sys.modules["benchmarks_oanet_code"]


def _work(spec: dict) -> tuple[Callable[[], Any], dict]:
    """The function one measurement of ``spec`` times, and the network and input for counting FLOPs."""
    import torch

    device = spec["device"]
    torch.manual_seed(0)
    from kornia_fn import FNFilter, FNNet
    from kornia_fn.losses import FNNetLoss
    from kornia_fn.ransac import relative_pose

    kind, n, batch = spec["kind"], spec["n"], spec["batch"]
    model_kwargs = spec.get("model", {})
    work: Callable[[], Any]
    side = net = xs = None
    if kind in ("forward", "forward_compiled", "filter", "fn_ransac", "train_step") and not spec.get("shipped"):
        net = FNNet(side_channels=0, **model_kwargs).to(device)
    if kind in ("forward", "forward_compiled", "fn_ransac", "filter", "ransac", "usac", "magsac", "train_step",
                "oanet_code"):
        g = _inputs(n, batch, device)
        xs = torch.cat([g["x0"], g["x1"]], -1)
    if spec.get("shipped"):
        # The shipped weights on a synthetic test pair (with its side information): RANSAC's time depends on
        # how clean the network's inliers are, which a random network does not show.
        import numpy as np

        from kornia_fn.pretrained import load_checkpoint
        from kornia_fn.data.synthetic import SyntheticConfig, iter_synthetic_pairs

        net, side_info = load_checkpoint("sift")
        net = net.to(device)
        pair = next(iter_synthetic_pairs(1, SyntheticConfig(num_correspondences=n), seed=2000 + spec.get("pair", 0)))
        xs = torch.from_numpy(np.asarray(pair["xs"], np.float32).reshape(1, -1, 4)).to(device)
        keys = {"ratio": "ratios", "mutual": "mutuals"}
        side = torch.stack([torch.from_numpy(np.asarray(pair[keys[k]], np.float32).reshape(-1)) for k in side_info],
                           -1)[None].to(device)
    if kind in ("forward", "forward_compiled"):
        net.eval()
        runner = torch.compile(net) if kind == "forward_compiled" else net

        def work():
            with torch.inference_mode():
                return runner(xs, side)
    elif kind == "filter":
        fn = FNFilter(model=net.eval()).to(device)
        runner = torch.compile(fn) if spec.get("compile") else fn
        data = {"keypoints0": g["kp0"], "keypoints1": g["kp1"], "K0": g["K"], "K1": g["K"]}
        autocast = spec.get("autocast")

        def work():
            with torch.inference_mode(), torch.autocast(device, dtype=getattr(torch, autocast or "bfloat16"),
                                                        enabled=autocast is not None):
                return runner(data)
    elif kind == "fn_ransac":
        net.eval()
        if spec.get("compile"):
            net = torch.compile(net)

        def work():
            with torch.inference_mode():
                logits = net(xs, side)["logits"][-1]
            return relative_pose(xs[..., :2].cpu(), xs[..., 2:].cpu(), spec.get("robust", "ransac"), (logits > 0).cpu(),
                                 protocol="paper")
    elif kind == "oanet_code":
        # OANet's published network (its own eight-point and residual included), on the same input as "forward".
        published = _oanet_code().load_oanet(spec["path"], device)
        data = {"xs": xs[:, None]}

        def work():
            with torch.inference_mode():
                return published(data)
    elif kind in ("ransac", "usac", "magsac"):
        x0, x1 = xs[..., :2].cpu(), xs[..., 2:].cpu()  # all matches

        def work():
            return relative_pose(x0, x1, kind, protocol="paper")
    elif kind == "train_step":
        net.train()
        loss = FNNetLoss(essential_warmup_steps=0)
        optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)
        ys = torch.where(g["inlier"].to(device), 0.0, 1.0)

        def work():
            total, _ = loss(net(xs), ys, g["R"], g["t"])
            optimizer.zero_grad()
            total.backward()
            optimizer.step()
    elif kind == "data":
        from torch.utils.data import DataLoader

        from kornia_fn.data.collate import collate_pairs
        from kornia_fn.data.oanet import OANetPairs

        dataset = OANetPairs(spec["path"])
        loader = DataLoader(dataset, batch_size=batch, shuffle=True, num_workers=spec.get("workers", 0),
                            collate_fn=collate_pairs, persistent_workers=spec.get("workers", 0) > 0)
        iterator = iter(loader)

        def work():
            nonlocal iterator
            try:
                return next(iterator)
            except StopIteration:
                iterator = iter(loader)
                return next(iterator)
    elif kind == "matmul":
        a = torch.randn(batch, 128, 128, device=device)
        b = torch.randn(batch, 128, n, device=device)

        def work():
            return torch.bmm(a, b)
    else:
        raise ValueError(kind)
    return work, {"net": net, "xs": xs}


# ----------------------------------------------------------------------------- the driver
def _run(spec: dict, timeout: int = 1800) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    done = subprocess.run([sys.executable, __file__, "--measure", json.dumps(spec)], capture_output=True, text=True,
                          env=env, timeout=timeout)
    if done.returncode != 0:
        return {"error": done.stderr.strip().splitlines()[-1] if done.stderr.strip() else "failed"}
    return json.loads(done.stdout.strip().splitlines()[-1])


def _machine() -> dict:
    import kornia
    import torch

    info = {"python": platform.python_version(), "torch": torch.__version__, "kornia": kornia.__version__,
            "platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(),
            "load_average_1_5_15_min_at_start": os.getloadavg()}
    try:
        import cv2

        info["opencv"] = cv2.__version__
    except ImportError:
        pass
    try:
        info["cpu_model"] = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if "model name" in line)
    except (OSError, StopIteration):
        pass
    if torch.cuda.is_available():
        info["cuda_device"] = torch.cuda.get_device_name()
    return info


def main(argv: Optional[list[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--measure", help=argparse.SUPPRESS)
    parser.add_argument("--quick", action="store_true", help="small sizes and repeats: a smoke test")
    parser.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--threads", type=int, default=None, help="torch threads per measurement (default: torch's)")
    parser.add_argument("--only", default=None, help="run only the rows whose name starts with one of these "
                        "comma-separated prefixes (e.g. filter,train_step); derived ratios of other rows are NaN")
    parser.add_argument("--oanet-code", type=Path, default=None, metavar="PATH",
                        help="a checkout of https://github.com/zjhthu/OANet: adds the rows published-oanet/..., its "
                        "core/oan.py (published config, random weights) interleaved with FN-Net and the OA-shaped "
                        "network on the same input (benchmarks/oanet_code.py)")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "latest.json")
    args = parser.parse_args(argv)
    if args.measure:
        print(json.dumps(measure(json.loads(args.measure))))
        return
    if args.oanet_code is not None:
        from kornia_fn.errors import InputError

        try:  # a wrong path, or a checkout that does not import or build, stops here, before any measurement
            _oanet_code().load_oanet(args.oanet_code)
        except InputError as error:
            parser.error(str(error))
    import torch

    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() and args.device != "cpu" else [])
    if args.device == "cuda":
        devices = ["cuda"]
    sizes = (500, 1000, 2000) if args.quick else SIZES
    repeats = args.repeats or (3 if args.quick else 7)
    big_batch = (4, 500) if args.quick else (32, 2000)
    command = " ".join(["python"] + (sys.argv if argv is None else [__file__, *argv]))
    results: dict[str, Any] = {"machine": _machine(), "command": command, "devices": {}}
    for device in devices:
        res: dict[str, Any] = {}
        common = {"device": device, "warmup": args.warmup, "repeats": repeats, "threads": args.threads}
        prefixes = tuple(args.only.split(",")) if args.only else ("",)

        def record(name: str, spec: dict) -> None:
            if not name.startswith(prefixes):
                return
            res[name] = _run({**common, **spec})
            value = res[name].get("median_s")
            shown = f"{1000 * value:9.1f} ms" if value is not None else res[name].get("error")
            if "medians_s" in res[name]:
                shown = "  ".join(f"{key} {1000 * median:.1f} ms" for key, median in res[name]["medians_s"].items())
            if "b_median_s" in res[name]:
                shown += f"  vs {1000 * res[name]['b_median_s']:9.1f} ms  (ratio {res[name]['a_over_b']:.3f})"
            print(f"[{device}] {name:32s} {shown}", flush=True)

        for n in sizes:
            record(f"forward/N={n}", {"kind": "forward", "n": n, "batch": 1, "count_flops": n == 2000})
        b, n = big_batch
        record(f"forward/B={b}xN={n}", {"kind": "forward", "n": n, "batch": b})
        # FN-Net against the OANet-shaped network (level2="oa", same width and clusters), pixels in, pose out.
        for name, level2 in (("filter", "fn"), ("filter-oa", "oa")):
            shape = {"model": {"level2": level2}} if level2 == "oa" else {}
            record(f"{name}/N=2000", {"kind": "filter", "n": 2000, "batch": 1, **shape})
            record(f"{name}/B={b}xN={n}", {"kind": "filter", "n": n, "batch": b, **shape})
        record(f"filter/B={2 * b}xN={n}", {"kind": "filter", "n": n, "batch": 2 * b})
        record("filter_bf16/N=2000", {"kind": "filter", "n": 2000, "batch": 1, "autocast": "bfloat16"})
        record(f"filter_bf16/B={b}xN={n}", {"kind": "filter", "n": n, "batch": b, "autocast": "bfloat16"})
        if not args.quick:
            record("filter_compiled/N=2000", {"kind": "filter", "n": 2000, "batch": 1, "compile": True})
        record("fn+ransac/N=2000", {"kind": "fn_ransac", "n": 2000, "batch": 1})
        record("fn+magsac/N=2000", {"kind": "fn_ransac", "n": 2000, "batch": 1, "robust": "magsac"})
        shipped = {"n": 2000, "batch": 1, "shipped": True}
        if SHIPPED_WEIGHTS.is_file():
            record("shipped/forward/N=2000", {"kind": "forward", **shipped})
            record("shipped/forward_compiled/N=2000", {"kind": "forward_compiled", **shipped})
            for pair in range(3):
                record(f"shipped/fn+ransac/N=2000/pair={pair}", {"kind": "fn_ransac", "pair": pair, **shipped})
                record(f"shipped/fn+usac/N=2000/pair={pair}", {"kind": "fn_ransac", "robust": "usac", "pair": pair,
                                                               **shipped})
                record(f"shipped/fn+usac-compiled/N=2000/pair={pair}",
                       {"kind": "fn_ransac", "robust": "usac", "compile": True, "pair": pair, **shipped})
                record(f"shipped/usac/N=2000/pair={pair}", {"kind": "usac", "pair": pair, **shipped})
                record(f"shipped/fn+magsac/N=2000/pair={pair}", {"kind": "fn_ransac", "robust": "magsac", "pair": pair,
                                                                 **shipped})
                record(f"shipped/magsac/N=2000/pair={pair}", {"kind": "magsac", "pair": pair, **shipped})
                record(f"shipped/ransac/N=2000/pair={pair}", {"kind": "ransac", "pair": pair, **shipped})
        record("opencv-ransac/N=2000", {"kind": "ransac", "n": 2000, "batch": 1})
        record("opencv-magsac/N=2000", {"kind": "magsac", "n": 2000, "batch": 1})
        # The same FN / OA comparisons interleaved in one process (a, b, b, a, ...): robust to a changing load.
        oa = {"model": {"level2": "oa"}}
        record("versus-oa/filter/N=2000", {"kind": "versus", "a": {"kind": "filter", "n": 2000, "batch": 1},
                                           "b": {"kind": "filter", "n": 2000, "batch": 1, **oa}})
        record(f"versus-oa/filter/B={b}xN={n}", {"kind": "versus", "a": {"kind": "filter", "n": n, "batch": b},
                                                 "b": {"kind": "filter", "n": n, "batch": b, **oa}})
        record(f"versus-oa/train_step/B={b}xN={n}",
               {"kind": "versus", "warmup": 1, "repeats": max(4, repeats // 2),
                "a": {"kind": "train_step", "n": n, "batch": b}, "b": {"kind": "train_step", "n": n, "batch": b, **oa}})
        if args.oanet_code is not None:
            for name, spec in published_code_rows(args.oanet_code, big_batch):
                record(name, spec)
        for name, level2 in (("train_step", "fn"), ("train_step-oa", "oa")):
            shape = {"model": {"level2": level2}} if level2 == "oa" else {}
            record(f"{name}/B={b}xN={n}", {"kind": "train_step", "n": n, "batch": b, "repeats": max(3, repeats // 2),
                                           "warmup": 1, **shape})
        record("matmul/128x128xN=64000", {"kind": "matmul", "n": 64000, "batch": 1})
        if not args.quick:
            record("forward_compiled/N=2000", {"kind": "forward_compiled", "n": 2000, "batch": 1})
        if device == "cpu" and f"data/B={b}xN={n}".startswith(prefixes):
            with tempfile.TemporaryDirectory() as folder:
                from kornia_fn.data.synthetic import SyntheticConfig, generate_synthetic_split

                path = Path(folder) / "bench.hdf5"
                generate_synthetic_split(path, 4 * b, SyntheticConfig(num_correspondences=n), seed=0, progress=False)
                for workers in (0, 2):
                    record(f"data/B={b}xN={n}/workers={workers}",
                           {"kind": "data", "n": n, "batch": b, "path": str(path), "workers": workers,
                            "repeats": 3 * repeats})
        results["devices"][device] = res
        results["devices"][device]["derived"] = _derived(res, sizes, big_batch)
    results["machine"]["load_average_1_5_15_min_at_end"] = os.getloadavg()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1))
    _plot(results, args.out.with_suffix(".png"), sizes)
    print(json.dumps({d: r["derived"] for d, r in results["devices"].items()}, indent=1))


def published_code_rows(path: Path, big_batch: tuple[int, int]) -> list[tuple[str, dict]]:
    """The rows of ``--oanet-code``: OANet's published network interleaved with FN-Net and the OA-shaped network.

    Each row times, in turn on the same input, ``oanet_code`` (the published ``OANet``, network and its eight-point),
    ``forward-oa`` and ``forward`` (this repository's ``FNNet(level2="oa")`` and ``FNNet()``, network and
    eight-point) and ``filter`` / ``filter-oa`` (``FNFilter`` end to end, pixels in, pose out; ``filter`` is what
    ``FNFilter(pretrained=False)`` builds). Ratios are to the published network.
    """
    b, n = big_batch
    rows = []
    for batch, size in ((1, 2000), (b, n)):
        works = {"oanet_code": {"kind": "oanet_code", "path": str(Path(path).expanduser().resolve())},
                 "forward-oa": {"kind": "forward", "model": {"level2": "oa"}}, "forward": {"kind": "forward"},
                 "filter": {"kind": "filter"}, "filter-oa": {"kind": "filter", "model": {"level2": "oa"}}}
        name = "published-oanet/N=2000" if batch == 1 else f"published-oanet/B={batch}xN={size}"
        rows.append((name, {"kind": "interleaved", "n": size, "batch": batch, "reference": "oanet_code",
                            "works": {key: {"n": size, "batch": batch, **work} for key, work in works.items()}}))
    return rows


def _median(res: dict, key: str) -> float:
    return res.get(key, {}).get("median_s", float("nan"))


def _sum_over_pairs(res: dict, prefix: str) -> float:
    """Total of the per-pair medians of the rows ``prefix/pair=k`` (NaN when there are none)."""
    values = [r["median_s"] for k, r in res.items() if k.startswith(prefix + "/pair=") and "median_s" in r]
    return sum(values) if values else float("nan")


def _derived(res: dict, sizes: tuple, big_batch: tuple) -> dict:
    b, n = big_batch
    out = {
        "fn_ransac_over_magsac_N2000": _median(res, "fn+ransac/N=2000") / _median(res, "opencv-magsac/N=2000"),
        "fn_ransac_over_ransac_N2000": _median(res, "fn+ransac/N=2000") / _median(res, "opencv-ransac/N=2000"),
        "fn_magsac_over_magsac_N2000": _median(res, "fn+magsac/N=2000") / _median(res, "opencv-magsac/N=2000"),
        "shipped_fn_ransac_over_magsac_N2000": _sum_over_pairs(res, "shipped/fn+ransac/N=2000")
        / _sum_over_pairs(res, "shipped/magsac/N=2000"),
        "shipped_fn_magsac_over_magsac_N2000": _sum_over_pairs(res, "shipped/fn+magsac/N=2000")
        / _sum_over_pairs(res, "shipped/magsac/N=2000"),
        "shipped_fn_usac_over_magsac_N2000": _sum_over_pairs(res, "shipped/fn+usac/N=2000")
        / _sum_over_pairs(res, "shipped/magsac/N=2000"),
        "shipped_fn_usac_compiled_over_magsac_N2000": _sum_over_pairs(res, "shipped/fn+usac-compiled/N=2000")
        / _sum_over_pairs(res, "shipped/magsac/N=2000"),
        f"t{sizes[-1]}_over_t2000": _median(res, f"forward/N={sizes[-1]}") / _median(res, "forward/N=2000"),
        "train_steps_per_s": 1 / _median(res, f"train_step/B={b}xN={n}"),
        "filter_fn_over_oa_N2000": _median(res, "filter/N=2000") / _median(res, "filter-oa/N=2000"),
        f"filter_fn_over_oa_B{b}": _median(res, f"filter/B={b}xN={n}") / _median(res, f"filter-oa/B={b}xN={n}"),
        f"train_step_fn_over_oa_B{b}": _median(res, f"train_step/B={b}xN={n}")
        / _median(res, f"train_step-oa/B={b}xN={n}"),
        f"filter_B{2 * b}_over_B{b}": _median(res, f"filter/B={2 * b}xN={n}") / _median(res, f"filter/B={b}xN={n}"),
        "filter_bf16_over_fp32_N2000": _median(res, "filter_bf16/N=2000") / _median(res, "filter/N=2000"),
        f"filter_bf16_over_fp32_B{b}": _median(res, f"filter_bf16/B={b}xN={n}") / _median(res, f"filter/B={b}xN={n}"),
        "filter_compile_speedup_N2000": _median(res, "filter/N=2000") / _median(res, "filter_compiled/N=2000"),
    }
    for key, value in res.items():
        if key.startswith("versus-oa/") and "a_over_b" in value:
            out[f"interleaved_fn_over_oa/{key[len('versus-oa/'):]}"] = value["a_over_b"]
    for key, value in res.items():
        if key.startswith("published-oanet/") and "medians_s" in value:
            suffix, medians = key[len("published-oanet/"):], value["medians_s"]
            out[f"interleaved_fn_over_oa/published-oanet/{suffix}"] = medians["filter"] / medians["filter-oa"]
            for name in ("forward", "forward-oa", "filter", "filter-oa"):
                out[f"{name}_over_published_oanet/{suffix}"] = value["over_reference"][name]
    for workers in (0, 2):
        key = f"data/B={b}xN={n}/workers={workers}"
        if key in res:
            out[f"loader_over_train_rate_workers={workers}"] = _median(res, f"train_step/B={b}xN={n}") / _median(res, key)
    forward = res.get("forward/N=2000", {})
    if "flops" in forward:
        out["forward_flops_per_correspondence"] = forward["flops"] / 2000
        achieved = forward["flops"] / forward["median_s"]
        matmul = res.get("matmul/128x128xN=64000", {})
        if "flops" in matmul:
            peak = matmul["flops"] / matmul["median_s"]
            out["forward_gflops"] = achieved / 1e9
            out["matmul_gflops"] = peak / 1e9
            out["forward_share_of_matmul_throughput"] = achieved / peak
    big = res.get(f"forward/N={sizes[-1]}", {})
    if "peak_memory_bytes" in big:
        out[f"peak_memory_MiB_N{sizes[-1]}"] = big["peak_memory_bytes"] / 2**20
    return out


def _plot(results: dict, path: Path, sizes: tuple) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    for device, res in results["devices"].items():
        ms = [1000 * _median(res, f"forward/N={n}") for n in sizes]
        ax.loglog(sizes, ms, "o-", label=f"FNNet forward ({device})")
        linear = [ms[sizes.index(2000)] * n / 2000 for n in sizes] if 2000 in sizes else None
        if linear:
            ax.loglog(sizes, linear, ":", color="gray", label="linear in N (from N=2000)" if device == "cpu" else None)
    ax.set_xlabel("correspondences N (batch 1)")
    ax.set_ylabel("median latency (ms)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


if __name__ == "__main__":
    main()
