"""``kornia-fn match --images DIR (--pairs FILE | --exhaustive) --results FILE``: collections, resume, errors.

Four views of the Middlebury temple ring (Seitz et al., CVPR 2006, tests/data/temple) at 240 pixels with 150 SIFT
keypoints, and a tiny random-weight checkpoint: the tests check the command's contract (a record per pair, resume,
settings, errors), not the quality of the poses.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from conftest import PAR, TEMPLE, temple_folder, temple_image

from kornia_fn.tools.features import FeatureCache
from kornia_fn import FNFilter
from kornia_fn.collection import ResultsFile, ResultsFileError, exhaustive_pairs, read_pairs, read_results
from kornia_fn.tools.match import MatchError, main

pytestmark = pytest.mark.usefixtures("one_torch_thread")
VIEWS = [temple_image(i) for i in (1, 2, 3, 4)]
SMALL = ["--max-size", "240", "--num-features", "150", "--no-progress"]
RECORD_KEYS = {"name0", "name1", "intrinsics", "num_matches", "num_inliers", "valid", "R", "t", "E", "F", "K0", "K1",
               "timings", "ground_truth", "verified", "verification_score", "no_parallax", "inlier_idxs", "image_sha256"}


@pytest.fixture(scope="module")
def checkpoint(tiny_checkpoints) -> Path:
    return tiny_checkpoints()


@pytest.fixture
def images(tmp_path: Path) -> Path:
    """A folder of four temple views (links to the fixture) and nothing else."""
    return temple_folder(tmp_path / "images", VIEWS)


@pytest.fixture
def network_calls(monkeypatch) -> list[int]:
    """The number of pairs of each FNFilter forward pass."""
    calls: list[int] = []
    forward = FNFilter.forward

    def counting(self, data):
        calls.append(int(data["K0"].shape[0]))
        return forward(self, data)

    monkeypatch.setattr(FNFilter, "forward", counting)
    return calls


def _match(argv: list, capsys) -> tuple[int, str]:
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err


def _lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_exhaustive_records_every_pair_batched_and_a_rerun_skips_them(images, checkpoint, tmp_path, capsys,
                                                                       network_calls) -> None:
    results = tmp_path / "r.jsonl"
    argv = ["--images", images, "--exhaustive", "--calib", PAR, "--results", results, "--pretrained", checkpoint,
            "--batch-size", "4", *SMALL]
    code, err = _match(argv, capsys)
    assert code == 0 and network_calls == [4, 2]  # 6 pairs in batches of 4
    header, records = read_results(results)
    assert header["settings"]["num_features"] == 150 and header["info"]["pairs"] == "exhaustive"
    assert [(r["name0"], r["name1"]) for r in records] == exhaustive_pairs(VIEWS)
    for record in records:
        assert set(record) == RECORD_KEYS
        assert 0 <= record["num_inliers"] <= record["num_matches"] <= 160
        assert set(record["timings"]) == {"features_s", "matching_s", "network_s", "robust_s", "total_s"}
        gt = record["ground_truth"]
        assert gt["pose_error_deg"] == max(gt["rotation_error_deg"], gt["translation_error_deg"])
    # SIFT ran once per image: the first pair paid for two images, the next pairs of view 1 for one each.
    assert records[0]["timings"]["features_s"] > 0 and records[5]["timings"]["features_s"] == 0
    assert re.search(r"pairs\s+6\n\s+done\s+6\n\s+skipped\s+0", err) and "mAP@5 / 10 / 20" in err
    assert "AUC@5 / 10 / 20" in err and "warning" not in err

    # The same pair through the two-image command: same matches, same network, same pose.
    assert main([str(images / VIEWS[0]), str(images / VIEWS[1]), "--calib", str(PAR), "--pretrained",
                 str(checkpoint), "--max-size", "240", "--num-features", "150"]) == 0
    single = json.loads(capsys.readouterr().out)
    for key in ("num_matches", "num_inliers", "R", "t", "K0", "K1", "ground_truth"):
        assert single[key] == records[0][key], key

    network_calls.clear()
    code, err = _match(argv, capsys)
    assert code == 0 and network_calls == [] and _lines(results)[1:] == records
    assert "holds 6 of the 6 pairs already: skipping them, 0 to go" in err
    assert re.search(r"done\s+0\n\s+skipped\s+6", err)


def test_a_cut_short_last_line_is_dropped_and_redone(images, checkpoint, tmp_path, capsys, network_calls) -> None:
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(f"# three pairs\n{VIEWS[0]} {VIEWS[1]}\n\n{VIEWS[2]} {VIEWS[1]}\n{VIEWS[3]} {VIEWS[0]}\n")
    results = tmp_path / "r.jsonl"
    argv = ["--images", images, "--pairs", pairs, "--calib", PAR, "--results", results, "--pretrained", checkpoint,
            *SMALL]
    assert _match(argv, capsys)[0] == 0
    whole = results.read_bytes()
    assert [(r["name0"], r["name1"]) for r in read_results(results)[1]] == read_pairs(pairs)
    results.write_bytes(whole[:-40])  # a kill in the middle of the last record
    assert read_results(results)[1][-1]["name0"] == VIEWS[2]  # the reader leaves the cut line out
    network_calls.clear()
    code, err = _match(argv, capsys)
    assert code == 0 and network_calls == [1]
    assert "its last line" in err and "was cut short" in err and "holds 2 of the 3 pairs already" in err
    again = results.read_bytes().splitlines()
    assert len(again) == 4 and again[:3] == whole.splitlines()[:3]  # the whole lines are kept as they were
    untimed = [{k: v for k, v in json.loads(line).items() if k != "timings"}
               for line in (again[3], whole.splitlines()[3])]
    # The cut pair is redone, on a line of its own, with the same result; alone instead of in a batch of three, its
    # arithmetic differs in the last bits, and on this random network's matches that may flip the sign of t (and
    # so of E and F), which the cheirality test decides on a near tie and every pose metric ignores.
    signed = ("t", "E", "F")
    assert {k: v for k, v in untimed[0].items() if k not in signed} == {
        k: v for k, v in untimed[1].items() if k not in signed}
    for key in signed:
        redone, first = torch.tensor(untimed[0][key]), torch.tensor(untimed[1][key])
        assert torch.allclose(redone, first, atol=1e-5) or torch.allclose(redone, -first, atol=1e-5), key


def test_kill_9_mid_run_loses_nothing(images, checkpoint, tmp_path, capsys) -> None:
    results = tmp_path / "r.jsonl"
    argv = ["--images", str(images), "--exhaustive", "--calib", str(PAR), "--results", str(results),
            "--pretrained", str(checkpoint), "--batch-size", "1", *SMALL]
    process = subprocess.Popen([sys.executable, "-c", "import sys; from kornia_fn.tools.match import main; "
                                "sys.exit(main(sys.argv[1:]))", *argv],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               env={**os.environ, "OMP_NUM_THREADS": "1"})
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and process.poll() is None:
        if results.exists() and results.read_bytes().count(b"\n") >= 3:  # the header and two records
            break
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait()
    recorded = len(read_results(results)[1])
    assert recorded >= 2
    if process.returncode == -signal.SIGKILL:  # killed mid-run (here: after 2 of the 6 pairs), not done already
        assert recorded < 6
    assert _match(argv, capsys)[0] == 0
    pairs = [(r["name0"], r["name1"]) for r in _lines(results)[1:]]
    assert sorted(pairs) == exhaustive_pairs(VIEWS)  # every pair once


def test_other_settings_are_refused_until_overwrite(images, checkpoint, tmp_path, capsys) -> None:
    results = tmp_path / "r.jsonl"
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(f"{VIEWS[0]} {VIEWS[1]}\n")
    argv = ["--images", images, "--pairs", pairs, "--results", results, "--pretrained", checkpoint, *SMALL]
    code, err = _match(argv, capsys)
    assert code == 0 and "approximate intrinsics" in err  # no --calib: the warning, no ground truth
    before = results.read_bytes()
    assert "ground_truth" not in _lines(results)[1] and "mAP" not in err
    for extra, message in ((["--num-features", "100"], "num_features: 150 in the file, 100 now"),
                           (["--features", "kornia-sift"], "features: 'opencv-sift' in the file, 'kornia-sift' now"),
                           (["--calib", PAR], "calibration_sha256: 'exif, else approximate' in the file"),
                           (["--precision", "bf16"], "precision: '32' in the file, 'bf16' now"),
                           (["--pretrained", "any"], "weights_sha256: ")):
        with pytest.raises(MatchError, match=re.escape(message) + ".*pass --overwrite to start it afresh"):
            main([str(a) for a in argv + extra])
        assert results.read_bytes() == before
    code, _ = _match(argv + ["--precision", "bf16", "--overwrite"], capsys)  # bf16 autocast on the CPU runs
    header, records = read_results(results)
    assert code == 0 and header["settings"]["precision"] == "bf16" and len(records) == 1


def test_pictures_and_a_results_file_that_is_not_ours(images, checkpoint, tmp_path, capsys) -> None:
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(f"{VIEWS[0]} {VIEWS[1]}\n")
    results = tmp_path / "r.jsonl"
    pictures = tmp_path / "pictures"
    argv = ["--images", images, "--pairs", pairs, "--calib", PAR, "--results", results, "--pretrained", checkpoint,
            "--pictures", pictures, *SMALL]
    assert _match(argv, capsys)[0] == 0
    picture = pictures / f"{Path(VIEWS[0]).stem}__{Path(VIEWS[1]).stem}.png"
    assert _lines(results)[1]["picture"] == str(picture) and picture.read_bytes()[:4] == b"\x89PNG"
    # A new results file does not replace pictures it did not draw, and is not written: the rerun refuses again.
    drawn = picture.read_bytes()
    for _ in range(2):
        with pytest.raises(MatchError, match=r"--pictures: 1 picture\(s\) exist already .*pass --overwrite"):
            main([str(a) for a in argv[:-len(SMALL)]] + ["--results", str(tmp_path / "new.jsonl"), *SMALL])
        assert not (tmp_path / "new.jsonl").exists() and picture.read_bytes() == drawn
    theirs = tmp_path / "theirs.jsonl"
    for content in (b"", b"hello\n", b'{"a": 1}\n'):
        theirs.write_bytes(content)
        with pytest.raises(MatchError, match=rf"{re.escape(str(theirs))} is not a results file of kornia-fn match"):
            main([str(a) for a in argv[:6]] + ["--results", str(theirs), "--pretrained", str(checkpoint), *SMALL])
        assert theirs.read_bytes() == content


def _no_work(*args, **kwargs):
    raise AssertionError("features were computed before the input was checked")


@pytest.mark.parametrize("lines, message", [
    ("a.jpg b.jpg\n", r"pairs\.txt, line 1: no image 'a\.jpg' in "),
    ("{0} {1}\n# ok\n{1} {0}\n", r"pairs\.txt, line 3: pair '{1} {0}' repeats line 1 \('{0} {1}'\)"),
    ("{0} {1}\n{0} {1}\n", r"pairs\.txt, line 2: pair '{0} {1}' repeats line 1"),
    ("# nothing\n\n", r"pairs\.txt lists no pair"),
    ("{0} {1} {2}\n", r"pairs\.txt, line 1: expected two image names 'name0 name1', got 3 field\(s\)"),
    ("{0}\n", r"pairs\.txt, line 1: expected two image names 'name0 name1', got 1 field\(s\)"),
    ("{0} {0}\n", r"pairs\.txt, line 1: pairs image '{0}' with itself"),
    ("{0} ../{1}\n", r"pairs\.txt, line 1: image name '\.\./{1}' leaves the image folder"),
    # Names are normalised before the checks: './a.jpg' is 'a.jpg'.
    ("./{0} {0}\n", r"pairs\.txt, line 1: pairs image '{0}' with itself \('\./{0} {0}'\)"),
    ("{0} {1}\n./{1} .//{0}\n", r"pairs\.txt, line 2: pair '{1} {0}' repeats line 1 \('{0} {1}'\)"),
    ("my {0} {1}\n", r"got 3 field\(s\).*names with spaces are not supported in a pair list: rename the images, "
                     r"or match every pair of the folder with --exhaustive"),
])
def test_bad_pair_lists_name_the_file_and_line(images, checkpoint, tmp_path, monkeypatch, lines, message) -> None:
    monkeypatch.setattr(FeatureCache, "get", _no_work)
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(lines.format(*VIEWS))
    with pytest.raises(MatchError, match=message.format(*(re.escape(v) for v in VIEWS))):
        main(["--images", str(images), "--pairs", str(pairs), "--results", str(tmp_path / "r.jsonl"),
              "--pretrained", str(checkpoint)])
    assert not (tmp_path / "r.jsonl").exists()


def test_pair_list_names_are_normalised(images, tmp_path) -> None:
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(f"./{VIEWS[0]} {VIEWS[1]}\n{VIEWS[2]}  .//{VIEWS[0]}\n")
    assert read_pairs(pairs, images) == [(VIEWS[0], VIEWS[1]), (VIEWS[2], VIEWS[0])]
    (images / "sub").mkdir()
    (images / "sub" / "a.jpg").symlink_to(TEMPLE / VIEWS[3])
    pairs.write_text(f"sub//a.jpg ./{VIEWS[0]}\nsub/./a.jpg {VIEWS[1]}\n")
    assert read_pairs(pairs, images) == [("sub/a.jpg", VIEWS[0]), ("sub/a.jpg", VIEWS[1])]


def test_a_pair_list_with_a_byte_order_mark(images, tmp_path) -> None:
    """Windows' editors start a UTF-8 file with one (U+FEFF): it is no part of the first name."""
    pairs = tmp_path / "pairs.txt"
    pairs.write_bytes(f"\ufeff{VIEWS[0]} {VIEWS[1]}\n{VIEWS[1]} {VIEWS[2]}\n".encode("utf-8"))
    assert read_pairs(pairs, images) == [(VIEWS[0], VIEWS[1]), (VIEWS[1], VIEWS[2])]


def test_bad_collections_and_usage(images, checkpoint, tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setattr(FeatureCache, "get", _no_work)
    results = ["--results", str(tmp_path / "r.jsonl"), "--pretrained", str(checkpoint)]
    one = tmp_path / "one"
    one.mkdir()
    (one / VIEWS[0]).symlink_to(TEMPLE / VIEWS[0])
    with pytest.raises(MatchError, match=r"--images .*one holds 1 image\(s\) \(templeSR0001\.jpg\); pairs need at "
                                         "least 2"):
        main(["--images", str(one), "--exhaustive", *results])
    with pytest.raises(MatchError, match=r"--images: no folder .*missing"):
        main(["--images", str(tmp_path / "missing"), "--exhaustive", *results])
    with pytest.raises(MatchError, match=r"--pairs: no file .*nope\.txt"):
        main(["--images", str(images), "--pairs", str(tmp_path / "nope.txt"), *results])
    json_calib = tmp_path / "calib.json"
    json_calib.write_text("{}")
    with pytest.raises(MatchError, match=r"a JSON calibration describes two images"):
        main(["--images", str(images), "--exhaustive", "--calib", str(json_calib), *results])
    partial = tmp_path / "partial_par.txt"
    partial.write_text("\n".join(["2"] + PAR.read_text().splitlines()[1:3]) + "\n")  # views 1 and 2 only
    with pytest.raises(MatchError, match=r"partial_par\.txt does not list image 'templeSR0003\.jpg'"):
        main(["--images", str(images), "--exhaustive", "--calib", str(partial), *results])
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(f"{VIEWS[0]} {VIEWS[1]}\n")
    for argv, message in (
        (["--images", str(images), "--pairs", str(pairs), "--exhaustive", *results], "--pairs and --exhaustive "
                                                                                      "exclude each other"),
        (["--images", str(images), *results], "--images needs the pairs: --pairs PAIRS.txt"),
        (["--images", str(images), "--exhaustive"], "--images needs --results RESULTS.jsonl"),
        (["--images", str(images), "--exhaustive", "--K0", "1,1,1,1", *results], "--K0/--K1 describe two images"),
        (["--images", str(images), "--exhaustive", "--out", "x.png", *results], "with --images give --pictures"),
        ([str(TEMPLE / VIEWS[0]), str(TEMPLE / VIEWS[1]), "--images", str(images), "--exhaustive", *results],
         "not both"),
        ([str(TEMPLE / VIEWS[0]), str(TEMPLE / VIEWS[1]), "--exhaustive"], "--exhaustive need(s) --images DIR"),
        ([str(TEMPLE / VIEWS[0])], "give two images (IMG0 IMG1), or a collection"),
    ):
        with pytest.raises(SystemExit) as done:
            main(argv)
        assert done.value.code == 2 and message in capsys.readouterr().err, message


def test_results_file_locking_and_damage(tmp_path) -> None:
    path = tmp_path / "r.jsonl"
    with ResultsFile(path, {"features": "opencv-sift"}) as results:
        results.append({"name0": "a", "name1": "b", "valid": True})
        for overwrite in (False, True):
            with pytest.raises(ResultsFileError, match="is being written by another kornia-fn match"):
                ResultsFile(path, {"features": "opencv-sift"}, overwrite=overwrite)
        with pytest.raises(ResultsFileError, match="pair 'a b' is recorded already"):
            results.append({"name0": "a", "name1": "b"})
        results.append({"name0": "b", "name1": "a"})  # the other direction is another pair of the file
    lines = path.read_text().splitlines()
    path.write_text("\n".join([lines[0], "garbage", lines[1]]) + "\n")
    with pytest.raises(ResultsFileError, match=r"r\.jsonl, line 2: not a record of kornia-fn match"):
        ResultsFile(path, {"features": "opencv-sift"})
    path.write_text("\n".join([lines[0], lines[1], lines[1]]) + "\n")
    with pytest.raises(ResultsFileError, match=r"line 3: pair 'a b' is recorded twice \(first on line 2\)"):
        ResultsFile(path, {"features": "opencv-sift"})
    for field, value, problem in (("num_inliers", "x", "'num_inliers' is 'x', not a whole number"),
                                  ("valid", 1, "'valid' is 1, not true or false"),
                                  ("timings", {"total_s": "slow"}, "'timings' is {'total_s': 'slow'}, not seconds")):
        edited = json.dumps({**json.loads(lines[1]), field: value})
        path.write_text("\n".join([lines[0], edited, lines[2]]) + "\n")
        with pytest.raises(ResultsFileError, match=rf"line 2: pair 'a b': {re.escape(problem)}.*edited by hand"):
            ResultsFile(path, {"features": "opencv-sift"})
    path.write_text("\n".join([lines[0], lines[1], "\0" * 20]) + "\n")  # zeros after a power cut: dropped
    with ResultsFile(path, {"features": "opencv-sift"}) as results:
        assert list(results.done) == [("a", "b")] and "line 3" in results.dropped
    assert path.read_text().splitlines() == lines[:2]


def test_device_and_precision_errors(images, tmp_path, monkeypatch) -> None:
    from kornia_fn.tools import demo, evaluate

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(FeatureCache, "get", _no_work)
    pair = [str(TEMPLE / VIEWS[0]), str(TEMPLE / VIEWS[1])]
    collection = ["--images", str(images), "--exhaustive", "--results", str(tmp_path / "r.jsonl")]
    for tool, argv in ((main, pair), (main, collection), (demo.main, []), (evaluate.main, [str(tmp_path / "x.h5")])):
        name = {main: "match", demo.main: "demo", evaluate.main: "evaluate"}[tool]
        with pytest.raises(SystemExit, match=rf"kornia-fn {name}: --device cuda: CUDA is not available: .*use "
                                             r"--device cpu"):
            tool(argv + ["--device", "cuda"])
        with pytest.raises(SystemExit, match=rf"kornia-fn {name}: --precision 16 \(float16 autocast\) needs --device "
                                             r"cuda, and the network runs on cpu"):
            tool(argv + ["--precision", "16"])  # auto = cpu here
    assert not (tmp_path / "r.jsonl").exists()


def test_a_binary_colmap_model_is_hashed_for_the_results_settings(tmp_path) -> None:
    from kornia_fn.tools.common import calibration_sha256 as _sha256

    for name in ("cameras.bin", "images.bin"):
        (tmp_path / name).write_bytes(b"model")
    first = _sha256(tmp_path)
    (tmp_path / "images.bin").write_bytes(b"other model")
    assert _sha256(tmp_path) != first


def _with_exif(source: Path, target: Path, f35: float) -> Path:
    """A copy of a JPEG carrying an EXIF ``FocalLengthIn35mmFilm`` (Pillow writes it)."""
    from PIL import Image

    exif = Image.Exif()
    exif.get_ifd(0x8769)[0xA405] = f35
    Image.open(source).convert("RGB").save(target, exif=exif)
    return target


def _collection_record(folder: Path, pair: tuple[str, str], results: Path, extra: list, capsys) -> tuple[dict, str]:
    pairs = results.with_suffix(".txt")
    pairs.write_text(f"{pair[0]} {pair[1]}\n")
    code, err = _match(["--images", folder, "--pairs", pairs, "--results", results, *extra], capsys)
    assert code == 0
    return read_results(results)[1][0], err


def test_a_collection_without_calibration_reads_the_exif_focal_lengths(checkpoint, tmp_path, capsys) -> None:
    folder = tmp_path / "photos"
    folder.mkdir()
    _with_exif(TEMPLE / VIEWS[0], folder / "a.jpg", 50)
    _with_exif(TEMPLE / VIEWS[1], folder / "b.jpg", 50)
    (folder / "plain.jpg").symlink_to(TEMPLE / VIEWS[2])  # the fixture's photos carry no focal length
    small = ["--pretrained", checkpoint, *SMALL]
    record, err = _collection_record(folder, ("a.jpg", "b.jpg"), tmp_path / "exif.jsonl", small, capsys)
    assert record["intrinsics"] == "exif" and "warning" not in err
    # 50 mm over the 35 mm frame's diagonal (43.27 mm) x the image's (800 px at full size), x 240 / 640 by
    # --max-size 240; COLMAP's principal point (W / 2, H / 2) at full size, scaled with the pixel centres
    s = 240 / 640
    f = pytest.approx(50 / 43.27 * 800 * s, abs=1e-3)
    cx, cy = (320 + 0.5) * s - 0.5, (240 + 0.5) * s - 0.5
    assert record["K0"] == record["K1"] == [[f, 0.0, pytest.approx(cx)], [0.0, f, pytest.approx(cy)], [0.0, 0.0, 1.0]]
    record, err = _collection_record(folder, ("a.jpg", "plain.jpg"), tmp_path / "mixed.jsonl", small, capsys)
    assert record["intrinsics"] == "exif (image0), approximate (image1)"
    assert record["K1"][0][0] == pytest.approx(1.2 * 240) and record["K0"][0][0] == f
    assert "no EXIF focal length in plain.jpg; using approximate intrinsics" in err


@pytest.mark.parametrize("calibrated", [False, True])
def test_both_forms_of_match_give_the_same_record_of_a_pair(checkpoint, tmp_path, capsys, calibrated) -> None:
    folder = tmp_path / "photos"
    folder.mkdir()
    for name in VIEWS[:2]:
        _with_exif(TEMPLE / name, folder / name, 45)
    extra = ["--pretrained", checkpoint, "--max-size", "240", "--num-features", "150", "--ransac"]
    extra += ["--calib", PAR] if calibrated else []
    record, _ = _collection_record(folder, (VIEWS[0], VIEWS[1]), tmp_path / "r.jsonl", extra + ["--no-progress"],
                                   capsys)
    assert main([str(folder / VIEWS[0]), str(folder / VIEWS[1]), *map(str, extra)]) == 0
    single = json.loads(capsys.readouterr().out)
    assert record["intrinsics"] == (str(PAR) if calibrated else "exif")
    assert ("ground_truth" in record) == calibrated and "ransac" in record
    shared = set(record) - {"name0", "name1", "image_sha256", "timings", "verified", "verification_score",
                            "inlier_idxs"}
    assert shared <= set(single) and {key: single[key] for key in shared} == {key: record[key] for key in shared}
    assert single["verified"] == record["verified"]  # one rule for two images and for a collection
    assert single["verification_score"] == pytest.approx(record["verification_score"], abs=1e-3)


@pytest.mark.parametrize("pretrained", ["auto", "sift", "any"])
def test_network_time_is_counted_for_every_pretrained(images, tmp_path, capsys, pretrained) -> None:
    """``auto`` holds two networks (FNFilter's ``model`` and ``side_model``) and runs one: both are timed."""
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(f"{VIEWS[0]} {VIEWS[1]}\n")
    results = tmp_path / "r.jsonl"
    code, err = _match(["--images", images, "--pairs", pairs, "--results", results, "--pretrained", pretrained,
                        *SMALL], capsys)
    timings = read_results(results)[1][0]["timings"]
    assert code == 0 and timings["network_s"] > 0, timings
    assert not re.search(r"network 0\.000 s", err), err


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux's /proc (a folder that takes no new file)")
def test_results_in_a_folder_that_takes_no_file(images, checkpoint, monkeypatch) -> None:
    monkeypatch.setattr(FeatureCache, "get", _no_work)
    with pytest.raises(MatchError, match=r"cannot write /proc/x\.jsonl: no new file can be made in /proc"):
        main(["--images", str(images), "--exhaustive", "--results", "/proc/x.jsonl", "--pretrained", str(checkpoint),
              *SMALL])


def test_the_poselib_cap_and_workers_reach_fnfilter_and_the_cap_is_a_setting(images, checkpoint, tmp_path, capsys,
                                                                             monkeypatch) -> None:
    seen: list[tuple] = []
    forward = FNFilter.forward

    def recording(self, data):
        seen.append((self.robust.poselib_max_iterations, self.robust.poselib_workers))
        return forward(self, data)

    monkeypatch.setattr(FNFilter, "forward", recording)
    prefetched: list[tuple] = []
    prefetch = FeatureCache.prefetch

    def recording_prefetch(self, names, threads):
        names = list(names)
        prefetched.append((sorted(set(names)), threads))
        return prefetch(self, names, threads)

    monkeypatch.setattr(FeatureCache, "prefetch", recording_prefetch)
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(f"{VIEWS[0]} {VIEWS[1]}\n{VIEWS[1]} {VIEWS[2]}\n")
    argv = ["--images", images, "--pairs", pairs, "--results", tmp_path / "r.jsonl", "--pretrained", checkpoint,
            "--batch-size", "2", *SMALL]
    code, _ = _match(argv + ["--max-iterations", "500", "--workers", "2"], capsys)
    assert code == 0 and seen == [(500, 2)]
    assert prefetched == [(sorted(VIEWS[:3]), 2)]  # the batch's images, SIFT in the workers' threads
    assert read_results(tmp_path / "r.jsonl")[0]["settings"]["max_iterations"] == 500
    with pytest.raises(MatchError, match=re.escape("max_iterations: 500 in the file, None now")):
        main([str(a) for a in argv])  # PoseLib's own cap is another setting
    code, err = _match(argv + ["--max-iterations", "500", "--workers", "1"], capsys)  # processes change no result
    assert code == 0 and "2 of the 2 pairs already" in err and len(seen) == 1


def test_early_decision_reaches_fnfilter_and_is_a_setting(images, tmp_path, capsys, monkeypatch) -> None:
    from kornia_fn.tools.common import SFM_SCREEN_ACCEPT, SFM_SCREEN_ITERATIONS

    seen: list[int] = []
    accepts: list[float] = []
    forward = FNFilter.forward

    def recording(self, data):
        seen.append(self.robust.poselib_screen_iterations)
        accepts.append(self.robust.poselib_screen_accept)
        return forward(self, data)

    monkeypatch.setattr(FNFilter, "forward", recording)
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(f"{VIEWS[0]} {VIEWS[1]}\n")
    argv = ["--images", images, "--pairs", pairs, "--results", tmp_path / "r.jsonl", *SMALL]
    code, _ = _match(argv + ["--early-decision"], capsys)
    # no --calib: EXIF or guessed intrinsics, on which an accepted pair keeps fewer inliers: no acceptance
    assert code == 0 and seen == [SFM_SCREEN_ITERATIONS] and accepts == [0.0]
    settings = read_results(tmp_path / "r.jsonl")[0]["settings"]
    assert settings["screen_iterations"] == SFM_SCREEN_ITERATIONS and settings["screen_accept"] is None
    assert settings["distinct_iterations"] == 1000 and settings["min_distinct_inliers"] == 10
    calibrated = ["--images", images, "--pairs", pairs, "--results", tmp_path / "c.jsonl", "--calib", PAR, *SMALL]
    code, _ = _match(calibrated + ["--early-decision"], capsys)
    assert code == 0 and seen[-1] == SFM_SCREEN_ITERATIONS and accepts[-1] == SFM_SCREEN_ACCEPT
    assert read_results(tmp_path / "c.jsonl")[0]["settings"]["screen_accept"] == SFM_SCREEN_ACCEPT
    with pytest.raises(MatchError, match=re.escape(f"screen_iterations: {SFM_SCREEN_ITERATIONS} in the file, None now")):
        main([str(a) for a in argv])  # off by default: another setting
    code, _ = _match(argv[:5] + [tmp_path / "off.jsonl", *SMALL], capsys)
    assert code == 0 and seen[-1] == 0 and accepts[-1] == 0


def test_early_decision_records_a_pair_rejected_before_the_network(tmp_path, capsys, network_calls) -> None:
    """Views 1 and 5 of the temple (SIFT 1000, full size): their distinctive matches hold no geometry of 10, so with
    --early-decision the pair is recorded as not verified without FNFilter, and the database gets its matches only;
    views 1 and 2 go through the network as before."""
    pycolmap = pytest.importorskip("pycolmap")
    images = temple_folder(tmp_path / "images", [temple_image(i) for i in (1, 2, 5)])
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(f"{temple_image(1)} {temple_image(2)}\n{temple_image(1)} {temple_image(5)}\n")
    results, database = tmp_path / "r.jsonl", tmp_path / "db.db"
    code, err = _match(["--images", images, "--pairs", pairs, "--calib", PAR, "--results", results, "--database",
                        database, "--num-features", "1000", "--no-progress", "--early-decision"], capsys)
    assert code == 0 and network_calls == [1] and re.search(r"before the network +1 rejected", err)  # one batch; the wide pair never reached FNFilter
    header, (close, wide) = read_results(results)
    assert "before_network" not in close and close["verified"] and close["num_inliers"] > 100
    assert wide["before_network"]["distinct_support"] < 10 and not wide["verified"] and not wide["valid"]
    assert wide["num_inliers"] == 0 and wide["num_matches"] >= 1000 and wide["t"] == [None, None, None]
    assert header["settings"]["distinct_support"] == [100, 2.0]
    db = pycolmap.Database.open(str(database))
    try:
        ids = {image.name: image.image_id for image in db.read_all_images()}
        a, b, c = (ids[temple_image(i)] for i in (1, 2, 5))
        assert db.exists_two_view_geometry(a, b) and len(db.read_two_view_geometry(a, b).inlier_matches) > 100
        assert db.exists_matches(a, c) and len(db.read_matches(a, c)) == wide["num_matches"]
        assert not db.exists_two_view_geometry(a, c) or len(db.read_two_view_geometry(a, c).inlier_matches) == 0
    finally:
        db.close()
