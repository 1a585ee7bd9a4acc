"""kornia_fn.viz: picture sizes, legend counts against the masks, line colours, ground truth by the epipolar rule."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from kornia_fn.data.synthetic import make_two_view
from kornia_fn.errors import InputError, OutputPathError
from kornia_fn.geometry import LABEL_THRESHOLD
from kornia_fn.viz import (
    COLOURS,
    EPIPOLAR_COLOUR,
    LEGEND_BACKGROUND,
    PANEL_GAP,
    draw_comparison,
    draw_matches,
    ground_truth_inliers,
    legend_band,
)

H0, W0, H1, W1 = 120, 160, 100, 140


def _images() -> tuple[np.ndarray, np.ndarray]:
    return np.zeros((H0, W0), dtype=np.uint8), np.zeros((H1, W1, 3), dtype=np.uint8)


def _random_matches(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    kp0 = rng.uniform([0, 0], [W0 - 1, H0 - 1], (n, 2))
    kp1 = rng.uniform([0, 0], [W1 - 1, H1 - 1], (n, 2))
    return kp0, kp1, rng.random(n) < 0.3


def test_picture_size_and_legend_counts_equal_the_mask(tmp_path: Path) -> None:
    import cv2

    image0, image1 = _images()
    kp0, kp1, inliers = _random_matches(500)
    path = tmp_path / "pictures" / "matches.png"
    picture = draw_matches(image0, image1, kp0, kp1, inliers, path, max_outliers=40, max_inliers=60)
    assert picture.legend_height > 0 and picture.image.dtype == np.uint8
    assert picture.image.shape == (picture.legend_height + max(H0, H1), W0 + W1, 3)
    assert picture.counts == {"outliers": int((~inliers).sum()), "inliers": int(inliers.sum())}
    assert sum(picture.counts.values()) == 500
    assert len(picture.drawn["outliers"]) == 40 and len(picture.drawn["inliers"]) == 60
    assert inliers[picture.drawn["inliers"]].all() and not inliers[picture.drawn["outliers"]].any()
    np.testing.assert_array_equal(cv2.imread(str(path)), picture.image)  # what is written is what is returned
    # Torch inputs, as FNFilter returns them, give the same picture.
    same = draw_matches(image0, image1, torch.from_numpy(kp0), torch.from_numpy(kp1), torch.from_numpy(inliers),
                        max_outliers=40, max_inliers=60)
    np.testing.assert_array_equal(same.image, picture.image)


def test_lines_have_their_category_colour() -> None:
    image0, image1 = _images()
    # An inlier and an outlier, both horizontal, one near the top of the images (the legend is above them).
    kp0 = np.array([[20.0, 90.0], [20.0, 5.0]])
    kp1 = np.array([[120.0, 90.0], [120.0, 5.0]])
    picture = draw_matches(image0, image1, kp0, kp1, np.array([True, False]))
    top = picture.legend_height
    for v, name in ((90, "inliers"), (5, "outliers")):
        y = top + v
        for x in (60, W0 + 10, W0 + 60):  # points along the line, away from the endpoints
            pixel = picture.image[y - 1:y + 2, x].astype(float).max(axis=0)  # the line's centre (anti-aliased)
            colour = np.array(COLOURS[name], dtype=float)
            alpha = pixel @ colour / (colour @ colour)
            assert alpha > 0.8 and np.abs(pixel - alpha * colour).max() <= 2, (name, x, pixel)
    assert tuple(picture.image[top + 110, 60]) == (0, 0, 0)  # the black image where no line passes
    assert (picture.image[:top, :80].min(axis=2) > 150).any()  # the legend's white text, above the images


def _known_pair() -> dict[str, torch.Tensor]:
    g = make_two_view(batch=1, n=60, seed=3, outliers=0.4)
    return {k: v[0] for k, v in g.items()}


def test_ground_truth_follows_the_epipolar_rule() -> None:
    g = _known_pair()
    labels = ground_truth_inliers(g["kp0"], g["kp1"], g["K"], g["K"], g["R"], g["t"])
    assert labels.dtype == torch.bool and labels.shape == (60,)
    assert labels[g["inlier"]].all()  # exact correspondences
    # The rule by hand: squared distances to both epipolar lines of the true E, summed, against LABEL_THRESHOLD.
    R, t = g["R"].numpy(), g["t"].numpy().reshape(3)
    E = np.cross(np.eye(3), t) @ R  # [t]_x R
    x0 = np.c_[g["x0"].numpy(), np.ones(60)]
    x1 = np.c_[g["x1"].numpy(), np.ones(60)]
    l1, l0 = x0 @ E.T, x1 @ E
    residual = np.einsum("ij,ij->i", x1, l1) ** 2
    distance = residual / (l1[:, 0] ** 2 + l1[:, 1] ** 2) + residual / (l0[:, 0] ** 2 + l0[:, 1] ** 2)
    np.testing.assert_array_equal(labels.numpy(), distance < LABEL_THRESHOLD)
    assert (~labels).sum() >= 15  # most random outliers are off their epipolar line


def test_ground_truth_moves_along_and_across_the_epipolar_line() -> None:
    g = _known_pair()
    i = int(torch.nonzero(g["inlier"])[0])
    E = np.cross(np.eye(3), g["t"].numpy().reshape(3)) @ g["R"].numpy()
    line = E @ np.append(g["x0"][i].numpy(), 1.0)  # the epipolar line of x0 in image 1, normalized coordinates
    along = np.array([line[1], -line[0]]) / np.hypot(line[0], line[1])
    across = line[:2] / np.hypot(line[0], line[1])
    kp1 = g["kp1"].clone()[[i, i]]
    kp1[0] += torch.from_numpy(40 * along)  # a wrong point on the epipolar line: the rule calls it an inlier
    kp1[1] += torch.from_numpy(40 * across)  # 40 px off the line (f = 600): an outlier
    labels = ground_truth_inliers(g["kp0"][[i, i]], kp1, g["K"], g["K"], g["R"], g["t"])
    assert labels.tolist() == [True, False]


def test_ground_truth_colours_and_counts(tmp_path: Path) -> None:
    g = _known_pair()
    labels = ground_truth_inliers(g["kp0"], g["kp1"], g["K"], g["K"], g["R"], g["t"])
    kept = torch.zeros(60, dtype=torch.bool)
    kept[::2] = True  # an opinion that is right on some matches and wrong on others
    image = np.zeros((480, 640), dtype=np.uint8)
    picture = draw_matches(image, image, g["kp0"], g["kp1"], kept, labels=labels)
    expected = {"outliers rejected": ~kept & ~labels, "true inliers rejected": ~kept & labels,
                "outliers kept": kept & ~labels, "true inliers kept": kept & labels}
    assert picture.counts == {name: int(mask.sum()) for name, mask in expected.items()}
    assert all(count > 0 for count in picture.counts.values())
    for name, mask in expected.items():
        np.testing.assert_array_equal(picture.drawn[name], np.flatnonzero(mask.numpy()))
    assert picture.image.shape == (picture.legend_height + 480, 1280, 3)


def test_comparison_has_both_panels_with_their_counts(tmp_path: Path) -> None:
    image0, image1 = _images()
    kp0, kp1, network = _random_matches(80, seed=1)
    robust = network & (np.arange(80) % 3 > 0)
    path = tmp_path / "compare.png"
    both = draw_comparison(image0, image1, kp0, kp1, network, robust, path)
    height = both.network.image.shape[0]
    assert both.image.shape == (2 * height + PANEL_GAP, W0 + W1, 3) and path.is_file()
    assert height == both.network.legend_height + max(H0, H1)
    assert both.network.counts["inliers"] == network.sum() and both.robust.counts["inliers"] == robust.sum()
    np.testing.assert_array_equal(both.image[:height], both.network.image)
    np.testing.assert_array_equal(both.image[height + PANEL_GAP:], both.robust.image)
    assert (both.image[height:height + PANEL_GAP] == 255).all()


def test_epipolar_lines_of_kept_matches() -> None:
    g = _known_pair()
    K = g["K"].numpy()
    E = np.cross(np.eye(3), g["t"].numpy().reshape(3)) @ g["R"].numpy()
    F = np.linalg.inv(K).T @ E @ np.linalg.inv(K)
    image = np.zeros((480, 640), dtype=np.uint8)
    plain = draw_matches(image, image, g["kp0"], g["kp1"], g["inlier"])
    lines = draw_matches(image, image, g["kp0"], g["kp1"], g["inlier"], F=F, epipolar_lines=3)
    assert len(lines.epipolar) == 3 and g["inlier"][lines.epipolar].all()
    assert (lines.image != plain.image).any() and lines.counts == plain.counts
    # The epipolar line of a kept match passes through its point in image 1: the pixel there is coloured.
    u, v = (int(round(c)) for c in g["kp1"][lines.epipolar[0]].tolist())
    v += lines.legend_height
    assert lines.image[v - 1:v + 2, 640 + u - 1:640 + u + 2].any()
    with pytest.raises(InputError, match="epipolar_lines needs F"):
        draw_matches(image, image, g["kp0"], g["kp1"], g["inlier"], epipolar_lines=2)


def test_bad_inputs_and_existing_pictures(tmp_path: Path) -> None:
    image0, image1 = _images()
    kp0, kp1, inliers = _random_matches(10)
    with pytest.raises(InputError, match=r"inliers must have shape \(10,\)"):
        draw_matches(image0, image1, kp0, kp1, inliers[:5])
    with pytest.raises(InputError, match=r"kp0 must have shape \(N, 2\)"):
        draw_matches(image0, image1, kp0[:, :1], kp1, inliers)
    with pytest.raises(InputError, match="image0 must be a uint8 image"):
        draw_matches(image0.astype(np.float32), image1, kp0, kp1, inliers)
    old = tmp_path / "old.png"
    old.write_bytes(b"keep me")
    for draw in (lambda **k: draw_matches(image0, image1, kp0, kp1, inliers, old, **k),
                 lambda **k: draw_comparison(image0, image1, kp0, kp1, inliers, inliers, old, **k)):
        with pytest.raises(OutputPathError, match="old.png exists; pass --overwrite"):
            draw()
        assert old.read_bytes() == b"keep me"
        draw(overwrite=True)
        assert old.read_bytes()[:4] == b"\x89PNG"
        old.write_bytes(b"keep me")
    with pytest.raises(OutputPathError, match="OpenCV cannot write pictures with extension '.xyz'"):
        draw_matches(image0, image1, kp0, kp1, inliers, tmp_path / "x.xyz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.png"]


def test_the_legend_is_a_dark_band_above_the_images_and_hides_none_of_them() -> None:
    rng = np.random.default_rng(5)
    image0 = rng.integers(0, 256, (H0, W0, 3), dtype=np.uint8)
    image1 = np.full((H1, W1, 3), 255, dtype=np.uint8)
    kp0, kp1, inliers = _random_matches(20)
    picture = draw_matches(image0, image1, kp0, kp1, inliers, title="a title", max_inliers=0, max_outliers=0)
    top = picture.legend_height
    # No line drawn: below the band are the images, every pixel as given (black under the shorter one).
    np.testing.assert_array_equal(picture.image[top:top + H0, :W0], image0)
    np.testing.assert_array_equal(picture.image[top:top + H1, W0:], image1)
    assert (picture.image[top + H1:, W0:] == 0).all()
    band = picture.image[:top].reshape(-1, 3)
    background = (band == LEGEND_BACKGROUND).all(axis=1)
    assert background.mean() > 0.7  # dark, whatever the images are
    assert (band[~background].min(axis=1) > np.max(LEGEND_BACKGROUND)).any()  # the white text
    # The title and both counts, side by side; on a narrower picture the counts wrap onto a row each.
    entries = [(f"{name}: {count} (0 drawn)", COLOURS[name]) for name, count in picture.counts.items()]
    np.testing.assert_array_equal(picture.image[:top], legend_band(W0 + W1, entries, "a title", scale_height=H0))
    narrow = legend_band(80, entries, "a title", scale_height=H0)
    assert narrow.shape[1] == 80 and narrow.shape[0] > top


def test_notes_are_rows_of_the_legend() -> None:
    image0, image1 = _images()
    kp0, kp1, inliers = _random_matches(20)
    plain = draw_matches(image0, image1, kp0, kp1, inliers, title="a title")
    noted = draw_matches(image0, image1, kp0, kp1, inliers, title="a title", notes=["verified", "score 0.9"])
    row = (noted.legend_height - plain.legend_height) // 2
    assert row > 5 and noted.legend_height == plain.legend_height + 2 * row  # one row per note
    np.testing.assert_array_equal(noted.image[noted.legend_height:], plain.image[plain.legend_height:])
    text = noted.image[plain.legend_height - row:noted.legend_height - row]  # the rows where the notes are
    assert (text.min(axis=2) > 150).any()
    assert noted.counts == plain.counts


def test_epipolar_lines_have_one_colour_their_swatch_and_no_category_has() -> None:
    assert EPIPOLAR_COLOUR not in COLOURS.values()
    g = _known_pair()
    K = g["K"].numpy()
    E = np.cross(np.eye(3), g["t"].numpy().reshape(3)) @ g["R"].numpy()
    F = np.linalg.inv(K).T @ E @ np.linalg.inv(K)
    image = np.zeros((480, 640), dtype=np.uint8)
    lines = draw_matches(image, image, g["kp0"], g["kp1"], g["inlier"], F=F, epipolar_lines=4, max_inliers=0,
                         max_outliers=0)
    below_legend = lines.image[lines.legend_height:].reshape(-1, 3).astype(int)
    lit = below_legend[below_legend.max(axis=1) > 0]
    # every lit pixel below the legend is a shade of the one colour (anti-aliasing scales it)
    colour = np.array(EPIPOLAR_COLOUR, dtype=float)
    alpha = lit @ colour / (colour @ colour)
    assert lit.size and np.abs(lit - alpha[:, None] * colour).max() <= 2
    # the legend's band has the swatch in that colour
    legend = lines.image[:lines.legend_height].reshape(-1, 3)
    assert (legend == EPIPOLAR_COLOUR).all(axis=1).any()


def test_long_notes_wrap_inside_the_band() -> None:
    one = legend_band(300, [], notes=["short"])
    wrapped = legend_band(300, [], notes=[" ".join(["word"] * 40)])
    assert wrapped.shape[1] == 300 and wrapped.shape[0] >= 3 * (one.shape[0] - 4) + 4  # three rows or more
    right = wrapped[:, -4:].reshape(-1, 3)
    assert (right == LEGEND_BACKGROUND).all()  # no text cut at the band's right edge
