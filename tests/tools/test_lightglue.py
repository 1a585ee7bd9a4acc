"""``--matcher lightglue``: Kornia's LightGlue for ALIKED in the tools, its weights from the torch hub cache only.

LightGlue's ALIKED weights are not on this machine, so nothing here runs the published network: the loader is
tested on a file of random weights in LightGlue's ALIKED architecture (and on a missing or damaged one, with every
network connection refused), the matching on a tiny randomly initialised LightGlue, and the tools with a one-layer
LightGlue that passes the descriptors through in place of the loaded one (ALIKED-N16's weights from
``../shared/weights``, two or three temple views at 160 px, 100 keypoints).
"""

from __future__ import annotations

import json
import socket
from pathlib import Path

import kornia.feature as KF
import pytest
import torch
from conftest import PAR, TEMPLE, temple_folder, temple_image

from kornia_fn import FNFilter, InputError
from kornia_fn.matching import (
    MissingWeightsError,
    lightglue_checkpoint,
    lightglue_matches,
    load_lightglue,
    match_features,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")
WEIGHTS = Path(__file__).resolve().parents[2].parent / "shared" / "weights"
SMALL = ["--max-size", "160", "--num-features", "100"]


def tiny_glue() -> torch.nn.Module:
    """A randomly initialised one-layer LightGlue that keeps every mutual match (no threshold, no pruning)."""
    torch.manual_seed(0)
    return KF.LightGlue(features=None, input_dim=16, descriptor_dim=16, n_layers=1, num_heads=1,
                        filter_threshold=0.0, depth_confidence=-1, width_confidence=-1).eval()


@pytest.fixture
def offline(monkeypatch) -> None:
    """Every network connection fails the test: nothing may be downloaded."""
    def refuse(*args, **kwargs):
        raise AssertionError("a network connection was attempted")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)


@pytest.fixture
def empty_hub(tmp_path, monkeypatch, offline) -> Path:
    """A torch hub cache holding nothing (TORCH_HOME in a temporary folder)."""
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    return tmp_path / "torch" / "hub" / "checkpoints"


def test_lightglue_matches_are_a_filter_ready_dict_whose_idxs_index_the_keypoints() -> None:
    g = torch.Generator().manual_seed(1)
    height, width = 60, 100  # not square: LightGlue's (width, height) order matters
    kp0 = torch.rand(40, 2, generator=g) * torch.tensor([width - 1, height - 1])
    kp1 = torch.rand(30, 2, generator=g) * torch.tensor([width - 1, height - 1])
    desc0, desc1 = torch.randn(40, 16, generator=g), torch.randn(30, 16, generator=g)
    glue = tiny_glue()
    m = lightglue_matches(kp0, desc0, kp1, desc1, glue, (height, width), (height, width))
    assert sorted(m) == ["batch_indexes", "idxs", "keypoints0", "keypoints1", "scores"]
    n = m["idxs"].shape[0]
    assert 0 < n <= 30 and m["idxs"].dtype == torch.long
    assert torch.equal(m["keypoints0"], kp0[m["idxs"][:, 0]]) and torch.equal(m["keypoints1"], kp1[m["idxs"][:, 1]])
    assert bool((m["idxs"][:, 0].diff() > 0).all())  # in image 0's order, each keypoint once
    assert m["batch_indexes"].tolist() == [0] * n and m["scores"].shape == (n,)
    assert bool(((m["scores"] >= 0) & (m["scores"] <= 1)).all())
    size = torch.tensor([[width, height]])
    with torch.no_grad():  # LightGlue's own call on the same pair: the same matches and scores
        own = glue({"image0": {"keypoints": kp0[None], "descriptors": desc0[None], "image_size": size},
                    "image1": {"keypoints": kp1[None], "descriptors": desc1[None], "image_size": size}})
    order = own["matches"][0][:, 0].argsort()
    assert torch.equal(m["idxs"], own["matches"][0][order])
    torch.testing.assert_close(m["scores"], own["scores"][0][order])
    via = match_features("aliked", kp0, desc0, kp1, desc1, glue, (height, width), (height, width))
    assert torch.equal(via["idxs"], m["idxs"])
    K = torch.tensor([[100.0, 0.0, 50.0], [0.0, 100.0, 30.0], [0.0, 0.0, 1.0]])
    fn = FNFilter(pretrained=True).eval()
    with torch.inference_mode():
        out = fn({**m, "K0": K, "K1": K})
    assert fn.last_weights == "any" and out["weights"].shape == (n,)  # scores are no side input


def test_lightglue_matches_refuse_what_lightglue_cannot_take() -> None:
    kp, desc, glue = torch.rand(10, 2) * 50, torch.randn(10, 16), tiny_glue()
    wide = kp * torch.tensor([1.0, 0.3])  # keypoints of a 60x20 image (width x height)
    assert lightglue_matches(wide, desc, kp, desc, glue, (20, 60), (60, 60))["idxs"].shape[0] > 0
    with pytest.raises(InputError, match="of keypoints0 lie outside the 20x60 image"):  # given as (width, height)
        lightglue_matches(wide, desc, kp, desc, glue, (60, 20), (60, 60))
    with pytest.raises(InputError, match="NaN"):
        lightglue_matches(kp, desc.clone().fill_(float("nan")), kp, desc, glue, (60, 60), (60, 60))
    empty = lightglue_matches(kp, desc, torch.zeros(0, 2), torch.zeros(0, 16), glue, (60, 60), (60, 60))
    assert empty["idxs"].shape == (0, 2) and empty["scores"].shape == (0,) and empty["keypoints1"].shape == (0, 2)
    for features in ("aliked-t16", "opencv-sift"):
        with pytest.raises(ValueError, match="LightGlue matches"):
            match_features(features, kp, desc, kp, desc, glue, (60, 60), (60, 60))
    with pytest.raises(ValueError, match="sizes"):
        match_features("aliked", kp, desc, kp, desc, glue)


def test_missing_lightglue_weights_name_the_path_and_download_nothing(empty_hub) -> None:
    path = empty_hub / "aliked_lightglue_v0-1_arxiv-pth"
    assert lightglue_checkpoint("aliked") == path
    with pytest.raises(MissingWeightsError) as error:
        load_lightglue("aliked")
    message = str(error.value)
    assert f"{path} does not exist" in message and f"save it as {path}" in message and "TORCH_HOME" in message
    assert "https://github.com/cvg/LightGlue/releases/download/v0.1_arxiv/aliked_lightglue.pth" in message
    empty_hub.mkdir(parents=True)
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(MissingWeightsError, match="cannot be read as LightGlue's"):
        load_lightglue("aliked")
    torch.save({"unrelated": torch.zeros(2)}, path)  # a state dict of something else
    with pytest.raises(MissingWeightsError, match="parameters are not in the file"):
        load_lightglue("aliked")
    with pytest.raises(ValueError, match="no LightGlue weights"):
        load_lightglue("aliked-t16")


def test_lightglue_weights_load_from_the_hub_cache_in_the_published_layout(empty_hub) -> None:
    torch.manual_seed(0)
    conf = {key: value for key, value in KF.LightGlue.features["aliked"].items() if key != "weights"}
    reference = KF.LightGlue(features=None, **conf)
    # the published files name the layers self_attn.<i> / cross_attn.<i>; Kornia renames them on loading
    published = {}
    for key, value in reference.state_dict().items():
        for i in range(reference.conf.n_layers):
            key = key.replace(f"transformers.{i}.self_attn", f"self_attn.{i}")
            key = key.replace(f"transformers.{i}.cross_attn", f"cross_attn.{i}")
        published[key] = value
    assert any(key.startswith("self_attn.0.") for key in published)
    empty_hub.mkdir(parents=True)
    torch.save(published, empty_hub / "aliked_lightglue_v0-1_arxiv-pth")
    glue = load_lightglue("aliked")
    assert not glue.training and glue.conf.input_dim == 128  # ALIKED-N16's descriptors
    loaded = glue.state_dict()
    assert all(torch.equal(loaded[key], value) for key, value in reference.state_dict().items())


def run_usage_error(main, argv, capsys) -> str:
    with pytest.raises(SystemExit) as error:
        main(argv)
    assert error.value.code == 2  # argparse's usage error
    return capsys.readouterr().err


def test_the_tools_refuse_a_matcher_their_features_do_not_take(tmp_path, capsys) -> None:
    from kornia_fn.tools import dump, label, match, reconstruct

    image0, image1 = str(TEMPLE / temple_image(1)), str(TEMPLE / temple_image(2))
    sift = ["--features", "opencv-sift", "--matcher", "lightglue"]
    err = run_usage_error(match.main, [image0, image1, *sift], capsys)
    assert "--matcher lightglue is for ALIKED features" in err and "--features opencv-sift" in err
    err = run_usage_error(match.main, [image0, image1, "--features", "kornia-sift", "--matcher", "mnn"], capsys)
    assert "--matcher mnn is for ALIKED features" in err
    err = run_usage_error(match.main, [image0, image1, "--features", "aliked-t16", "--matcher", "lightglue"], capsys)
    assert "ALIKED-N16's 128-D descriptors" in err and "--features aliked-t16" in err
    results = tmp_path / "r.jsonl"
    run_usage_error(match.main, ["--images", str(TEMPLE), "--exhaustive", "--results", str(results), *sift], capsys)
    assert not results.exists()
    run_usage_error(dump.main, ["--images", str(TEMPLE), "--middlebury", str(PAR), "--out", str(tmp_path / "d.h5"),
                                *sift], capsys)
    run_usage_error(reconstruct.main, ["--images", str(TEMPLE), "--exhaustive", "--out", str(tmp_path / "o"), *sift],
                    capsys)
    err = run_usage_error(label.main, ["--images", str(TEMPLE), "--out", str(tmp_path / "l"), *sift], capsys)
    assert "--matcher lightglue is for ALIKED features" in err
    assert not any((tmp_path / name).exists() for name in ("d.h5", "o", "l"))
    side = ["--features", "aliked-t16", "--pretrained", "sift"]  # weights that read SIFT's ratio and mutual flag
    err = run_usage_error(reconstruct.main, ["--images", str(TEMPLE), "--exhaustive", "--out", str(tmp_path / "o"),
                                             *side], capsys)
    assert "--pretrained sift takes SIFT's side inputs" in err and not (tmp_path / "o").exists()
    err = run_usage_error(match.main, ["--images", str(TEMPLE), "--exhaustive", "--results", str(results), *side],
                          capsys)
    assert "give --pretrained any" in err and not results.exists()


def test_the_tools_refuse_missing_lightglue_weights_before_writing(empty_hub, tmp_path) -> None:
    from kornia_fn.tools import dump, match, reconstruct

    path = str(empty_hub / "aliked_lightglue_v0-1_arxiv-pth")
    images = temple_folder(tmp_path / "images", [temple_image(1), temple_image(2)])
    glue = ["--features", "aliked", "--matcher", "lightglue", *SMALL]
    with pytest.raises(SystemExit) as error:
        match.main([str(images / temple_image(1)), str(images / temple_image(2)), *glue])
    assert str(error.value.code).startswith("kornia-fn match: LightGlue weights not found: " + path)
    results = tmp_path / "r.jsonl"
    with pytest.raises(SystemExit, match="LightGlue weights not found"):
        match.main(["--images", str(images), "--exhaustive", "--results", str(results), *glue, "--no-progress"])
    assert not results.exists()
    with pytest.raises(SystemExit, match="LightGlue weights not found"):
        dump.main(["--images", str(TEMPLE), "--middlebury", str(PAR), "--out", str(tmp_path / "d.hdf5"), *glue])
    assert not (tmp_path / "d.hdf5").exists()
    pytest.importorskip("pycolmap")
    with pytest.raises(SystemExit, match="LightGlue weights not found"):
        reconstruct.main(["--images", str(images), "--exhaustive", "--out", str(tmp_path / "out"), *glue])
    assert not (tmp_path / "out").exists()


def test_the_matcher_is_a_setting_of_the_resumable_tools() -> None:
    from kornia_fn.tools import label, reconstruct

    base = ["--images", str(TEMPLE), "--out", "o", "--verifier", "colmap"]  # settings_of without weights
    settings = reconstruct.settings_of(reconstruct.parse_arguments([*base, "--exhaustive"]), None)
    assert settings["matcher"] is None  # the value of the files written before --matcher: they resume
    aliked = reconstruct.parse_arguments([*base, "--exhaustive", "--features", "aliked", "--matcher", "mnn"])
    assert reconstruct.settings_of(aliked, None)["matcher"] is None  # mnn is ALIKED's own matching
    glue = reconstruct.parse_arguments([*base, "--exhaustive", "--features", "aliked", "--matcher", "lightglue"])
    assert reconstruct.settings_of(glue, None)["matcher"] == "lightglue"
    assert label._settings(label.parse_arguments([*base, "--features", "aliked", "--matcher", "lightglue"])) \
        ["matcher"] == "lightglue"
    assert label._settings(label.parse_arguments(base))["matcher"] is None


def pass_through_glue(dim: int = 128) -> torch.nn.Module:
    """A one-layer LightGlue (no weights file) whose layers pass the descriptors through: its matches are the mutual
    best of the descriptors' dual-softmax similarity, plenty on real views, unlike a random network's."""
    glue = KF.LightGlue(features=None, input_dim=dim, descriptor_dim=dim, n_layers=1, num_heads=1,
                        filter_threshold=0.0, depth_confidence=-1, width_confidence=-1).eval()
    with torch.no_grad():
        for block in (glue.transformers[0].self_attn, glue.transformers[0].cross_attn):
            block.ffn[3].weight.zero_()
            block.ffn[3].bias.zero_()
        assignment = glue.log_assignment[0]
        assignment.final_proj.weight.copy_(4.0 * torch.eye(dim))
        assignment.final_proj.bias.zero_()
        assignment.matchability.weight.zero_()
        assignment.matchability.bias.zero_()
    return glue


@pytest.fixture
def glue_tools(empty_hub, monkeypatch) -> list[str]:
    """ALIKED-N16's weights in the hub cache, and the tools' LightGlue :func:`pass_through_glue` (no weights here)."""
    if not (WEIGHTS / "aliked-n16.pth").is_file():
        pytest.skip(f"ALIKED's weights are not in {WEIGHTS} (../shared/weights of the worktree)")
    empty_hub.mkdir(parents=True)
    (empty_hub / "aliked-n16.pth").symlink_to(WEIGHTS / "aliked-n16.pth")
    calls: list[str] = []  # one entry per load ("load aliked") and per pair matched ("pair")

    def fake(features, device="cpu"):
        calls.append(f"load {features}")
        glue = pass_through_glue().to(device)
        glue.register_forward_hook(lambda *_: calls.append("pair"))
        return glue

    monkeypatch.setattr("kornia_fn.tools.features.load_lightglue", fake)
    return calls


def test_match_two_images_and_a_collection_with_lightglue(glue_tools, tmp_path, capsys) -> None:
    from kornia_fn.tools.match import main

    images = temple_folder(tmp_path / "images", [temple_image(1), temple_image(2), temple_image(3)])
    glue = ["--features", "aliked", "--matcher", "lightglue", *SMALL]
    assert main([str(images / temple_image(1)), str(images / temple_image(2)), "--calib", str(PAR), *glue]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["matcher"] == "lightglue" and 0 < out["num_matches"] <= 100 and glue_tools == ["load aliked", "pair"]
    results = tmp_path / "r.jsonl"
    argv = ["--images", str(images), "--exhaustive", "--calib", str(PAR), "--results", str(results), "--no-progress"]
    glue_tools.clear()
    assert main([*argv, *glue]) == 0
    assert glue_tools.count("pair") == 3  # every pair of the collection through LightGlue
    lines = results.read_text().splitlines()
    assert json.loads(lines[0])["settings"]["matcher"] == "lightglue" and len(lines) == 4
    assert all(0 < json.loads(line)["num_matches"] <= 100 for line in lines[1:])
    before = results.read_bytes()
    with pytest.raises(SystemExit, match="matcher: 'lightglue' in the file, None now"):
        main([*argv, "--features", "aliked", "--matcher", "mnn", *SMALL])  # mutual matches not mixed in
    assert results.read_bytes() == before


def test_dump_and_reconstruct_with_lightglue(glue_tools, tmp_path, capsys) -> None:
    import h5py

    from kornia_fn.tools import dump, reconstruct

    out = tmp_path / "d.hdf5"
    assert dump.main(["--images", str(TEMPLE), "--middlebury", str(PAR), "--out", str(out), "--max-pairs", "1",
                      "--no-progress", "--features", "aliked", "--matcher", "lightglue", *SMALL]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["matcher"] == "lightglue" and summary["pairs_written"] == 1 and glue_tools.count("pair") == 1
    with h5py.File(out, "r") as file:
        mutuals, ratios = file["mutuals"]["0"][()], file["ratios"]["0"][()]
    assert mutuals.shape[0] == summary["pairs"][0]["matches"] and (mutuals == 1).all()  # LightGlue's are mutual
    assert ((ratios > 0) & (ratios <= 1)).all()
    pytest.importorskip("pycolmap")
    glue_tools.clear()
    images = temple_folder(tmp_path / "images", [temple_image(3), temple_image(4)])
    rec = tmp_path / "out"
    argv = ["--images", str(images), "--exhaustive", "--calib", str(PAR), "--out", str(rec), "--no-progress",
            "--num-threads", "1", "--features", "aliked", *SMALL]
    reconstruct.main([*argv, "--matcher", "lightglue"])
    assert json.loads((rec / "reconstruct.json").read_text())["settings"]["matcher"] == "lightglue"
    assert glue_tools == ["load aliked", "pair"]
    with pytest.raises(SystemExit, match="matcher: 'lightglue' stored, None now"):
        reconstruct.main(argv)  # ALIKED's mutual matches are not mixed into LightGlue's database
