"""Local features (ORB, SIFT), their compact serialisation, and descriptor matching.

Keypoints are kept as plain arrays (not ``cv2.KeyPoint`` objects) so they serialise cheaply,
vectorise, and can be cached in the project file as one BLOB per image.
"""

from __future__ import annotations

import dataclasses
import io
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from surveyor.errors import UserInputError

DETECTORS: tuple[str, ...] = ("orb", "sift")
#: Keypoints per image unless a caller says otherwise (also the pipeline's default).
DEFAULT_MAX_FEATURES = 1000
#: SIFT's finest octave sees the image at a power-of-two scale (at most 2, OpenCV's own doubling)
#: that keeps it within this many pixels on the longer side (:func:`sift_scale`).
SIFT_MAX_SIDE = 1600
MATCHERS: tuple[str, ...] = ("bf", "flann")
#: 2: SIFT descriptors stored as uint8 (:func:`compact_sift`); version 1 blobs (float32 SIFT) are
#: read as well, and an older Surveyor refuses version 2 (and extracts again) instead of failing
#: on uint8 SIFT.
FORMAT_VERSION = 2
_MAGIC = "surveyor-features"


@dataclass(frozen=True, eq=False)
class Features:
    """Keypoints and descriptors of one image.

    Attributes
    ----------
    keypoints:
        ``(N, 2)`` float32 pixel coordinates ``(u, v)`` in the distorted image.
    size, angle, response:
        ``(N,)`` float32 keypoint diameter (px), orientation (deg), detector response.
    octave:
        ``(N,)`` int32 pyramid octave as OpenCV packs it.
    descriptors:
        ``(N, 32)`` uint8 for ORB; ``(N, 128)`` uint8 for SIFT as extracted (OpenCV's float SIFT
        values are whole numbers 0–255, :func:`compact_sift`), float32 from other sources.
    detector:
        ``"orb"`` or ``"sift"``.
    image_size:
        ``(width, height)`` of the image the features come from.
    """

    keypoints: np.ndarray
    size: np.ndarray
    angle: np.ndarray
    response: np.ndarray
    octave: np.ndarray
    descriptors: np.ndarray
    detector: str
    image_size: tuple[int, int] = field(default=(0, 0))

    def __len__(self) -> int:
        return int(self.keypoints.shape[0])

    @classmethod
    def empty(cls, detector: str, image_size: tuple[int, int] = (0, 0)) -> Features:
        """Features of an image where nothing was detected."""
        width = 32 if detector == "orb" else 128
        zero = np.zeros(0, np.float32)
        return cls(
            np.zeros((0, 2), np.float32),
            zero,
            zero,
            zero,
            np.zeros(0, np.int32),
            np.zeros((0, width), np.uint8),
            detector,
            image_size,
        )

    def to_bytes(self) -> bytes:
        """Serialise to a compact, versioned ``.npz`` byte string (no pickle)."""
        buffer = io.BytesIO()
        np.savez(
            buffer,
            magic=np.array(_MAGIC),
            version=np.array(FORMAT_VERSION, np.int32),
            detector=np.array(self.detector),
            image_size=np.asarray(self.image_size, np.int32),
            keypoints=self.keypoints,
            size=self.size,
            angle=self.angle,
            response=self.response,
            octave=self.octave,
            descriptors=self.descriptors,
        )
        return buffer.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> Features:
        """Inverse of :meth:`to_bytes`; raises :class:`UserInputError` on foreign or newer data."""
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as z:
                if str(z["magic"]) != _MAGIC:
                    raise UserInputError("not a Surveyor feature blob")
                version = int(z["version"])
                if version > FORMAT_VERSION:
                    raise UserInputError(
                        f"feature blob version {version} is newer than this Surveyor ({FORMAT_VERSION})"
                    )
                size = z["image_size"]
                detector = str(z["detector"])
                descriptors = z["descriptors"]
                return cls(
                    z["keypoints"],
                    z["size"],
                    z["angle"],
                    z["response"],
                    z["octave"],
                    compact_sift(descriptors) if detector == "sift" else descriptors,
                    detector,
                    (int(size[0]), int(size[1])),
                )
        except (ValueError, KeyError, OSError) as error:
            raise UserInputError(f"corrupt feature blob: {error}") from error

    def to_cv_keypoints(self) -> list[cv2.KeyPoint]:
        """The keypoints as ``cv2.KeyPoint`` objects (for drawing)."""
        return [
            cv2.KeyPoint(float(u), float(v), float(s), float(a), float(r), int(o))
            for (u, v), s, a, r, o in zip(
                self.keypoints, self.size, self.angle, self.response, self.octave, strict=True
            )
        ]


def to_gray(image: np.ndarray) -> np.ndarray:
    """Validate an image and return it as 8-bit single channel.

    Raises
    ------
    UserInputError
        ``None``, empty, wrong dtype or wrong number of channels.
    """
    if image is None:
        raise UserInputError("no image (None): the file may be missing or unreadable")
    image = np.asarray(image)
    if image.size == 0 or image.ndim not in (2, 3):
        raise UserInputError(f"not an image: shape {image.shape}")
    if image.dtype != np.uint8:
        if image.dtype == np.uint16:
            image = (image >> 8).astype(np.uint8)
        else:
            raise UserInputError(f"images must be 8-bit (uint8), got {image.dtype}")
    if image.ndim == 3:
        channels = image.shape[2]
        if channels == 1:
            image = image[:, :, 0]
        elif channels == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        elif channels == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
        else:
            raise UserInputError(f"images need 1, 3 or 4 channels, got {channels}")
    return np.ascontiguousarray(image)


def _detector(detector: str, max_features: int):
    if detector == "orb":
        # FAST threshold lowered a little so low-contrast indoor walls still give keypoints.
        return cv2.ORB.create(nfeatures=max_features, scaleFactor=1.2, nlevels=8, fastThreshold=12)
    if detector == "sift":
        return cv2.SIFT.create(nfeatures=max_features)
    raise UserInputError(f"unknown feature detector {detector!r}; choose one of {', '.join(DETECTORS)}")


def _spread(keypoints, n: int, shape: tuple[int, ...], cells: int = 48) -> list:
    """At most ``n`` keypoints, taken round-robin over a grid of about ``cells`` image cells."""
    if len(keypoints) <= n:
        return list(keypoints)
    h, w = shape[:2]
    nx = max(1, round(math.sqrt(cells * w / h)))
    ny = max(1, round(cells / nx))
    pts = np.array([k.pt for k in keypoints])
    resp = np.array([k.response for k in keypoints])
    cell = np.minimum((pts[:, 1] * ny / h).astype(int), ny - 1) * nx + np.minimum(
        (pts[:, 0] * nx / w).astype(int), nx - 1
    )
    order = np.lexsort((-resp, cell))
    sorted_cell = cell[order]
    start = np.searchsorted(sorted_cell, sorted_cell, side="left")
    rank = np.empty(len(order), int)
    rank[order] = np.arange(len(order)) - start
    chosen = np.lexsort((-resp, rank))[:n]
    return [keypoints[i] for i in chosen]


def extract_features(
    image: np.ndarray,
    detector: str = "orb",
    max_features: int = DEFAULT_MAX_FEATURES,
    mask: np.ndarray | None = None,
    spread: bool = True,
) -> Features:
    """Detect keypoints and compute descriptors.

    Parameters
    ----------
    image:
        ``(H, W)`` gray or ``(H, W, 3)`` BGR uint8 image.
    detector:
        ``"orb"`` (fast, binary, default) or ``"sift"`` (slower, better for relative pose; its
        finest octave at :func:`sift_scale`, not always OpenCV's doubled image).
    max_features:
        Upper bound on the number of keypoints kept (strongest first).
    mask:
        Optional ``(H, W)`` uint8 mask, non-zero where features may be detected.
    spread:
        ORB only: detect ``3 × max_features`` candidates and keep the strongest of each cell of
        a ~48-cell grid in turn, so the keypoints cover the image. On the paper protocol
        (quick, 600 keypoints) this took `fused` from 0.18 m to 0.05 m mean error: poses and
        PnP need correspondences spread over the image more than the very strongest corners.
        ``False``: ORB's own strongest-first selection.

    Returns
    -------
    Features
        Possibly empty (a texture-less image gives zero keypoints, not an error).
    """
    if max_features <= 0:
        raise UserInputError(f"max_features must be positive, got {max_features}")
    gray = to_gray(image)
    if detector == "orb" and spread:
        # Detect three times as many, keep the strongest of each image cell in turn, so the
        # keypoints cover the image instead of piling up on the most contrasted texture.
        algo = _detector(detector, 3 * max_features)
        keypoints = _spread(algo.detect(gray, mask), max_features, gray.shape)
        keypoints, descriptors = algo.compute(gray, keypoints)
    elif detector == "sift":
        return _sift_features(gray, max_features, mask)
    else:
        algo = _detector(detector, max_features)
        keypoints, descriptors = algo.detectAndCompute(gray, mask)
    return _as_features(keypoints, descriptors, detector, (gray.shape[1], gray.shape[0]))


def feature_key(detector: str, max_features: int, spread: bool = True) -> str:
    """A key naming every setting of :func:`extract_features` that changes what it extracts (the
    project file's feature cache is keyed by it), e.g. ``"orb:500:spread"``,
    ``"orb:2000:strongest"``, ``"sift:500:1600px"``.

    Entries written under the earlier keys (``"orb"``, ``"orb@1000"``: strongest-first keypoints,
    2000 by default; ``"sift:1000"``: SIFT always on the doubled image) never match, so features
    of the old extractor are extracted again rather than served as the new ones.
    """
    if detector == "orb":  # only ORB has the spread selection
        return f"orb:{max_features}:{'spread' if spread else 'strongest'}"
    if detector == "sift":  # the finest octave's size cap (sift_scale)
        return f"sift:{max_features}:{SIFT_MAX_SIDE}px"
    return f"{detector}:{max_features}"


def sift_scale(width: int, height: int, max_side: int = SIFT_MAX_SIDE) -> float:
    """The scale of SIFT's finest octave for an image: 2 (OpenCV's doubling, what small images
    need for enough keypoints) halved until the longer side fits ``max_side``.

    OpenCV always doubles the image first, so a 912 × 684 query was searched at 1824 × 1368 and a
    12 MP phone photo at 8064 × 6048 (seconds and gigabytes); the doubled octave holds 3/4 of the
    pyramid's pixels (COLMAP and hloc cap SIFT's image at 1600–3200 px likewise). Measured
    (docs/solver.md, "Speed", third pass): the speed benchmark's SIFT stage on 912 × 684 renders
    124.6 → 31.0 ms; the virtual references keep a median 362 keypoints instead of 859 at an
    unchanged localization error; the 1536 × 1024 Strecha scenes stay within their targets.
    """
    scale = 2.0
    while max(width, height) * scale > max_side and scale > 1 / 64:
        scale /= 2
    return scale


def _sift_features(gray: np.ndarray, max_features: int, mask: np.ndarray | None) -> Features:
    """SIFT with its finest octave at :func:`sift_scale`: OpenCV's own doubling of an image
    shrunk by half that scale (area-averaged), keypoints mapped back to the full image."""
    h, w = gray.shape[:2]
    shrink = sift_scale(w, h) / 2
    small, small_mask = gray, mask
    if shrink < 1:
        dsize = (max(1, round(w * shrink)), max(1, round(h * shrink)))
        small = cv2.resize(gray, dsize, interpolation=cv2.INTER_AREA)
        if mask is not None:
            small_mask = cv2.resize(mask, dsize, interpolation=cv2.INTER_NEAREST)
    keypoints, descriptors = _detector("sift", max_features).detectAndCompute(small, small_mask)
    feats = _as_features(keypoints, descriptors, "sift", (w, h))
    if shrink >= 1 or not len(feats):
        return feats
    sx, sy = w / small.shape[1], h / small.shape[0]
    # Pixel centres: full (u + 0.5) = small (u + 0.5) · s, as cv2.resize maps them.
    keypoints_full = (feats.keypoints + 0.5) * np.array([sx, sy], np.float32) - 0.5
    octaves = feats.octave & 255
    octaves = np.where(octaves >= 128, octaves - 256, octaves) + round(math.log2(1 / shrink))
    return dataclasses.replace(
        feats,
        keypoints=keypoints_full.astype(np.float32),
        size=(feats.size * sx).astype(np.float32),
        octave=((feats.octave & ~255) | (octaves & 255)).astype(np.int32),
    )


def compact_sift(descriptors: np.ndarray) -> np.ndarray:
    """SIFT descriptors as uint8 when that loses nothing, else unchanged.

    OpenCV's float SIFT descriptors are whole numbers 0–255 (``calcSIFTDescriptor`` in its
    ``sift.simd.hpp`` rounds and clamps the float ones as it saturates the 8-bit ones), so uint8
    holds them exactly in a quarter of the memory and project-file
    space: 0.5 MB → 128 kB per 1000-keypoint image, 10 → 2.5 GB for 20,000 references. Matching
    and retrieval compute in float32 as before, so every distance is the same. Features cached
    as float32 by an earlier version come back compact; other float descriptors stay float.
    """
    if descriptors.dtype == np.uint8:
        return descriptors
    compact = descriptors.astype(np.uint8)
    return compact if np.array_equal(compact, descriptors) else descriptors


def _as_features(keypoints, descriptors, detector: str, size: tuple[int, int]) -> Features:
    if descriptors is None or not keypoints:
        return Features.empty(detector, size)
    if detector == "sift":
        descriptors = compact_sift(descriptors)
    return Features(
        keypoints=np.array([k.pt for k in keypoints], np.float32).reshape(-1, 2),
        size=np.array([k.size for k in keypoints], np.float32),
        angle=np.array([k.angle for k in keypoints], np.float32),
        response=np.array([k.response for k in keypoints], np.float32),
        octave=np.array([k.octave for k in keypoints], np.int32),
        descriptors=np.ascontiguousarray(descriptors),
        detector=detector,
        image_size=size,
    )


def _matcher(detector: str, method: str):
    binary = detector == "orb"
    if method == "bf":
        return cv2.BFMatcher(cv2.NORM_HAMMING if binary else cv2.NORM_L2)
    if method == "flann":
        index: dict[str, bool | int | float | str]
        if binary:
            # LSH index for binary descriptors (FLANN_INDEX_LSH = 6).
            index = {"algorithm": 6, "table_number": 6, "key_size": 12, "multi_probe_level": 1}
        else:
            index = {"algorithm": 1, "trees": 4}  # FLANN_INDEX_KDTREE
        return cv2.FlannBasedMatcher(index, {"checks": 50})
    raise UserInputError(f"unknown matcher {method!r}; choose one of {', '.join(MATCHERS)}")


def _nearest(feats: Features, train: np.ndarray, query: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Exhaustive ``k`` nearest ``train`` rows of each ``query`` row: ``(distances, indices)``."""
    if feats.detector == "orb":
        return cv2.batchDistance(query, train, cv2.CV_32S, normType=cv2.NORM_HAMMING, K=k)
    return cv2.batchDistance(_float(query), _float(train), cv2.CV_32F, normType=cv2.NORM_L2, K=k)


def _float(descriptors: np.ndarray) -> np.ndarray:
    """Float descriptors as the float32 OpenCV's L2 matchers take (compact SIFT is uint8)."""
    return np.asarray(descriptors, np.float32)


def _ratio_test_float(a: np.ndarray, b: np.ndarray, ratio: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The row search of :func:`_match_float`: ``(s, |a|², nearest b per row, ratio test passed)``
    with ``s[i, j] = |b_j|² − 2 a_i·b_j``."""
    # uint8 (compact SIFT) or float rows, cast to float32 while the padded copies are filled;
    # the squared norms are summed in float32 (exact: whole numbers below 2^24).
    na = np.einsum("ij,ij->i", a, a, dtype=np.float32, casting="same_kind")
    a1 = np.empty((len(a), a.shape[1] + 1), np.float32)
    a1[:, :-1] = a
    a1[:, -1] = 1.0
    b1 = np.empty((len(b), b.shape[1] + 1), np.float32)
    np.multiply(b, np.float32(-2.0), out=b1[:, :-1])
    b1[:, -1] = np.einsum("ij,ij->i", b, b, dtype=np.float32, casting="same_kind")
    s = a1 @ b1.T  # row i: |b_j|² − 2 a_i·b_j
    rows = np.arange(len(a))
    first = np.argmin(s, axis=1)
    d_first = s[rows, first].copy()
    s[rows, first] = np.inf
    d_second = s.min(axis=1)
    s[rows, first] = d_first
    good = np.maximum(d_first + na, 0.0) < ratio * ratio * np.maximum(d_second + na, 0.0)
    return s, na, first, good


def ratio_test_count(a: np.ndarray, b: np.ndarray, ratio: float = 0.8) -> int:
    """How many rows of the float descriptors ``a`` pass Lowe's ratio test against ``b`` (which
    needs at least two rows), from the one product of :func:`match_features`: the count OpenCV's
    brute-force ``knnMatch`` gives, several times faster (``tests/test_retrieval.py``)."""
    return int(np.count_nonzero(_ratio_test_float(a, b, ratio)[3]))


def _match_float(a: np.ndarray, b: np.ndarray, ratio: float, cross_check: bool) -> np.ndarray:
    """Ratio-test (and mutual) nearest neighbours of float descriptors from one matrix product.

    ``|a_i − b_j|² = |a_i|² + |b_j|² − 2 a_i·b_j``. The row search ranks ``|b_j|² − 2 a_i·b_j``
    (the row's ``|a_i|²`` does not change its ranking), which one product of ``[a, 1]`` with
    ``[−2b, |b|²]`` gives directly (no pass over the ``(N, M)`` array to scale and shift it); the
    column search (cross-check) ranks ``|a_i|² − 2 a_i·b_j`` (``|b_j|²`` is constant down a
    column), and only for the columns a row match points to. The ratio test is on squared
    distances, no full distance matrix, no square roots. OpenCV's SIFT descriptors are small
    integers (norm ≈ 512), so every sum here is exact in float32 and the matches are those of
    the distance matrix whatever the summation order (``tests/test_features.py`` compares with
    OpenCV's brute force). 1000 × 1000 SIFT: ~4.6 ms CPU with one BLAS thread, of which ~3.9 ms
    is the product itself (7.4 ms when the array was scaled, shifted and searched in full).
    """
    s, na, first, good = _ratio_test_float(a, b, ratio)
    rows = np.arange(len(s))
    result = np.c_[rows[good], first[good]].astype(np.int32)
    if cross_check and len(result):
        cols, where = np.unique(result[:, 1], return_inverse=True)
        sub = s[:, cols]
        sub += na[:, None]  # column j: |a_i|² − 2 a_i·b_j (+ the column's constant |b_j|²)
        back = np.argmin(sub, axis=0)
        return result[back[where] == result[:, 0]]  # mutual: one row per column already
    _, unique = np.unique(result[:, 1], return_index=True)
    return result[np.sort(unique)]


def match_features(
    a: Features,
    b: Features,
    method: str = "bf",
    ratio: float = 0.8,
    cross_check: bool = True,
) -> np.ndarray:
    """Match descriptors of ``a`` against ``b``.

    Hamming distance for ORB, L2 for SIFT; Lowe's ratio test (best / second best < ``ratio``);
    with ``cross_check`` a pair is kept only if it is also the best match from ``b`` to ``a``
    (mutual nearest neighbours), which removes most many-to-one matches.

    Returns
    -------
    numpy.ndarray
        ``(M, 2)`` int32 index pairs ``(index in a, index in b)``, possibly empty.
    """
    if a.detector != b.detector:
        raise UserInputError(f"cannot match {a.detector} features against {b.detector} features")
    if not 0.0 < ratio <= 1.0:
        raise UserInputError(f"ratio must be in (0, 1], got {ratio}")
    empty = np.zeros((0, 2), np.int32)
    if len(a) < 2 or len(b) < 2:
        return empty
    if method == "bf" and a.detector != "orb":
        return _match_float(a.descriptors, b.descriptors, ratio, cross_check)
    if method == "bf":
        # Exhaustive search straight into arrays (cv2.batchDistance: the same distances as
        # BFMatcher, without building a Python DMatch object per candidate).
        dist, nn = _nearest(a, b.descriptors, a.descriptors, 2)
        good = dist[:, 0] < ratio * dist[:, 1]
        result = np.c_[np.flatnonzero(good), nn[good, 0]].astype(np.int32)
    else:
        matcher = _matcher(a.detector, method)
        pairs = []
        if a.detector == "orb":
            da, db = a.descriptors, b.descriptors
        else:  # FLANN's k-d tree takes float32
            da, db = _float(a.descriptors), _float(b.descriptors)
        for candidates in matcher.knnMatch(da, db, k=2):
            # A lone candidate (tiny train set) has no second best to test against: keep it.
            if len(candidates) == 1 or (
                len(candidates) == 2 and candidates[0].distance < ratio * candidates[1].distance
            ):
                pairs.append((candidates[0].queryIdx, candidates[0].trainIdx))
        result = np.array(pairs, np.int32).reshape(-1, 2)
    if not len(result):
        return empty
    if cross_check:
        # Only the b keypoints that were matched need their best match back in a (a third of
        # the full reverse pass, typically); exhaustive, also after FLANN.
        sub = np.unique(result[:, 1])
        _, back = _nearest(a, a.descriptors, b.descriptors[sub], 1)
        best_back = np.full(len(b), -1, np.int64)
        best_back[sub] = back[:, 0]
        result = result[best_back[result[:, 1]] == result[:, 0]]
    # One a-keypoint per b-keypoint even without cross-check (FLANN/LSH can repeat).
    _, first = np.unique(result[:, 1], return_index=True)
    return result[np.sort(first)]
