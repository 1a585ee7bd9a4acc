"""``kornia-fn match --out / --compare / --epipolar-lines``: the pictures, coloured by the ground truth when the
calibration holds both poses, and the progress lines on stderr (a tiny random-weight checkpoint, as test_match.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from conftest import PAR, TEMPLE, temple_image
from kornia_fn.tools.match import MatchError, main
from kornia_fn.viz import DEFAULT_EPIPOLAR_LINES, LEGEND_BACKGROUND, PANEL_GAP

IMG0, IMG1 = TEMPLE / temple_image(1), TEMPLE / temple_image(2)
pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def checkpoint(tiny_checkpoints) -> Path:
    return tiny_checkpoints()


def test_match_pictures_with_ground_truth_and_epipolar_lines(tmp_path: Path, checkpoint: Path, capsys) -> None:
    import cv2

    out, compare = tmp_path / "matches.png", tmp_path / "compare.png"
    argv = [IMG0, IMG1, "--calib", PAR, "--pretrained", checkpoint, "--max-size", "320", "--num-features", "300",
            "--out", out, "--compare", compare, "--epipolar-lines", "3"]
    assert main([str(a) for a in argv]) == 0
    captured = capsys.readouterr()
    result = json.loads(captured.out)
    assert result["picture"] == str(out) and result["comparison"] == str(compare)
    picture = cv2.imread(str(out))
    legend = picture.shape[0] - 240  # the legend's band above the two 320 x 240 images
    assert picture.shape[1:] == (640, 3) and 20 < legend < 120
    assert (picture[:legend].reshape(-1, 3) == LEGEND_BACKGROUND).all(axis=1).mean() > 0.7
    assert cv2.imread(str(compare)).shape == (2 * (legend + 240) + PANEL_GAP, 640, 3)
    stages = [line for line in captured.err.splitlines() if line.startswith("kornia-fn match: [")]
    assert len(stages) == 3 and "FNFilter on" in stages[1] and "drawing" in stages[2]
    # Refuses to overwrite either picture without --overwrite, before any work; both are left as they are.
    before = {path: path.read_bytes() for path in (out, compare)}
    for flag, path in (("--out", out), ("--compare", compare)):
        with pytest.raises(MatchError, match=rf"{flag}: .*{path.name} exists; pass --overwrite"):
            main([str(a) for a in argv[:10]] + [flag, str(path)])
    assert {path: path.read_bytes() for path in (out, compare)} == before
    assert main([str(a) for a in argv] + ["--overwrite"]) == 0


def test_epipolar_lines_without_a_count_are_a_few() -> None:
    from kornia_fn.tools.match import _parser

    parse = lambda *flags: _parser().parse_args([str(IMG0), str(IMG1), *flags]).epipolar_lines
    assert (parse(), parse("--epipolar-lines"), parse("--epipolar-lines", "12")) == (0, DEFAULT_EPIPOLAR_LINES, 12)
    assert parse("--epipolar-lines", "--overwrite") == DEFAULT_EPIPOLAR_LINES
    assert 1 <= DEFAULT_EPIPOLAR_LINES <= 10


def test_match_epipolar_lines_must_not_be_negative(checkpoint: Path) -> None:
    with pytest.raises(MatchError, match="--epipolar-lines must be at least 0, got -1"):
        main([str(IMG0), str(IMG1), "--epipolar-lines", "-1", "--pretrained", str(checkpoint)])


def test_collection_pictures_with_calib_draw_the_ground_truth(tmp_path: Path, checkpoint: Path, capsys,
                                                              monkeypatch) -> None:
    """``match --images ... --calib --pictures``: the two-image drawing, coloured by the ground truth, the pair's
    names and pose error in the legend's title."""
    from kornia_fn.tools import match_collection
    from kornia_fn.viz import draw_matches

    images = tmp_path / "images"
    images.mkdir()
    for path in (IMG0, IMG1):
        (images / path.name).symlink_to(path)
    (tmp_path / "pairs.txt").write_text(f"{IMG0.name} {IMG1.name}\n")
    calls = []

    def recording(*args, **kwargs):
        calls.append(kwargs)
        return draw_matches(*args, **kwargs)

    monkeypatch.setattr(match_collection, "draw_matches", recording)
    argv = ["--images", images, "--pairs", tmp_path / "pairs.txt", "--calib", PAR, "--results", tmp_path / "r.jsonl",
            "--pretrained", checkpoint, "--pictures", tmp_path / "pictures", "--epipolar-lines", "2", "--max-size",
            "240", "--num-features", "150", "--no-progress"]
    assert main([str(a) for a in argv]) == 0
    record = json.loads((tmp_path / "r.jsonl").read_text().splitlines()[1])
    (call,) = calls
    error = record["ground_truth"]["pose_error_deg"]
    assert call["title"] == (f"{IMG0.name} - {IMG1.name}: pose error {error:.1f} deg, colours: ground truth "
                             "(epipolar rule)")
    assert call["labels"] is not None and int(call["labels"].sum()) > 0  # the temple pair has true inliers
    assert call["epipolar_lines"] == (2 if record["valid"] else 0) and call["F"].shape == (3, 3)


def test_the_picture_legend_carries_the_verdict_line(tmp_path: Path, checkpoint: Path, capsys, monkeypatch) -> None:
    import kornia_fn.tools.match as match_tool

    drawn = {}
    real = match_tool.draw_matches
    monkeypatch.setattr(match_tool, "draw_matches", lambda *a, **k: drawn.update(k) or real(*a, **k))
    argv = [IMG0, IMG1, "--calib", PAR, "--pretrained", checkpoint, "--max-size", "320", "--num-features", "300",
            "--out", tmp_path / "m.png"]
    assert main([str(a) for a in argv]) == 0
    last = capsys.readouterr().err.splitlines()[-1]
    assert drawn["notes"] == [last.removeprefix("kornia-fn match: ")]
