"""benchmarks/seed_spread.py: every seed is scored, and the methods it runs take the pairs as prepared."""

import importlib.util
import sys
from pathlib import Path

import torch

from kornia.geometry.conversions import axis_angle_to_rotation_matrix

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "seed_spread.py"
sys.path.insert(0, str(SCRIPT.parent))  # the script imports its sibling tune_guided, as when run from benchmarks/
spec = importlib.util.spec_from_file_location("seed_spread", SCRIPT)
spread_script = importlib.util.module_from_spec(spec)
spec.loader.exec_module(spread_script)


def test_each_seed_gets_its_own_score():
    R = torch.eye(3, dtype=torch.float64)[None]
    t = torch.tensor([[[1.0], [0.0], [0.0]]], dtype=torch.float64)
    data = [(None, None, R, t, None)] * 4

    def fit(xs, w, focal, seed):  # seed s: a rotation error of 2 s degrees
        angle = torch.tensor([[0.0, 0.0, 2.0 * seed]], dtype=torch.float64).deg2rad()
        return axis_angle_to_rotation_matrix(angle), t

    scores = spread_script.spread(fit, data, seeds=4)
    assert scores["mAP@5"] == [100.0, 100.0, 100.0, 0.0]
    assert scores["AUC@5"][0] == 100.0 and scores["AUC@5"][0] > scores["AUC@5"][1] > scores["AUC@5"][2] > 0.0


def test_the_methods_fit_a_known_pair(two_view):
    g = two_view(batch=1, n=100, seed=2)
    xs = torch.cat([g["x0"], g["x1"]], dim=-1)
    weights, focal = torch.full((1, 100), 0.9, dtype=torch.float64), torch.tensor([600.0], dtype=torch.float64)
    for name, fit in spread_script.METHODS.items():
        scores = spread_script.spread(fit, [(xs, weights, g["R"], g["t"], focal)], seeds=2)
        assert scores["mAP@5"] == [100.0, 100.0], name
