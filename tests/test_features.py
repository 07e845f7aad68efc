
import numpy as np
import pytest

from surgvision.errors import InputError
from surgvision.features._reference import reference_fhog
from surgvision.features.conv import convolve, convolve_direct, convolve_same_size
from surgvision.features.fhog import fhog, pad_features
from surgvision.features.pyramid import feature_pyramid


def natural_image(rng, h=45, w=53):
    import cv2

    im = rng.uniform(0, 255, (h, w, 3))
    im = cv2.GaussianBlur(im, (0, 0), 1.5)
    cv2.line(im, (3, 40), (50, 5), (250, 30, 10), 2)
    cv2.circle(im, (20, 20), 9, (10, 200, 90), -1)
    return np.clip(im, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("shape", [(48, 160), (45, 53), (130, 97)])
def test_one_thread_gives_the_parallel_result_bit_for_bit(rng, shape):
    # the classical detector's crops take the one-thread path; its models were trained on the
    # parallel one
    im = natural_image(rng, *shape)
    for reduced in (False, True):
        one = fhog(im, 8, reduced, parallel=False)
        assert np.array_equal(one, fhog(im, 8, reduced, parallel=True))


@pytest.mark.parametrize("sbin", [4, 8])
@pytest.mark.parametrize("kind", ["natural", "random"])
def test_matches_reference_transcription(rng, sbin, kind):
    im = natural_image(rng) if kind == "natural" else rng.integers(0, 256, (41, 50, 3)).astype(np.uint8)
    ref = reference_fhog(im, sbin)
    full = fhog(im, sbin, reduced=False)
    assert full.shape == ref.shape
    np.testing.assert_allclose(full[..., :31], ref[..., :31], atol=2e-5)
    red = fhog(im, sbin, reduced=True)
    np.testing.assert_allclose(red[..., :9], ref[..., 18:27], atol=2e-5)
    assert not red[..., 9].any()


def test_grey_image_is_one_channel(rng):
    g = natural_image(rng)[..., 0]
    np.testing.assert_allclose(fhog(g, 4, False), reference_fhog(g, 4), atol=2e-5)


def test_constant_image_has_no_orientation_energy():
    f = fhog(np.full((64, 64, 3), 120, np.uint8), 8, reduced=False)
    assert f.shape == (6, 6, 32) and not f.any()


def test_values_bounded_by_clip_times_normalisers(rng):
    f = fhog(rng.integers(0, 256, (96, 96, 3)).astype(np.uint8), 8, reduced=False)
    assert f[..., :27].max() <= 0.5 * 4 * 0.2 + 1e-6
    assert f[..., 27:31].max() <= 0.2357 * 18 * 0.2 + 1e-6
    assert f.min() >= 0


def test_mirror_permutes_orientation_channels_exactly(rng):
    # a horizontal flip maps angle t to 180 - t: unsigned bin o -> (9 - o) % 9, signed o -> (9 - o) % 18
    # sizes that are multiples of sbin keep the cell grid symmetric; float noise avoids exact
    # vertical gradients (dx = 0), where voc-dpm breaks the 80/100-degree tie towards bin 4
    im = natural_image(rng, 48, 56) + rng.uniform(0, 0.5, (48, 56, 3))
    a = fhog(im, 8, reduced=False)
    b = fhog(im[:, ::-1].copy(), 8, reduced=False)[:, ::-1]
    np.testing.assert_allclose(b[..., 18:27], a[..., 18:27][..., [(9 - o) % 9 for o in range(9)]], atol=1e-5)
    np.testing.assert_allclose(b[..., :18], a[..., :18][..., [(9 - o) % 18 for o in range(18)]], atol=1e-5)


def test_rotation_by_180_keeps_unsigned_channels(rng):
    im = natural_image(rng, 48, 56)
    a = fhog(im, 8)[..., :9]
    b = fhog(np.rot90(im, 2).copy(), 8)[..., :9]
    np.testing.assert_allclose(np.rot90(b, 2), a, atol=1e-5)


def test_rotation_by_90_moves_energy_by_four_and_a_half_bins():
    # 90 degrees is 4.5 bins of 20 degrees, so a quarter turn is no exact permutation of the 9
    # channels: a structure whose gradients sit on bin centre k lands on the boundary between
    # bins k+4 and k+5, and one on a boundary lands on a centre. Bars at 10 + 20 k degrees (bin
    # boundaries) rotate into bars at bin centres.
    import cv2

    for k in range(9):
        im = np.zeros((96, 96), np.uint8)
        t = np.radians(10 + 20 * k)  # gradient direction; the bar runs perpendicular to it
        d = np.array([-np.sin(t), np.cos(t)])
        c = np.array([48.0, 48.0])
        cv2.line(im, tuple(np.rint(c - 60 * d).astype(int)), tuple(np.rint(c + 60 * d).astype(int)), 255, 9)
        im = cv2.GaussianBlur(im, (0, 0), 1.0)
        a = fhog(im, 8)[..., :9].sum(axis=(0, 1))
        b = fhog(np.rot90(im).copy(), 8)[..., :9].sum(axis=(0, 1))
        # before: energy in bins k and k+1; after a quarter turn: concentrated at k+5
        assert int(np.argmax(a)) in (k, (k + 1) % 9)
        assert int(np.argmax(b)) == (k + 5) % 9
        assert b[(k + 5) % 9] > 0.5 * b.sum()


def test_horizontal_edge_lights_the_vertical_gradient_bin():
    im = np.zeros((64, 64, 3), np.uint8)
    im[32:] = 255  # a horizontal edge: gradient along +y, 90 degrees -> unsigned bin 4 (80..100 deg)
    f = fhog(im, 8)
    energy = f[..., :9].sum(axis=(0, 1))
    assert int(np.argmax(energy)) in (4, 5) and energy[4] >= energy[5]
    assert energy[[0, 1, 7, 8]].sum() < 1e-6


def test_truncation_channel_is_one_exactly_in_padding(rng):
    f = fhog(natural_image(rng), 8)
    p = pad_features(f, 2, 3)
    assert p.shape == (f.shape[0] + 4, f.shape[1] + 6, 10)
    inside = np.zeros(p.shape[:2], bool)
    inside[2:-2, 3:-3] = True
    assert (p[..., 9][inside] == 0).all() and (p[..., 9][~inside] == 1).all()
    assert not p[..., :9][~inside].any()


def test_pyramid_levels_and_scales(rng):
    im = natural_image(rng, 120, 160)
    pyr = feature_pyramid(im, sbin=8, n_levels=13, pad=(1, 2))
    assert len(pyr.levels) == 13
    np.testing.assert_allclose(pyr.scales[[0, 12]], [1.0, 0.5])
    assert np.all(np.diff(pyr.scales) < 0)
    assert pyr.levels[0].shape == (15 - 2 + 2, 20 - 2 + 4, 10)
    assert pyr.levels[12].shape == (round(60 / 8) - 2 + 2, 10 - 2 + 4, 10)


def test_pyramid_of_some_levels_equals_the_full_pyramid_there(rng):
    img = rng.integers(0, 256, size=(70, 90, 3)).astype(np.uint8)
    full = feature_pyramid(img, 8, 7, pad=(2, 3))
    part = feature_pyramid(img, 8, 7, pad=(2, 3), only=[1, 4])
    assert [lev is None for lev in part.levels] == [True, False, True, True, False, True, True]
    assert np.array_equal(part.levels[1], full.levels[1]) and np.array_equal(part.levels[4], full.levels[4])
    assert np.array_equal(part.scales, full.scales)
    with pytest.raises(InputError, match="levels"):
        feature_pyramid(img, 8, 7, only=[7])


@pytest.mark.parametrize("shape", [(1, 1), (3, 2), (6, 6), (10, 10)])
def test_convolution_equals_direct_loop(rng, shape):
    F = rng.normal(size=(23, 31, 10)).astype(np.float32)
    T = rng.normal(size=(7, *shape, 10)).astype(np.float32)
    R = convolve_same_size(F, T, chunk_bytes=4096)  # tiny chunks exercise the row blocking
    for k in range(7):
        np.testing.assert_allclose(R[k], convolve_direct(F, T[k]), rtol=1e-4, atol=1e-3)


def test_mixed_sizes_and_too_large_templates(rng):
    F = rng.normal(size=(8, 9, 10)).astype(np.float32)
    ts = [rng.normal(size=(3, 3, 10)), rng.normal(size=(12, 4, 10)), rng.normal(size=(3, 3, 10))]
    out = convolve(F, ts)
    assert out[0].shape == (6, 7) and out[1].shape == (0, 6) and out[2].shape == (6, 7)
    np.testing.assert_allclose(out[2], convolve_direct(F, ts[2]), rtol=1e-4, atol=1e-3)


@pytest.mark.parametrize("bad, match", [
    (np.zeros((0, 10, 3)), "empty"),
    (np.zeros((20, 20, 4)), "alpha"),
    (np.zeros((20, 20, 2)), "H x W"),
    (np.full((20, 20, 3), np.nan), "NaN"),
])
def test_bad_images(bad, match):
    with pytest.raises(InputError, match=match):
        fhog(bad)


def test_bad_sbin_and_tiny_images():
    with pytest.raises(InputError, match="sbin"):
        fhog(np.zeros((20, 20, 3)), sbin=1)
    assert fhog(np.zeros((10, 10, 3)), sbin=8).shape == (0, 0, 10)
    assert fhog(np.zeros((2, 2, 3)), sbin=8).shape == (0, 0, 10)
    with pytest.raises(InputError, match="channels"):
        convolve_same_size(np.zeros((5, 5, 10)), np.zeros((1, 2, 2, 9)))
