"""``kornia-fn match --images`` refusals of issue #32's hostile pass: one path for two outputs, a database another
process is writing, an SQLite file that is not COLMAP's, an image file changed since an output was written (its
SHA-256), an hloc file that is not HDF5. Each refusal comes before anything is written or deleted and leaves
no half-made file behind.

Three temple views (tests/data/temple) at 240 pixels with 150 SIFT keypoints and a tiny random network: the tests
check what is refused and what is left on disk, not the poses.
"""

from __future__ import annotations

import json
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

pycolmap = pytest.importorskip("pycolmap")
h5py = pytest.importorskip("h5py")

from conftest import PAR, TEMPLE, temple_folder, temple_image  # noqa: E402
from kornia_fn.collection import read_results  # noqa: E402
from kornia_fn.sfm.database import SHA256_TABLE, ColmapDatabase  # noqa: E402
from kornia_fn.tools.common import files_sha256  # noqa: E402
from kornia_fn.tools.match import MatchError, main  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_torch_thread")
VIEWS = [temple_image(i) for i in (3, 4, 5)]
SMALL = ["--max-size", "240", "--num-features", "150", "--max-iterations", "100", "--no-progress"]

#: A process that holds an SQLite write lock on a file (argv[1]) until killed, as COLMAP does while it writes.
HOLD_LOCK = """
import sqlite3, sys, time
connection = sqlite3.connect(sys.argv[1], isolation_level=None)
connection.execute("BEGIN EXCLUSIVE")
print("locked", flush=True)
time.sleep(60)
"""


@pytest.fixture(scope="module")
def checkpoint(tiny_checkpoints) -> Path:
    return tiny_checkpoints()


@pytest.fixture
def images(tmp_path: Path) -> Path:
    return temple_folder(tmp_path / "images", VIEWS, copy=True)


def _run(argv: list) -> int:
    return main([str(a) for a in argv])


def _argv(images: Path, checkpoint: Path, *extra) -> list:
    return ["--images", images, "--exhaustive", "--calib", PAR, "--pretrained", checkpoint, *SMALL, *extra]


def _change(images: Path, name: str) -> None:
    """The image file ``name`` replaced by another view under the same name."""
    (images / name).unlink()
    shutil.copy(TEMPLE / temple_image(8), images / name)


def _dump(db: Path) -> list[str]:
    """What an SQLite file holds, as SQL (pycolmap's opening rewrites the file's header, not its content)."""
    connection = sqlite3.connect(db)
    try:
        return list(connection.iterdump())
    finally:
        connection.close()


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_one_path_for_two_outputs_is_refused_and_nothing_is_lost(images, checkpoint, tmp_path) -> None:
    results = tmp_path / "r.jsonl"
    assert _run(_argv(images, checkpoint, "--results", results)) == 0
    before = results.read_bytes()
    for extra, message in (
        (["--database", results, "--overwrite"], r"--results .*r\.jsonl and --database .*r\.jsonl are one file"),
        (["--database", tmp_path / "link.db", "--overwrite"], r"and --database .*link\.db are one file"),
        (["--hloc", tmp_path / "h", "--database", tmp_path / "h" / "matches.h5"], r"--database .* --hloc .*one file"),
    ):
        (tmp_path / "link.db").unlink(missing_ok=True)
        (tmp_path / "link.db").symlink_to(results)
        with pytest.raises(MatchError, match=message):
            _run(_argv(images, checkpoint, "--results", results, *extra))
        assert results.read_bytes() == before and not (tmp_path / "h").exists()


def _hold_lock(path: Path) -> subprocess.Popen:
    holder = subprocess.Popen([sys.executable, "-c", HOLD_LOCK, str(path)], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "locked"
    return holder


def test_a_database_another_process_writes_is_refused_as_in_use_and_kept(images, checkpoint, tmp_path) -> None:
    db = tmp_path / "db.db"
    assert _run(_argv(images, checkpoint, "--results", tmp_path / "r.jsonl", "--database", db)) == 0
    counts = ColmapDatabase.counts(db)
    holder = _hold_lock(db)
    try:
        for flag in ("--overwrite", "--append"):
            with pytest.raises(MatchError, match=r"database .*db\.db is in use: another process is writing it .*"
                                                 "nothing was changed"):
                _run(_argv(images, checkpoint, "--results", tmp_path / "new.jsonl", "--database", db, flag))
            assert db.exists() and not (tmp_path / "new.jsonl").exists()
    finally:
        holder.kill()
        holder.wait()
    assert ColmapDatabase.counts(db) == counts  # not deleted, not emptied: the first run's database as it was


def test_an_sqlite_file_that_is_not_colmaps_is_not_appended_to(images, checkpoint, tmp_path) -> None:
    user = tmp_path / "user.db"
    with sqlite3.connect(user) as connection:
        connection.execute("CREATE TABLE orders (id INTEGER, item TEXT)")
        connection.execute("INSERT INTO orders VALUES (1, 'kept')")
    connection.close()
    before = user.read_bytes()
    with pytest.raises(MatchError, match=r"user\.db is an SQLite file but not a COLMAP database \(its tables: "
                                         r"orders;.*--append would write COLMAP's tables into it"):
        _run(_argv(images, checkpoint, "--results", tmp_path / "r.jsonl", "--database", user, "--append"))
    assert user.read_bytes() == before and not (tmp_path / "r.jsonl").exists()


def test_the_outputs_keep_each_images_sha256(images, checkpoint, tmp_path) -> None:
    db, hloc, results = tmp_path / "db.db", tmp_path / "hloc", tmp_path / "r.jsonl"
    assert _run(_argv(images, checkpoint, "--results", results, "--database", db, "--hloc", hloc)) == 0
    hashes = {name: files_sha256([images / name]) for name in VIEWS}
    for record in read_results(results)[1]:
        assert record["image_sha256"] == [hashes[record["name0"]], hashes[record["name1"]]]
    with sqlite3.connect(db) as connection:
        assert dict(connection.execute(f"SELECT name, sha256 FROM {SHA256_TABLE}")) == hashes
    connection.close()
    with h5py.File(hloc / "features.h5", "r") as file:
        assert {name: file[name].attrs["sha256"] for name in VIEWS} == hashes


@pytest.mark.parametrize("output", ["results", "database", "hloc"])
def test_a_changed_image_is_refused_naming_it_before_anything_is_written(images, checkpoint, tmp_path,
                                                                         output) -> None:
    """Each output on its own: the results file resumed, the database or hloc files appended to (a new results
    file: only the output knows the old image)."""
    out = {"results": [], "database": ["--database", tmp_path / "db.db"], "hloc": ["--hloc", tmp_path / "hloc"]}
    assert _run(_argv(images, checkpoint, "--results", tmp_path / "r.jsonl", *out[output])) == 0
    _change(images, VIEWS[1])
    before = _files(tmp_path)
    again = ["--results", tmp_path / ("r.jsonl" if output == "results" else "new.jsonl"), *out[output]]
    again += ["--append"] if output != "results" else []
    with pytest.raises(MatchError, match=rf"image\(s\) {VIEWS[1]} changed since .* \(the file's SHA-256 is not the "
                                         r"one stored there.*pass --overwrite"):
        _run(_argv(images, checkpoint, *again))
    assert _files(tmp_path) == before  # nothing written, nothing deleted, no new results file

    assert _run(_argv(images, checkpoint, *[a for a in again if a != "--append"], "--overwrite")) == 0
    changed = files_sha256([images / VIEWS[1]])
    records = read_results(tmp_path / ("r.jsonl" if output == "results" else "new.jsonl"))[1]
    assert all(changed in r["image_sha256"] for r in records if VIEWS[1] in (r["name0"], r["name1"]))


def test_records_without_image_hashes_are_refused(images, checkpoint, tmp_path) -> None:
    results = tmp_path / "r.jsonl"
    assert _run(_argv(images, checkpoint, "--results", results)) == 0
    lines = [json.loads(line) for line in results.read_text().splitlines()]
    results.write_text("".join(json.dumps({k: v for k, v in line.items() if k != "image_sha256"}) + "\n"
                               for line in lines))  # as an older version wrote them
    before = results.read_bytes()
    with pytest.raises(MatchError, match=r"r\.jsonl holds records of .* without the images' SHA-256 \(written by an "
                                         r"older version\).*pass --overwrite"):
        _run(_argv(images, checkpoint, "--results", results))
    assert results.read_bytes() == before


def test_a_run_refused_at_its_first_image_leaves_no_new_file(images, checkpoint, tmp_path) -> None:
    """A database of other keypoints (other --num-features) is refused at the first image: the results file and
    the hloc files this run had made are removed, the database is as it was."""
    db = tmp_path / "db.db"
    assert _run(_argv(images, checkpoint, "--results", tmp_path / "r.jsonl", "--database", db)) == 0
    before = _dump(db)
    argv = _argv(images, checkpoint, "--results", tmp_path / "new.jsonl", "--database", db, "--append", "--hloc",
                 tmp_path / "hloc")
    argv[argv.index("--num-features") + 1] = "100"
    with pytest.raises(MatchError, match=r"holds \d+ keypoints there, \d+ keypoints now"):
        _run(argv)
    assert not (tmp_path / "new.jsonl").exists() and not (tmp_path / "hloc").exists()
    assert _dump(db) == before


def test_an_hloc_file_that_is_not_hdf5_is_refused_before_the_other_is_made(images, checkpoint, tmp_path) -> None:
    hloc = tmp_path / "hloc"
    hloc.mkdir()
    (hloc / "matches.h5").write_text("my notes")
    with pytest.raises(MatchError, match=r"matches\.h5 is not an HDF5 file; pass --overwrite"):
        _run(_argv(images, checkpoint, "--results", tmp_path / "r.jsonl", "--hloc", hloc, "--append"))
    assert _files(hloc) == {"matches.h5": b"my notes"} and not (tmp_path / "r.jsonl").exists()


def test_an_output_that_is_an_input_image_or_the_image_folder_is_refused(images, checkpoint, tmp_path) -> None:
    from kornia_fn.tools import reconstruct

    image0, image1 = images / VIEWS[0], images / VIEWS[1]
    before = _files(images)
    two = [image0, image1, "--calib", PAR, "--pretrained", checkpoint, *SMALL[:4]]
    with pytest.raises(MatchError, match=r"--out: .*is the input .*: writing it would replace the file it is made"):
        _run([*two, "--out", image1, "--overwrite"])
    with pytest.raises(MatchError, match=r"--out and --compare are both .*same\.png: give each picture its own path"):
        _run([*two, "--out", tmp_path / "same.png", "--compare", tmp_path / "same.png"])
    with pytest.raises(MatchError, match=r"--pictures .* is the --images folder: the next run would read the pictures"):
        _run(_argv(images, checkpoint, "--results", tmp_path / "r.jsonl", "--pictures", images))
    with pytest.raises(SystemExit, match=r"--out .* is the --images folder: the next run would read its pictures"):
        reconstruct.main(["--images", str(images), "--exhaustive", "--out", str(images / "."), "--no-progress"])
    assert _files(images) == before and not (tmp_path / "same.png").exists() and not (tmp_path / "r.jsonl").exists()


def test_an_output_that_is_an_input_is_refused_even_with_overwrite(images, checkpoint, tmp_path) -> None:
    calib = tmp_path / "templeSR_par.txt"
    shutil.copy(PAR, calib)
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(f"{VIEWS[0]} {VIEWS[1]}\n")
    before = {path: path.read_bytes() for path in (calib, pairs, images / VIEWS[0])}
    argv = ["--images", images, "--calib", calib, "--pretrained", checkpoint, *SMALL, "--overwrite"]
    for extra, message in (
        (["--exhaustive", "--results", calib], r"--results .*templeSR_par\.txt is --calib .*, which the run reads"),
        (["--pairs", pairs, "--results", pairs], r"--results .*pairs\.txt is --pairs"),
        (["--exhaustive", "--results", tmp_path / "r.jsonl", "--database", images / VIEWS[0]],
         r"--database .* is --images .*, which the run reads"),
    ):
        with pytest.raises(MatchError, match=message):
            _run([*argv, *extra])
    assert {path: path.read_bytes() for path in before} == before


def test_pairs_one_output_would_file_under_one_name_are_refused(checkpoint, tmp_path) -> None:
    """``a.jpg`` with ``sub/b.jpg`` and with ``sub-b.jpg``: one hloc key and one picture name (``/`` as ``-``)."""
    folder = tmp_path / "images"
    (folder / "sub").mkdir(parents=True)
    shutil.copy(TEMPLE / VIEWS[0], folder / "a.jpg")
    shutil.copy(TEMPLE / VIEWS[1], folder / "sub" / "b.jpg")
    shutil.copy(TEMPLE / VIEWS[2], folder / "sub-b.jpg")
    pairs = tmp_path / "pairs.txt"
    pairs.write_text("a.jpg sub/b.jpg\na.jpg sub-b.jpg\n")
    argv = ["--images", folder, "--pairs", pairs, "--pretrained", checkpoint, *SMALL, "--results", tmp_path / "r.jsonl"]
    for extra in (["--hloc", tmp_path / "hloc"], ["--pictures", tmp_path / "pictures"]):
        with pytest.raises(MatchError, match=r"the pairs a\.jpg / sub/b\.jpg and a\.jpg / sub-b\.jpg would both be"):
            _run([*argv, *extra])
    assert not any((tmp_path / name).exists() for name in ("hloc", "pictures", "r.jsonl"))


def test_an_interrupted_run_with_a_database_says_to_rerun_with_append(images, checkpoint, tmp_path, monkeypatch,
                                                                       capsys) -> None:
    from kornia_fn.tools import match_collection

    def interrupted(self, pending):
        raise KeyboardInterrupt

    monkeypatch.setattr(match_collection.PairJob, "run", interrupted)
    argv = _argv(images, checkpoint, "--results", tmp_path / "r.jsonl", "--database", tmp_path / "d.db")
    assert _run(argv) == 130
    err = capsys.readouterr().err
    assert "d.db, the same command with --append (not --overwrite, which starts afresh) goes on from there" in err
    assert _run([*argv, "--append"]) == 130
    assert "a rerun goes on from there" in capsys.readouterr().err
