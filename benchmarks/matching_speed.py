"""The putative matching of the tools (every keypoint's nearest neighbour, ratio and mutual flag) against the routes
it replaced: the row blocks' ``topk`` / ``min`` pass (``kornia_fn.matching._blocked_nn_ratio``, before 2026-12-25)
and :func:`torch.cdist` with Kornia's ``match_snn`` / ``match_mnn`` on that matrix.

    .venv/bin/python benchmarks/matching_speed.py                      # the temple's first 8 images, 1 and 2 threads
    .venv/bin/python benchmarks/matching_speed.py --images DIR --max-size 1024

OpenCV SIFT (``--num-features``, 2000 by default, the tools' images at most ``--max-size``) on each image, then for
each pair of consecutive images both routes one after the other in alternating order, ``--repeats`` times after a
warm-up; the results are checked equal before any timing. Prints per thread count the median milliseconds per pair
of each route and each one's ratio to ``match_nn_ratio``. Only ratios within one run mean anything on a shared machine.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch
import kornia.feature as KF

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from kornia_fn.matching import _blocked_nn_ratio, match_nn_ratio  # noqa: E402
from kornia_fn.io.images import read_image  # noqa: E402
from kornia_fn.tools.features import image_features  # noqa: E402


def former_route(desc0: torch.Tensor, desc1: torch.Tensor):
    """torch.cdist, then Kornia's matchers on that one matrix (what match_nn_ratio computed before)."""
    dm = torch.cdist(desc0[None], desc1[None])[0]
    ratio, snn = KF.match_snn(desc0, desc1, th=1.0, dm=dm)
    _, mnn = KF.match_mnn(desc0, desc1, dm=dm)
    return snn, ratio, mnn


def _same(desc0: torch.Tensor, desc1: torch.Tensor) -> bool:
    """The same matches, ratios and mutual pairs (a row whose nearest is tied, ratio 1, takes the first column in
    match_nn_ratio, topk's pick in match_snn)."""
    idxs, ratio, mutual = match_nn_ratio(desc0, desc1)
    snn, snn_ratio, mnn = former_route(desc0, desc1)
    untied = snn[snn_ratio[:, 0] < 1]
    blocked = _blocked_nn_ratio(desc0, desc1)
    return (torch.equal(ratio[snn[:, 0]], snn_ratio[:, 0]) and torch.equal(idxs[untied[:, 0]], untied)
            and sorted(map(tuple, idxs[mutual].tolist())) == sorted(map(tuple, mnn.tolist()))
            and all(torch.equal(a, b) for a, b in zip((idxs, ratio, mutual), blocked)))


def time_pairs(descriptors: list[torch.Tensor], repeats: int) -> dict[str, list[float]]:
    routes = {"match_nn_ratio": match_nn_ratio, "row blocks (topk, min)": _blocked_nn_ratio,
              "cdist + match_snn + match_mnn": former_route}
    times: dict[str, list[float]] = {name: [] for name in routes}
    for desc0, desc1 in zip(descriptors, descriptors[1:]):
        for route in routes.values():
            route(desc0, desc1)  # warm-up
        for repeat in range(repeats):
            order = list(routes)[repeat % 3:] + list(routes)[:repeat % 3]
            for name in order:
                begin = time.perf_counter()
                routes[name](desc0, desc1)
                times[name].append(1000 * (time.perf_counter() - begin))
    return times


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--images", type=Path, default=ROOT / "tests" / "data" / "temple")
    parser.add_argument("--count", type=int, default=8, help="images (their consecutive pairs are timed)")
    parser.add_argument("--num-features", type=int, default=2000)
    parser.add_argument("--max-size", type=int, default=1600)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args(argv)

    paths = sorted(p for p in args.images.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png"))[:args.count]
    if len(paths) < 2:
        parser.error(f"{args.images}: fewer than two images")
    descriptors = [image_features(read_image(path, args.max_size)[0], "opencv-sift", args.num_features)[1]
                   for path in paths]
    if not all(_same(d0, d1) for d0, d1 in zip(descriptors, descriptors[1:])):
        print("the two routes differ", file=sys.stderr)
        return 1
    sizes = ", ".join(str(d.shape[0]) for d in descriptors)
    print(f"{len(paths)} images of {args.images} ({sizes} descriptors), {len(paths) - 1} pairs x {args.repeats}")
    for threads in args.threads:
        torch.set_num_threads(threads)
        times = time_pairs(descriptors, args.repeats)
        medians = {name: statistics.median(values) for name, values in times.items()}
        new = medians["match_nn_ratio"]
        print(f"{threads} thread(s): " + ", ".join(
            f"{name} {value:.1f} ms" + ("" if name == "match_nn_ratio" else f" ({value / new:.2f}x)")
            for name, value in medians.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
