"""The weights shipped in the package: they load offline and work on real images (the Middlebury temple ring)."""

import pytest
import torch
from conftest import TEMPLE, temple_image

from kornia_fn import FNFilter
from kornia_fn.pretrained import CheckpointReadError, PRETRAINED_WEIGHTS

SIFT_WEIGHTS = PRETRAINED_WEIGHTS["sift"]



def test_shipped_weights_load_with_weights_only():
    checkpoint = torch.load(SIFT_WEIGHTS, map_location="cpu", weights_only=True)
    assert checkpoint["side_info"] == ["ratio", "mutual"]
    fn = FNFilter(pretrained="sift")
    assert fn.side_info == ("ratio", "mutual")
    assert all(p.dtype == torch.float32 for p in fn.parameters())
    assert fn.model.config == checkpoint["config"]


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
