"""Minimal rectangles from column extents: the same rectangle as cv2 on every mask pixel, read off an
RLE without decoding it."""

import cv2
import numpy as np
import pytest

from surgvision.errors import InputError
from surgvision.io.coco import encode_mask, rle_column_extents
from surgvision.mapping.locmap import extents_rectangle, mask_rectangle


def all_pixels_rectangle(mask):
    """The reference: cv2.minAreaRect over every mask pixel, widened by half a pixel."""
    (cx, cy), (w, h), ang = cv2.minAreaRect(cv2.findNonZero(mask.astype(np.uint8)))
    return cv2.boxPoints(((cx, cy), (w + 1.0, h + 1.0), ang)).astype(float)


def random_masks(rng, n):
    for _ in range(n):
        m = np.zeros((rng.integers(20, 90), rng.integers(20, 120)), np.uint8)
        if rng.uniform() < 0.5:
            c = rng.uniform(5, np.array(m.shape[::-1]) - 5)
            box = cv2.boxPoints(((c[0], c[1]), (rng.uniform(2, 60), rng.uniform(1, 20)), rng.uniform(0, 180)))
            cv2.fillPoly(m, [np.rint(box).astype(np.int32)], 1)
        else:
            m = (cv2.GaussianBlur(rng.normal(size=m.shape), (0, 0), 3) > 0.1).astype(np.uint8)
        if m.any():
            yield m


def test_extents_from_the_rle_are_those_of_the_decoded_mask():
    rng = np.random.default_rng(3)
    for m in random_masks(rng, 200):
        H = m.shape[0]
        any_ = m.any(axis=0)
        lo = np.where(any_, np.argmax(m, axis=0), -1)
        hi = np.where(any_, H - 1 - np.argmax(m[::-1], axis=0), -1)
        rle = encode_mask(m)
        for r in (rle, {"size": rle["size"], "counts": runs(m)}):
            got_lo, got_hi = rle_column_extents(r)
            assert np.array_equal(got_lo, lo) and np.array_equal(got_hi, hi)


def runs(m):
    """Uncompressed COCO counts (column-major runs, starting with zeros), by hand."""
    flat = m.T.reshape(-1)
    edges = np.flatnonzero(np.diff(flat)) + 1
    bounds = np.concatenate([[0], edges, [len(flat)]])
    counts = np.diff(bounds).tolist()
    return ([0] + counts) if flat[0] else counts


def test_rectangle_of_the_extents_is_the_all_pixels_rectangle():
    rng = np.random.default_rng(4)
    n = 0
    for m in random_masks(rng, 300):
        ref, got = all_pixels_rectangle(m), mask_rectangle(m)
        assert np.allclose(np.sort(ref, axis=0), np.sort(got, axis=0), atol=1e-4)
        assert np.array_equal(extents_rectangle(*rle_column_extents(encode_mask(m))), got)
        n += 1
    assert n > 250


@pytest.mark.parametrize("rle, field", [
    ({"size": [4, 4], "counts": "!!"}, "counts"),  # characters below '0'
    ({"size": [4, 4], "counts": [3, 20]}, "counts"),  # runs past the image
    ({"size": [4, 4], "counts": [3, 2]}, "counts"),  # runs short of the image
    ({"size": [4, 4], "counts": "1"}, "counts"),  # a truncated varint
    ({"size": [4, 0], "counts": [0]}, "size"),
    ({"counts": [16]}, "segmentation"),
])
def test_corrupt_rles_are_refused(rle, field):
    with pytest.raises(InputError, match=field):
        rle_column_extents(rle)


def test_empty_extents_are_an_empty_mask():
    with pytest.raises(InputError, match="empty mask"):
        extents_rectangle(np.full(5, -1), np.full(5, -1))
