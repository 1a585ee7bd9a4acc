"""What ``kornia-fn reconstruct`` and ``evaluate-reconstruction`` show: COLMAP's log only with ``--verbose``, the
picture of the registered cameras (``OUT/cameras.png``, ``--gt``)."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

pycolmap = pytest.importorskip("pycolmap")

from conftest import PAR, temple_folder, temple_image  # noqa: E402
from kornia_fn.sfm.database import colmap_log  # noqa: E402
from kornia_fn.sfm.pictures import CAMERA_COLOURS  # noqa: E402
from kornia_fn.tools import evaluate_reconstruction, reconstruct  # noqa: E402

#: A glog line: severity letter, date, time, thread, where] (``I20261221 19:45:39.295 1403 database.cc:82] ...``).
GLOG_LINE = re.compile(r"^[IWEF]\d{8} \d\d:\d\d:\d\d\.\d+ +\d+ [^\]\s]+:\d+\]", re.MULTILINE)


@pytest.fixture
def three_views(tmp_path: Path) -> Path:
    return temple_folder(tmp_path / "images", [temple_image(index) for index in (3, 4, 5)])


def _reconstruct(images: Path, out: Path, *extra: str) -> int:
    # --verifier colmap: COLMAP's verification and mapper both log, and no network is loaded (fast).
    return reconstruct.main(["--images", str(images), "--exhaustive", "--calib", str(PAR), "--out", str(out),
                             "--verifier", "colmap", "--no-progress", "--num-threads", "1", "--num-features", "1000",
                             *extra])


def test_colmap_log_is_quiet_unless_verbose(three_views: Path, tmp_path: Path, capfd, monkeypatch) -> None:
    before = pycolmap.logging.minloglevel
    assert _reconstruct(three_views, tmp_path / "quiet") == 0
    quiet = capfd.readouterr()
    assert "registered images      3 of 3" in quiet.out
    assert not GLOG_LINE.search(quiet.err), quiet.err[:500]
    assert len(quiet.err.splitlines()) <= 2, quiet.err  # this run's own warnings at most
    assert pycolmap.logging.minloglevel == before  # the process's level is restored

    assert _reconstruct(three_views, tmp_path / "loud", "--verbose") == 0
    loud = capfd.readouterr().err
    assert len(GLOG_LINE.findall(loud)) >= 10 and "incremental_pipeline.cc" in loud  # COLMAP's mapper speaks

    # evaluate-reconstruction's baseline (COLMAP's own pipeline, stood in for by one INFO and one WARNING line).
    def baseline(*args, **kwargs):
        pycolmap.logging.info("the baseline's step")
        pycolmap.logging.warning("the baseline's warning")
        return None, {"total": 0.0}

    monkeypatch.setattr("kornia_fn.sfm.mapping.colmap_pipeline", baseline)
    argv = [str(tmp_path / "quiet" / "sparse"), "--gt", str(PAR), "--baseline", "colmap", "--images", str(three_views),
            "--work", str(tmp_path / "work")]
    assert evaluate_reconstruction.main(argv) == 0
    assert not GLOG_LINE.search(capfd.readouterr().err)
    assert evaluate_reconstruction.main([*argv, "--verbose"]) == 0
    assert len(GLOG_LINE.findall(capfd.readouterr().err)) == 2
    assert pycolmap.logging.minloglevel == before


def test_colmap_log_restores_the_level_after_an_error() -> None:
    before = pycolmap.logging.minloglevel
    with pytest.raises(RuntimeError, match="inside"):
        with colmap_log(verbose=False):
            assert pycolmap.logging.minloglevel == int(pycolmap.logging.ERROR)
            raise RuntimeError("inside")
    assert pycolmap.logging.minloglevel == before
    with colmap_log(verbose=True):
        assert pycolmap.logging.minloglevel == int(pycolmap.logging.INFO)
    assert pycolmap.logging.minloglevel == before


def test_reconstruct_draws_its_cameras_against_the_truth(three_views: Path, tmp_path: Path, capsys) -> None:
    import cv2

    from kornia_fn.viz import LEGEND_BACKGROUND

    out = tmp_path / "out"
    assert _reconstruct(three_views, out, "--gt", str(PAR)) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["picture"] == str(out / "cameras.png") and f"picture                {out}" in capsys.readouterr().out
    picture = cv2.imread(summary["picture"])
    assert picture is not None and picture.shape[1] > 400
    band = (picture == LEGEND_BACKGROUND).all(axis=2)
    top = int(np.argmin(band[:, 0]))  # the legend's band: its first column is background down to the drawing
    assert 40 < top < 200 and band[:top].mean() > 0.7
    drawing = picture[top:]
    assert (drawing == 255).all(axis=2).mean() > 0.8  # a white drawing, not blank:
    estimated = (np.abs(drawing.astype(int) - CAMERA_COLOURS["estimated"]).max(axis=2) <= 30).sum()
    true = (np.abs(drawing.astype(int) - CAMERA_COLOURS["true"]).max(axis=2) <= 30).sum()
    assert estimated > 3 * 50 and true > 3 * 20  # three cameras and three true rings (the run's images only)
    assert (np.abs(drawing.astype(int) - CAMERA_COLOURS["unregistered"]).max(axis=2) <= 30).sum() == 0
    # A run without a model keeps an earlier model and its picture; without that model the picture goes.
    args = reconstruct._parser().parse_args(["--images", str(three_views), "--exhaustive", "--out", str(out)])
    assert reconstruct.write_picture(args, None, [], None) is None and (out / "cameras.png").exists()
    shutil.rmtree(out / "sparse")
    assert reconstruct.write_picture(args, None, [], None) is None and not (out / "cameras.png").exists()


def test_gt_naming_too_few_images_is_refused_before_any_work(three_views: Path, tmp_path: Path) -> None:
    gt = tmp_path / "gt_par.txt"
    gt.write_text("".join(line + "\n" for line in ["2", *PAR.read_text().splitlines()[3:5]]))  # views 3 and 4
    with pytest.raises(SystemExit, match=r"--gt .*gt_par.txt names 2 of the 3 images .* needs 3 or more"):
        _reconstruct(three_views, tmp_path / "out", "--gt", str(gt))
    assert not (tmp_path / "out").exists()
