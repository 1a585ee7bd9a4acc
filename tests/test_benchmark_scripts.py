"""The lasting benchmark scripts still start: each answers ``--help`` (run in a child process: no benchmark script is
imported by the tests; what they measure is the library, tested by the other files)."""

import subprocess
import sys
from pathlib import Path

import torch

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
SCRIPTS = ("run.py", "results.py", "baselines.py", "breakdown.py", "precision.py", "fundamental.py", "copies.py",
           "real_pose.py", "pose_speed.py", "pose_diagnosis.py", "collection_scaling.py", "reconstruction.py",
           "reconstruction_stages.py", "verification.py", "e2e_aliked.py", "matching_speed.py",
           "colmap_alone.py", "reconstruction_wall.py")

#: One interpreter for all (torch is imported once): each script runs as ``__main__`` with ``--help``.
CHILD = """
import runpy, sys
for script in sys.argv[1:]:
    sys.argv = [script, "--help"]
    try:
        runpy.run_path(script, run_name="__main__")
    except SystemExit as stop:
        if stop.code not in (0, None):
            raise
    else:
        raise SystemExit(script + ": --help did not stop")
    print("usage-seen", script, flush=True)
"""


def test_lasting_benchmark_scripts_answer_help():
    scripts = [str(BENCHMARKS / name) for name in SCRIPTS]
    done = subprocess.run([sys.executable, "-c", CHILD, *scripts], capture_output=True, text=True, timeout=300,
                          cwd=BENCHMARKS.parent)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    for script in scripts:
        assert f"usage-seen {script}" in done.stdout
    assert done.stdout.count("usage:") == len(SCRIPTS)



def _totals(stdout: str) -> dict[str, str]:
    """The rows of real_pose.py's totals table by method: everything after the name."""
    return {line.split(" | ")[0].lstrip("| "): line.split(" | ", 1)[1] for line in stdout.splitlines()
            if line.startswith("| ") and not line.startswith("| method")}


def test_real_pose_candidate_runs_as_the_shipped_weights_it_would_replace(tmp_path):
    pretrained = Path(__file__).resolve().parents[1] / "kornia_fn" / "pretrained"
    command = [sys.executable, str(BENCHMARKS / "real_pose.py"), "--synthetic", "2", "--cache", str(tmp_path),
               "--no-baselines", "--totals-only", "--candidate-search-all", "--candidate",
               f"c_sift={pretrained / 'fn_net_sift.pt'}",
               f"c_any={pretrained / 'fn_net_any.pt'}"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=300, cwd=BENCHMARKS.parent)
    assert done.returncode == 0, done.stderr[-2000:]
    rows = _totals(done.stdout)
    # the shipped files as candidates: the very filters they would replace, the same numbers to the digit
    assert rows["FNFilter c_sift (own pose)"] == rows["FNFilter default (own pose)"]
    assert rows["c_sift inliers + PoseLib"] == rows["default inliers + PoseLib"]
    assert rows["FNFilter c_any (own pose)"] == rows["FNFilter any (own pose)"]
    # `any` has no ranked search: searching every inlier is what it runs anyway
    assert rows["FNFilter c_any/all (own pose)"] == rows["FNFilter any (own pose)"]
    assert "FNFilter c_sift/all (own pose)" in rows
    assert "'c_sift': ('sift', 'poselib')" in done.stdout and "'c_any': ('any', 'poselib')" in done.stdout


def test_real_pose_candidate_of_another_shape_is_refused(tmp_path):
    from kornia_fn import FNNet
    from kornia_fn.pretrained import save_checkpoint

    save_checkpoint(tmp_path / "small.pt", FNNet(side_channels=2, channels=16, clusters=4),
                    side_info=("ratio", "mutual"))
    done = subprocess.run([sys.executable, str(BENCHMARKS / "real_pose.py"), "--synthetic", "1", "--cache",
                           str(tmp_path), "--candidate", f"small={tmp_path / 'small.pt'}"],
                          capture_output=True, text=True, timeout=300, cwd=BENCHMARKS.parent)
    assert done.returncode != 0 and "network settings" in done.stderr and "channels" in done.stderr


def test_real_pose_roll_turns_camera_1_with_its_ground_truth(tmp_path):
    import importlib.util

    from kornia_fn.geometry import essential_from_pose, normalize_keypoints

    spec = importlib.util.spec_from_file_location("real_pose", BENCHMARKS / "real_pose.py")
    real_pose = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(real_pose)
    path = real_pose.synthetic_validation(2, tmp_path)

    def residuals(pair):  # x1^T E x0 of the pixel keypoints, normalized by the pair's K
        x0, x1 = (torch.nn.functional.pad(normalize_keypoints(kp.double(), K.double())[0], (0, 1), value=1.0)
                  for kp, K in ((pair["keypoints0"], pair["K0"]), (pair["keypoints1"], pair["K1"])))
        E = essential_from_pose(pair["R"], pair["t"].reshape(1, 3, 1))[0]
        return ((x1 @ E) * x0).sum(dim=1).abs()

    for plain, rolled in zip(real_pose.load_pairs(path), real_pose.load_pairs(path, roll_deg=90.0)):
        torch.testing.assert_close(rolled["keypoints0"], plain["keypoints0"])
        assert float((rolled["keypoints1"] - plain["keypoints1"]).abs().max()) > 10  # the image turned
        inlier = plain["labels"][0]
        torch.testing.assert_close(residuals(rolled), residuals(plain), atol=1e-4, rtol=1e-3)
        assert float(residuals(rolled)[inlier].max()) < 1e-2
    for plain, both in zip(real_pose.load_pairs(path), real_pose.load_pairs(path, roll_deg=30.0, roll0_deg=30.0)):
        for key in ("keypoints0", "keypoints1"):  # both images turned
            assert float((both[key] - plain[key]).abs().max()) > 10
        torch.testing.assert_close(residuals(both), residuals(plain), atol=1e-4, rtol=1e-3)
        angle = torch.acos(((both["R"][0].trace() - 1) / 2).clamp(-1, 1))  # the same roll: the motion's angle kept
        torch.testing.assert_close(angle, torch.acos(((plain["R"][0].trace() - 1) / 2).clamp(-1, 1)))
