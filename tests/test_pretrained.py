"""The weights shipped in the package: they load offline and work on real images (the Middlebury temple ring)."""

import pickle

import pytest
import torch
from conftest import TEMPLE, TINY, temple_image

from kornia_fn import FNFilter, FNNet
from kornia_fn.errors import InputError
from kornia_fn.pretrained import CheckpointContentError, CheckpointReadError, PRETRAINED_WEIGHTS, save_checkpoint

SIFT_WEIGHTS = PRETRAINED_WEIGHTS["sift"]



def test_shipped_weights_load_with_weights_only():
    checkpoint = torch.load(SIFT_WEIGHTS, map_location="cpu", weights_only=True)
    assert checkpoint["side_info"] == ["ratio", "mutual"]
    fn = FNFilter(pretrained="sift")
    assert fn.side_info == ("ratio", "mutual")
    assert all(p.dtype == torch.float32 for p in fn.parameters())
    assert fn.model.config == checkpoint["config"]


def test_pretrained_true_runs_the_sift_weights_on_ratio_and_mutual_and_any_otherwise():
    from kornia_fn.data.synthetic import make_two_view

    g = make_two_view(batch=1, n=300, dtype=torch.float32, seed=5, outliers=0.5)
    data = {"keypoints0": g["kp0"], "keypoints1": g["kp1"], "K0": g["K"], "K1": g["K"]}
    sift_data = {**data, "ratio": torch.rand(1, 300, generator=torch.Generator().manual_seed(0)),
                 "mutual": (torch.arange(300) % 3 > 0).float()[None]}
    fn = FNFilter(pretrained=True)
    assert fn.side_info == () and fn.side_model_info == ("ratio", "mutual") and not fn.training
    with torch.inference_mode():
        both = {"any": fn(data)["logits"], "any_weights": fn.last_weights}
        both.update(sift=fn(sift_data)["logits"], sift_weights=fn.last_weights)
        only_ratio = fn({**data, "ratio": sift_data["ratio"]})["logits"]
        any_logits = FNFilter(pretrained="any")(sift_data)["logits"]  # an explicit choice ignores the side inputs
        sift_logits = FNFilter(pretrained="sift")(sift_data)["logits"]
    assert both["any_weights"] == "any" and both["sift_weights"] == "sift"
    assert torch.equal(both["any"], any_logits) and torch.equal(both["sift"], sift_logits)
    assert torch.equal(only_ratio, any_logits)  # both side inputs are needed for the sift weights
    assert not torch.allclose(both["any"], both["sift"])


def test_a_truncated_copy_gives_a_clear_error(tmp_path):
    broken = tmp_path / "broken.pt"
    broken.write_bytes(SIFT_WEIGHTS.read_bytes()[:1000])
    with pytest.raises(ValueError, match="could not be read"):
        FNFilter(pretrained=broken)


@pytest.mark.parametrize("pair", [(temple_image(1), temple_image(2)), (temple_image(15), temple_image(16))])
def test_temple_neighbours_pose_under_5_degrees(pair):
    """OpenCV SIFT 2000, nearest-neighbour matches with ratio and mutual flags: FNFilter's pose, and RANSAC on its inliers."""
    from kornia_fn.geometry import ground_truth_motion
    from kornia_fn.io import read_image, read_middlebury_par
    from kornia_fn.matching import opencv_sift_matches
    from kornia_fn.metrics import pose_error
    from kornia_fn.ransac import relative_pose as robust_relative_pose

    cameras = read_middlebury_par(TEMPLE / "templeSR_par.txt")
    a, b = cameras[pair[0]], cameras[pair[1]]
    R_gt, t_gt = ground_truth_motion(a.R, a.t, b.R, b.t)
    m = opencv_sift_matches(read_image(TEMPLE / pair[0])[0], read_image(TEMPLE / pair[1])[0], num_features=2000)
    fn = FNFilter(pretrained="sift").eval()
    K0, K1 = a.K.float(), b.K.float()
    with torch.inference_mode():
        out = fn({**m, "K0": K0, "K1": K1})
    from kornia_fn.geometry import normalize_keypoints

    x0 = normalize_keypoints(m["keypoints0"][None], K0[None])
    x1 = normalize_keypoints(m["keypoints1"][None], K1[None])
    fit = robust_relative_pose(x0, x1, "ransac", out["network_inliers"][None], protocol="paper")
    error = float(pose_error(fit.R, fit.t, R_gt[None].float(), t_gt.reshape(1, 3, 1).float())[0])
    assert fit.valid.all() and error < 5.0, error
    own = float(pose_error(out["R"], out["t"], R_gt[None].float(), t_gt.reshape(1, 3, 1).float())[0])
    assert out["valid"].all() and own < 5.0, own  # the module's own pose: its guided robust step


def test_temple_verdict_true_for_neighbours_false_for_the_far_side():
    """One batched call: views 1-2 (23 degrees apart) are verified with a good pose, views 1-16 (165 degrees, the
    temple's other side) are not, in the essential and the fundamental mode."""
    from kornia_fn.geometry import ground_truth_motion
    from kornia_fn.io import read_image, read_middlebury_par
    from kornia_fn.matching import concat_matches, opencv_sift_matches
    from kornia_fn.metrics import pose_error

    cameras = read_middlebury_par(TEMPLE / "templeSR_par.txt")
    pairs = [(temple_image(1), temple_image(2)), (temple_image(1), temple_image(16))]
    data = concat_matches([opencv_sift_matches(read_image(TEMPLE / a)[0], read_image(TEMPLE / b)[0],
                                               num_features=2000) for a, b in pairs])
    K = torch.stack([cameras[a].K.float() for a, _ in pairs])
    fn = FNFilter(pretrained=True)
    with torch.inference_mode():
        out = fn({**data, "K0": K, "K1": K})
        uncalibrated = fn({**data, "image_size0": torch.tensor([640, 480]), "image_size1": torch.tensor([640, 480])})
    assert out["valid"].tolist() == [True, True] and out["verified"].tolist() == [True, False]
    assert out["verification_score"][1] < 40.0 <= out["verification_score"][0]
    a, b = cameras[pairs[0][0]], cameras[pairs[0][1]]
    R_gt, t_gt = ground_truth_motion(a.R, a.t, b.R, b.t)
    assert float(pose_error(out["R"][:1], out["t"][:1], R_gt[None].float(), t_gt.reshape(1, 3, 1).float())) < 5.0
    assert uncalibrated["mode"] == "fundamental" and uncalibrated["verified"].tolist() == [True, False]


class _RunsCode:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({str(self.marker)!r}, 'w').write('ran')",))


def test_a_checkpoint_whose_pickle_runs_code_is_refused(tmp_path):
    marker = tmp_path / "marker"
    crafted = tmp_path / "crafted.pt"
    torch.save({"format": "kornia_fn.checkpoint.v1", "config": {}, "state_dict": {}, "x": _RunsCode(marker)}, crafted)
    with pytest.raises(CheckpointReadError, match=r"crafted\.pt could not be read safely and is refused: loading it "
                                                  r"would run code .*\(exec\)"):
        FNFilter(pretrained=crafted)
    assert not marker.exists()
    text = tmp_path / "notes.pt"
    text.write_text("notes")
    with pytest.raises(CheckpointReadError, match=r"notes\.pt could not be read: it is not a torch file") as error:
        FNFilter(pretrained=text)
    assert not error.value.truncated


def _tiny_checkpoint(path, **changes):
    """A tiny FNFilter checkpoint at ``path``, its content entries replaced by ``changes``."""
    save_checkpoint(path, FNNet(**TINY))
    content = torch.load(path, weights_only=True)
    content.update(changes)
    torch.save(content, path)
    return path


def test_an_integer_state_dict_or_one_that_is_not_a_dict_of_tensors_is_refused(tmp_path):
    good = _tiny_checkpoint(tmp_path / "good.pt")
    state = torch.load(good, weights_only=True)["state_dict"]
    as_int = _tiny_checkpoint(tmp_path / "int.pt", state_dict={k: v.long() for k, v in state.items()})
    with pytest.raises(CheckpointContentError, match=r"int\.pt holds weights of the wrong dtype: .*torch.int64, the "
                                                     r"network's is torch.float32"):
        FNFilter(pretrained=as_int)  # loaded, 99.5 % of the parameters would be 0
    text = _tiny_checkpoint(tmp_path / "text.pt", state_dict="weights")
    with pytest.raises(CheckpointContentError, match="'state_dict' must be a dict of tensors, got str"):
        FNFilter(pretrained=text)
    assert FNFilter(pretrained=good).model.config["channels"] == TINY["channels"]


@pytest.mark.parametrize("config, message", [
    ({**TINY, "channels": -4}, "channels must be an integer >= 1, got -4"),
    ({**TINY, "clusters": 0}, "clusters must be an integer >= 1, got 0"),
    ({**TINY, "width": 3}, "has an invalid config: .*width"),
    ("channels=16", "'config' must be a dict, got str"),
])
def test_a_bad_config_is_an_input_error_naming_the_file(tmp_path, config, message):
    path = _tiny_checkpoint(tmp_path / "bad.pt", config=config)
    with pytest.raises(InputError, match=rf"FNFilter checkpoint .*bad\.pt.*{message}"):
        FNFilter(pretrained=path)


def test_foreign_files_and_nan_weights_are_input_errors_and_value_errors(tmp_path):
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.ones(3)}, foreign)
    net = FNNet(**TINY)
    with torch.no_grad():
        net.stages[0].embed.weight.fill_(float("nan"))
    nan = tmp_path / "nan.pt"
    save_checkpoint(nan, net)
    missing = _tiny_checkpoint(tmp_path / "missing.pt")
    content = torch.load(missing, weights_only=True)
    del content["state_dict"]
    torch.save(content, missing)
    for path, message in ((foreign, "is not a kornia_fn checkpoint"), (nan, "holds NaN or inf weights"),
                          (missing, "has no 'state_dict' entry")):
        with pytest.raises(CheckpointContentError, match=message) as error:
            FNFilter(pretrained=path)
        assert isinstance(error.value, InputError) and isinstance(error.value, ValueError)


@pytest.mark.parametrize("protocol", [0, 4])
def test_a_plain_pickle_that_would_run_code_says_so(tmp_path, protocol):
    marker = tmp_path / "marker"
    crafted = tmp_path / "crafted.pkl"
    crafted.write_bytes(pickle.dumps({"state_dict": _RunsCode(marker)}, protocol=protocol))
    with pytest.raises(CheckpointReadError, match=r"crafted\.pkl is refused: it is a pickle that would run code when "
                                                  r"loaded \(it calls (__builtin__|builtins)\.exec\)"):
        FNFilter(pretrained=crafted)
    assert not marker.exists()


def test_a_folder_says_it_is_one_and_names_the_checkpoints_it_holds(tmp_path, capsys):
    from kornia_fn.tools.match import main

    runs = tmp_path / "runs"
    runs.mkdir()
    with pytest.raises(CheckpointReadError, match=r"FNFilter checkpoint .*runs is a folder, not a file: pass the "
                                                  r"checkpoint file itself \(a \.pt or \.ckpt file\)\.$"):
        FNFilter(pretrained=runs)
    (runs / "best.pt").write_bytes(b"")
    (runs / "notes.txt").write_text("x")
    with pytest.raises(CheckpointReadError, match=r"is a folder, not a file: .*; it holds best\.pt\.$"):
        FNFilter(pretrained=str(runs))
    with pytest.raises(SystemExit, match=r"kornia-fn match: FNFilter checkpoint .*runs is a folder"):
        main([str(TEMPLE / temple_image(1)), str(TEMPLE / temple_image(2)), "--pretrained", str(runs)])
