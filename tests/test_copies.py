"""benchmarks/copies.py: the network changes no dtype on its hot path (issue #12: no dtype round trips).

A copy between float dtypes of a tensor (not a 0-dim scalar) from ``layers.py`` or ``model.py`` would be a round
trip of the features; the float64 ones of the eight-point (``geometry.py``) and of Kornia's pose are by design.
"""

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "copies.py"
spec = importlib.util.spec_from_file_location("benchmarks_copies", SCRIPT)
copies = importlib.util.module_from_spec(spec)
spec.loader.exec_module(copies)

FLOAT_CHANGES = {"float -> double", "double -> float"}
SMALL = {"channels": 32, "clusters": 16}  # both level-2 kinds below: FN blocks and OAFilters


def _float_changes(result):
    return [row for row in result["copy_calls_by_caller"] if row["dtype"] in FLOAT_CHANGES and row["shape"] != "[]"]


@pytest.mark.parametrize("level2", ["fn", "oa"])
def test_float32_features_stay_float32_in_the_network(level2):
    result = copies.profile_copies(n=64, batch=2, dtype="float32", level2=level2, **SMALL)
    assert result["ops"]["aten::copy_"]["calls"] > 0  # the profile saw the forward
    changes = _float_changes(result)
    assert changes, "the eight-point runs in float64: its casts must be seen"
    assert all("geometry.py" in row["caller"] or row["caller"].startswith("kornia/") for row in changes), changes
    assert not [row for row in changes if "layers.py" in row["caller"] or "model.py" in row["caller"]]


def test_float64_runs_without_any_float_cast():
    result = copies.profile_copies(n=64, batch=1, dtype="float64", **SMALL)
    assert [row for row in result["copy_calls_by_caller"] if row["dtype"] in FLOAT_CHANGES] == []
