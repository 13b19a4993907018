"""Features: extraction, validation, serialisation, matching."""

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest

from surveyor.errors import UserInputError
from surveyor.geometry.features import Features, extract_features, match_features

#: Real images (TUM RGB-D fr3/teddy, CC BY 4.0, ../shared/data/loc/README.md).
SHARED_LOC = Path(__file__).resolve().parents[2] / "shared" / "data" / "loc"
TEDDY_QUERY = "1341841878.126808.jpg"


def _texture(seed=0, size=(240, 320)):
    rng = np.random.default_rng(seed)
    img = cv2.resize(
        rng.integers(0, 256, (size[0] // 8, size[1] // 8), dtype=np.uint8),
        size[::-1],
        interpolation=cv2.INTER_NEAREST,
    )
    return cv2.GaussianBlur(img, (3, 3), 0)


@pytest.mark.parametrize("detector", ["orb", "sift"])
def test_extract_gray_and_bgr(detector):
    gray = _texture()
    a = extract_features(gray, detector, 300)
    b = extract_features(cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR), detector, 300)
    assert 50 < len(a) <= 300 + 10
    assert a.keypoints.shape == (len(a), 2) and a.keypoints.dtype == np.float32
    assert a.descriptors.shape[0] == len(a)
    assert a.descriptors.dtype == np.uint8  # SIFT compact (compact_sift)
    assert np.allclose(a.keypoints, b.keypoints)
    assert a.image_size == (320, 240)


def test_bad_images():
    for bad in (
        None,
        np.zeros((0, 0), np.uint8),
        np.zeros((10, 10), np.float32),
        np.zeros((4, 4, 2), np.uint8),
    ):
        with pytest.raises(UserInputError):
            extract_features(bad)
    with pytest.raises(UserInputError):
        extract_features(_texture(), "surf")
    flat = extract_features(np.full((120, 160), 128, np.uint8))
    assert len(flat) == 0 and flat.descriptors.shape == (0, 32)


@pytest.mark.parametrize("detector", ["orb", "sift"])
def test_bytes_round_trip(detector):
    f = extract_features(_texture(1), detector, 200)
    g = Features.from_bytes(f.to_bytes())
    for name in ("keypoints", "size", "angle", "response", "octave", "descriptors"):
        assert np.array_equal(getattr(f, name), getattr(g, name))
    assert g.detector == detector and g.image_size == f.image_size
    empty = Features.from_bytes(Features.empty("orb").to_bytes())
    assert len(empty) == 0
    with pytest.raises(UserInputError):
        Features.from_bytes(b"garbage")


@pytest.mark.parametrize(
    ("detector", "method"), [("orb", "bf"), ("orb", "flann"), ("sift", "bf"), ("sift", "flann")]
)
def test_match_shifted_image(detector, method):
    big = _texture(2, (260, 340))
    img, shifted = big[:240, :320], big[5:245, 9:329]  # the scene moves by (-9, -5) px
    a = extract_features(img, detector, 400)
    b = extract_features(shifted, detector, 400)
    m = match_features(a, b, method=method)
    assert m.shape[1] == 2 and len(m) > 30
    d = b.keypoints[m[:, 1]] - a.keypoints[m[:, 0]]
    good = np.linalg.norm(d - [-9, -5], axis=1) < 1.5
    assert good.mean() > 0.85
    assert len(np.unique(m[:, 1])) == len(m)  # one-to-one


def test_match_validation():
    a = extract_features(_texture(), "orb", 100)
    s = extract_features(_texture(), "sift", 100)
    with pytest.raises(UserInputError):
        match_features(a, s)
    with pytest.raises(UserInputError):
        match_features(a, a, ratio=1.5)
    assert match_features(a, Features.empty("orb")).shape == (0, 2)


def test_orb_keypoints_are_spread_over_the_image():
    # Strong texture in one corner, weak texture elsewhere: strongest-first ORB piles its
    # keypoints into the corner; the spread selection still covers the weak cells.
    img = _texture(3, (480, 640)).astype(np.float32)
    img = (128 + (img - 128) * 0.5).astype(np.uint8)
    img[:160, :200] = _texture(4, (160, 200))
    n = 400
    spread = extract_features(img, "orb", n)
    plain = extract_features(img, "orb", n, spread=False)
    assert len(spread) == n and len(plain) <= n + 10

    def share_in_corner(f):
        return float(np.mean((f.keypoints[:, 0] < 200) & (f.keypoints[:, 1] < 160)))

    def cells(f):
        return len({(int(x // 80), int(y // 80)) for x, y in f.keypoints})

    assert share_in_corner(plain) > 0.5 and share_in_corner(spread) < 0.35
    assert cells(spread) >= cells(plain) + 10
    assert len(extract_features(_texture(), "orb", 5000)) <= 5000


def test_bf_matching_equals_opencv_bfmatcher():
    a = extract_features(_texture(5), "orb", 300)
    b = extract_features(_texture(5)[3:, 4:], "orb", 300)
    knn = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(a.descriptors, b.descriptors, k=2)
    expected = {(m[0].queryIdx, m[0].trainIdx) for m in knn if m[0].distance < 0.8 * m[1].distance}
    got = match_features(a, b, cross_check=False)
    assert {tuple(p) for p in got} <= expected and len(got) >= 0.95 * len(expected)


def _float_features(descriptors: np.ndarray) -> Features:
    n = len(descriptors)
    zero = np.zeros(n, np.float32)
    return Features(np.zeros((n, 2), np.float32), zero, zero, zero, np.zeros(n, np.int32),
                    np.ascontiguousarray(descriptors, np.float32), "sift")


@pytest.mark.parametrize("cross_check", [True, False])
@pytest.mark.parametrize("source", ["sift", "random"])
def test_float_matching_equals_opencv_brute_force(cross_check, source):
    """The one-product float matcher gives exactly OpenCV's brute-force ratio-test (and mutual)
    matches, for the row search and for the cross-check done only on the matched columns; without
    the cross-check a reference keypoint keeps its first query match."""
    if source == "sift":
        a = extract_features(_texture(7), "sift", 400)
        b = extract_features(_texture(7)[6:, 3:], "sift", 300)
    else:  # integer-valued descriptors of very different norms (SIFT's are all ≈ 512)
        rng = np.random.default_rng(3)
        base = rng.integers(0, 60, (300, 128)).astype(np.float32)
        scale = rng.integers(1, 4, (300, 1)).astype(np.float32)
        a, b = (_float_features(base * scale + rng.integers(0, 9, (300, 128))),
                _float_features(base[::-1] * scale[::-1] + rng.integers(0, 9, (300, 128))))
    bf = cv2.BFMatcher(cv2.NORM_L2)
    knn = bf.knnMatch(a.descriptors, b.descriptors, k=2)
    expected = {(m[0].queryIdx, m[0].trainIdx) for m in knn if m[0].distance < 0.8 * m[1].distance}
    if cross_check:
        back = {m.queryIdx: m.trainIdx for m in bf.match(b.descriptors, a.descriptors)}
        expected = {(i, j) for i, j in expected if back[j] == i}
    else:  # one query keypoint per reference keypoint: the first
        expected = {(min(i for i, k in expected if k == j), j) for j in {j for _, j in expected}}
    got = match_features(a, b, cross_check=cross_check)
    assert len(expected) > 40
    assert {tuple(p) for p in got} == expected
    assert len(np.unique(got[:, 1])) == len(got)


def test_sift_scale_caps_the_finest_octave():
    """Small images keep OpenCV's doubling; larger ones are searched at a power-of-two scale whose
    longer side fits SIFT_MAX_SIDE (a 12 MP phone photo at a quarter, not doubled to 8064 px)."""
    from surveyor.geometry.features import SIFT_MAX_SIDE, sift_scale

    assert SIFT_MAX_SIDE == 1600
    assert sift_scale(640, 480) == 2.0
    assert sift_scale(800, 600) == 2.0
    assert sift_scale(912, 684) == 1.0
    assert sift_scale(1536, 1024) == 1.0
    assert sift_scale(4032, 3024) == 0.25
    assert sift_scale(480, 640) == 2.0  # portrait: the longer side counts


@pytest.mark.skipif(not SHARED_LOC.exists(), reason="shared/data/loc not present")
def test_sift_on_a_large_image_maps_keypoints_back_to_it():
    """A 2× nearest-neighbour enlargement of an image (1280 × 960) is searched at scale 1, i.e.
    OpenCV's doubling of its area-averaged half, which is the original image exactly: the same
    keypoints (in the large image's pixel-centre coordinates), sizes and descriptors as the
    original's, octaves one up."""
    image = cv2.imread(str(SHARED_LOC / "tum_fr3_teddy" / "queries" / TEDDY_QUERY), cv2.IMREAD_GRAYSCALE)
    large = cv2.resize(image, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
    small, big = extract_features(image, "sift", 500), extract_features(large, "sift", 500)
    assert big.image_size == (1280, 960) and len(big) == len(small) > 400
    np.testing.assert_allclose(big.keypoints, 2 * (small.keypoints + 0.5) - 0.5, atol=1e-3)
    np.testing.assert_allclose(big.size, 2 * small.size, rtol=1e-6)
    np.testing.assert_array_equal(big.descriptors, small.descriptors)
    np.testing.assert_array_equal(_signed_octave(big), _signed_octave(small) + 1)


def _signed_octave(feats):
    low = feats.octave & 255  # OpenCV packs the octave as a signed byte (-1: the doubled image)
    return np.where(low >= 128, low - 256, low)


def _teddy_gray():
    return cv2.imread(str(SHARED_LOC / "tum_fr3_teddy" / "queries" / TEDDY_QUERY), cv2.IMREAD_GRAYSCALE)


@pytest.mark.skipif(not SHARED_LOC.exists(), reason="shared/data/loc not present")
def test_sift_descriptors_are_opencvs_float_ones_in_a_quarter_of_the_space():
    """On a real image (TUM fr3/teddy, 640 × 480: OpenCV's own doubling, sift_scale 2) the compact
    uint8 descriptors are exactly OpenCV's float32 SIFT descriptors, and the cached blob is about a
    quarter of the float one's size."""
    image = _teddy_gray()
    ours = extract_features(image, "sift", 1000)
    keypoints, opencv = cv2.SIFT.create(1000).detectAndCompute(image, None)
    assert ours.descriptors.dtype == np.uint8 and opencv.dtype == np.float32 and len(ours) > 400
    np.testing.assert_array_equal(ours.descriptors.astype(np.float32), opencv)
    np.testing.assert_allclose(ours.keypoints, [k.pt for k in keypoints])
    as_float = dataclasses.replace(ours, descriptors=opencv)
    assert len(ours.to_bytes()) < 0.35 * len(as_float.to_bytes())


@pytest.mark.skipif(not SHARED_LOC.exists(), reason="shared/data/loc not present")
def test_float32_sift_of_an_earlier_version_loads_compact_and_matches_the_same():
    """A feature blob written with float32 SIFT descriptors (what earlier versions cached) comes
    back uint8 with the same values; float descriptors that are not whole numbers stay float.
    Matching compact, float32 or mixed descriptors gives the same pairs (brute force and FLANN)."""
    image = _teddy_gray()
    compact = extract_features(image, "sift", 600)
    other = extract_features(image[8:, 5:], "sift", 600)
    old = dataclasses.replace(compact, descriptors=compact.descriptors.astype(np.float32))
    loaded = Features.from_bytes(old.to_bytes())
    assert loaded.descriptors.dtype == np.uint8
    np.testing.assert_array_equal(loaded.descriptors, compact.descriptors)
    fractional = dataclasses.replace(compact, descriptors=old.descriptors + np.float32(0.25))
    assert Features.from_bytes(fractional.to_bytes()).descriptors.dtype == np.float32
    other_float = dataclasses.replace(other, descriptors=other.descriptors.astype(np.float32))
    for method in ("bf", "flann"):
        expected = match_features(old, other_float, method=method)
        assert len(expected) > 100
        for a, b in ((compact, other), (compact, other_float), (old, other)):
            np.testing.assert_array_equal(match_features(a, b, method=method), expected)
