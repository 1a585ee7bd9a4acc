"""The benchmark script's measurements run (no timing is asserted: speed lives in benchmarks/, not in tests)."""

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "run.py"
spec = importlib.util.spec_from_file_location("benchmarks_run", SCRIPT)
bench = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench)

TINY = {"channels": 16, "clusters": 4, "depth": 2, "level2_blocks": 1}


@pytest.mark.parametrize("kind", ["forward", "filter", "fn_ransac", "ransac", "magsac", "train_step", "matmul"])
def test_measurement_runs(kind):
    result = bench.measure({"kind": kind, "n": 200, "batch": 2 if kind == "train_step" else 1, "device": "cpu",
                            "warmup": 0, "repeats": 2, "count_flops": kind == "forward", "model": TINY})
    assert result["median_s"] > 0 and len(result["times_s"]) == 2
    if kind in ("forward", "matmul"):
        assert result["flops"] > 0


@pytest.mark.parametrize("extra", [{"model": {**TINY, "level2": "oa"}}, {"model": TINY, "autocast": "bfloat16"},
                                   {"model": TINY, "threads": 1}])
def test_filter_measurement_variants_run(extra):
    result = bench.measure({"kind": "filter", "n": 200, "batch": 2, "device": "cpu", "warmup": 0, "repeats": 2, **extra})
    assert result["median_s"] > 0 and len(result["times_s"]) == 2


def test_versus_interleaves_both_measurements():
    a = {"kind": "filter", "n": 200, "batch": 1, "model": TINY}
    b = {"kind": "filter", "n": 200, "batch": 1, "model": {**TINY, "level2": "oa"}}
    result = bench.measure({"kind": "versus", "device": "cpu", "warmup": 0, "repeats": 3, "a": a, "b": b})
    assert len(result["times_s"]) == len(result["b_times_s"]) == 3
    assert result["a_over_b"] == pytest.approx(result["median_s"] / result["b_median_s"])


def test_derived_ratios():
    res = {"fn+ransac/N=2000": {"median_s": 0.02}, "opencv-magsac/N=2000": {"median_s": 0.04},
           "opencv-ransac/N=2000": {"median_s": 0.01}, "forward/N=2000": {"median_s": 0.1, "flops": 4e9},
           "forward/N=16000": {"median_s": 0.7, "peak_memory_bytes": 2**30},
           "train_step/B=32xN=2000": {"median_s": 10.0}, "data/B=32xN=2000/workers=0": {"median_s": 0.1},
           "train_step-oa/B=32xN=2000": {"median_s": 20.0}, "filter/N=2000": {"median_s": 0.03},
           "filter-oa/N=2000": {"median_s": 0.06}, "filter/B=32xN=2000": {"median_s": 1.0},
           "filter-oa/B=32xN=2000": {"median_s": 4.0}, "filter/B=64xN=2000": {"median_s": 2.5},
           "versus-oa/filter/N=2000": {"median_s": 1.0, "b_median_s": 2.0, "a_over_b": 0.5},
           "matmul/128x128xN=64000": {"median_s": 0.02, "flops": 2 * 128 * 128 * 64000}}
    out = bench._derived(res, bench.SIZES, (32, 2000))
    assert out["fn_ransac_over_magsac_N2000"] == pytest.approx(0.5)
    assert out["t16000_over_t2000"] == pytest.approx(7.0)
    assert out["loader_over_train_rate_workers=0"] == pytest.approx(100.0)
    assert out["forward_flops_per_correspondence"] == pytest.approx(2e6)
    assert out["peak_memory_MiB_N16000"] == pytest.approx(1024)
    assert out["filter_fn_over_oa_N2000"] == pytest.approx(0.5)
    assert out["filter_fn_over_oa_B32"] == pytest.approx(0.25)
    assert out["train_step_fn_over_oa_B32"] == pytest.approx(0.5)
    assert out["filter_B64_over_B32"] == pytest.approx(2.5)
    assert out["interleaved_fn_over_oa/filter/N=2000"] == pytest.approx(0.5)
