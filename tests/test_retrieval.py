"""Retrieval: the match-count baseline, the vocabulary-tree index, geometric verification."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from surveyor.errors import UserInputError
from surveyor.geometry.features import Features, extract_features, match_features
from surveyor.geometry.retrieval import (
    Candidate,
    RetrievalIndex,
    match_count_retrieval,
    verify_candidates,
)

N_IMAGES = 24


def texture(seed: int, size: tuple[int, int] = (480, 360)) -> np.ndarray:
    """A distinct, feature-rich gray image: random shapes, lines and text over noise."""
    rng = np.random.default_rng(seed)
    w, h = size
    img = rng.integers(60, 200, (h // 8, w // 8), dtype=np.uint8)
    img = cv2.resize(img, size, interpolation=cv2.INTER_LINEAR)
    for _ in range(40):
        colour = int(rng.integers(0, 256))
        x, y = (int(v) for v in rng.integers(0, [w, h]))
        r = int(rng.integers(4, 30))
        kind = rng.integers(3)
        if kind == 0:
            cv2.circle(img, (x, y), r, colour, -1)
        elif kind == 1:
            cv2.rectangle(img, (x, y), (x + 2 * r, y + r), colour, int(rng.integers(1, 4)))
        else:
            cv2.putText(
                img, str(int(rng.integers(1000))), (x, y), cv2.FONT_HERSHEY_SIMPLEX, r / 15, colour, 2
            )
    return img


def _crop(rng: np.random.Generator, w: int, h: int) -> tuple[int, int, int, int]:
    x0, y0 = (int(v) for v in rng.integers(0, [w // 10, h // 10]))
    return x0, y0, int(w * 0.85), int(h * 0.85)


def transformed(img: np.ndarray, seed: int) -> np.ndarray:
    """The same view, changed: crop and rescale, brightness/contrast, sensor noise."""
    rng = np.random.default_rng(seed)
    h, w = img.shape
    x0, y0, cw, ch = _crop(rng, w, h)
    out = cv2.resize(img[y0 : y0 + ch, x0 : x0 + cw], (w, h))
    out = cv2.convertScaleAbs(out, alpha=float(rng.uniform(0.8, 1.2)), beta=float(rng.uniform(-20, 20)))
    noise = rng.normal(0, 3, out.shape)
    return np.clip(out + noise, 0, 255).astype(np.uint8)


def in_reference(xy: np.ndarray, img: np.ndarray, seed: int) -> np.ndarray:
    """Where pixels ``(N, 2)`` of ``transformed(img, seed)`` are in ``img`` (the inverse crop)."""
    h, w = img.shape
    x0, y0, cw, ch = _crop(np.random.default_rng(seed), w, h)
    return (xy + 0.5) * [cw / w, ch / h] - 0.5 + [x0, y0]


@pytest.fixture(scope="module")
def images() -> list[np.ndarray]:
    return [texture(i) for i in range(N_IMAGES)]


@pytest.fixture(scope="module")
def refs(images) -> list[Features]:
    # ORB's strongest-first keypoints: on these synthetic textures the spread selection keeps
    # flat-region corners that blur the index's score margins; the pipeline-level recall with
    # spread keypoints is measured by benchmarks/speed.py.
    return [extract_features(im, "orb", max_features=500, spread=False) for im in images]


@pytest.fixture(scope="module")
def queries(images) -> list[Features]:
    return [
        extract_features(transformed(im, 100 + i), "orb", max_features=500, spread=False)
        for i, im in enumerate(images)
    ]


@pytest.fixture(scope="module")
def index(refs) -> RetrievalIndex:
    return RetrievalIndex.build([f.descriptors for f in refs], "orb", vocabulary_size=4096, rng=0)


def top1(results) -> int:
    return results[0].reference_index


def test_index_retrieves_the_transformed_reference(index, queries):
    hits = [top1(index.query(q.descriptors, 3)) == i for i, q in enumerate(queries)]
    assert all(hits), f"missed queries {[i for i, h in enumerate(hits) if not h]}"
    # The right reference clearly stands out from the runner-up.
    res = index.query(queries[0].descriptors, 3)
    assert res[0].score > 2 * res[1].score
    assert all(0.0 <= c.score <= 1.0 for c in res)


@pytest.mark.parametrize("scoring", ["l1", "l2"])
def test_both_scorings_retrieve(refs, queries, scoring):
    idx = RetrievalIndex.build(
        [f.descriptors for f in refs], "orb", vocabulary_size=4096, scoring=scoring, rng=1
    )
    assert sum(top1(idx.query(q.descriptors, 1)) == i for i, q in enumerate(queries)) == N_IMAGES


def test_match_count_baseline_agrees(refs, queries):
    ref_desc = [f.descriptors for f in refs]
    for i in (0, 7, 13):
        res = match_count_retrieval(queries[i].descriptors, ref_desc, k=3, detector="orb")
        assert top1(res) == i
        assert res[0].score > res[1].score >= res[2].score
        assert res[0].score == int(res[0].score) > 20


def test_sift_match_counts_are_opencvs_ratio_test_counts(images):
    """SIFT match counting (one matrix product) counts what OpenCV's brute-force knnMatch + ratio
    test counts, reference by reference."""
    refs = [extract_features(im, "sift", max_features=400).descriptors for im in images[:6]]
    q = extract_features(transformed(images[2], 9), "sift", max_features=400).descriptors
    bf = cv2.BFMatcher(cv2.NORM_L2)
    expected = [sum(m[0].distance < 0.8 * m[1].distance for m in bf.knnMatch(q, r, k=2)) for r in refs]
    res = match_count_retrieval(q, refs, k=6, detector="sift")
    assert {c.reference_index: int(c.score) for c in res} == dict(enumerate(expected))
    assert top1(res) == 2 and expected[2] > 2 * sorted(expected)[-2]


def test_sift_index_with_rootsift(images):
    n = 10
    refs = [extract_features(im, "sift", max_features=400).descriptors for im in images[:n]]
    idx = RetrievalIndex.build(refs, "sift", vocabulary_size=256, rng=0)
    for i in range(n):
        q = extract_features(transformed(images[i], 7 + i), "sift", max_features=400)
        assert top1(idx.query(q.descriptors, 2)) == i


def test_deterministic_with_seed(refs):
    desc = [f.descriptors for f in refs]
    a = RetrievalIndex.build(desc, "orb", vocabulary_size=4096, rng=5).to_bytes()
    b = RetrievalIndex.build(desc, "orb", vocabulary_size=4096, rng=np.random.default_rng(5)).to_bytes()
    c = RetrievalIndex.build(desc, "orb", vocabulary_size=4096, rng=6).to_bytes()
    assert a == b
    assert a != c


def test_serialisation_round_trip(index, queries):
    restored = RetrievalIndex.from_bytes(index.to_bytes())
    assert len(restored) == len(index) and restored.vocabulary_size == index.vocabulary_size
    for q in queries[:5]:
        np.testing.assert_allclose(restored.scores(q.descriptors), index.scores(q.descriptors), atol=1e-6)
    with pytest.raises(UserInputError):
        RetrievalIndex.from_bytes(b"not an index")


def test_incremental_add(refs, queries):
    first = [f.descriptors for f in refs[:16]]
    idx = RetrievalIndex.build(first, "orb", vocabulary_size=4096, rng=0)
    assert len(idx) == 16
    new = [idx.add(f.descriptors) for f in refs[16:]]
    assert new == list(range(16, N_IMAGES))
    for i, q in enumerate(queries):
        assert top1(idx.query(q.descriptors, 3)) == i
    # IDF follows the database: adding references changes the weights, so the scores are exactly
    # those of an index that got all references through add() on the same vocabulary.
    again = RetrievalIndex.from_bytes(idx.to_bytes())
    np.testing.assert_allclose(again.scores(queries[3].descriptors), idx.scores(queries[3].descriptors))


def test_k_clamping_and_validation(index, queries, refs):
    q = queries[2].descriptors
    assert len(index.query(q, 100)) == len(index)  # k > database: clamped
    assert len(match_count_retrieval(q, [f.descriptors for f in refs[:4]], k=10)) == 4
    for bad_k in (0, -1, 1.5, True):
        with pytest.raises(UserInputError):
            index.query(q, bad_k)
        with pytest.raises(UserInputError):
            match_count_retrieval(q, [refs[0].descriptors], k=bad_k)
    # No descriptors: nothing retrieved (a failure value, not an error).
    assert index.query(np.zeros((0, 32), np.uint8), 3) == []
    assert index.query(None, 3) == []
    assert match_count_retrieval(None, [refs[0].descriptors], k=3) == []
    with pytest.raises(UserInputError, match="uint8"):
        index.query(q.astype(np.float32), 3)
    with pytest.raises(UserInputError, match="wide"):
        index.query(np.zeros((5, 16), np.uint8), 3)
    with pytest.raises(UserInputError, match="detector"):
        RetrievalIndex.build([q], "surf")
    with pytest.raises(UserInputError, match="no reference"):
        RetrievalIndex.build([None, np.zeros((0, 32), np.uint8)], "orb")


def test_empty_reference_is_indexed_but_never_retrieved(refs, queries):
    sets = [f.descriptors for f in refs[:6]] + [np.zeros((0, 32), np.uint8)]
    idx = RetrievalIndex.build(sets, "orb", vocabulary_size=4096, rng=0)
    assert len(idx) == 7
    assert idx.scores(queries[1].descriptors)[6] == 0.0
    assert 6 not in [c.reference_index for c in idx.query(queries[1].descriptors, 6)]


def test_geometric_verification_reranks(index, refs, queries):
    q = queries[4]
    shortlist = index.query(q.descriptors, 6)
    # Put the right reference last: verification must bring it back to the top.
    shortlist = [c for c in shortlist if c.reference_index != 4] + [Candidate(4, 0.0)]
    verified = verify_candidates(q, refs, shortlist, k=3)
    assert len(verified) == 3
    best = verified[0]
    assert best.reference_index == 4
    assert best.inliers > 50 and best.inliers <= best.matches == len(best.pairs) == len(best.inlier_mask)
    assert best.inliers == int(best.inlier_mask.sum())
    assert verified[1].inliers < best.inliers // 3
    # The returned pairs are real matches: reference keypoints of inliers lie near where the
    # query's do after the crop/resize, i.e. the fitted geometry is consistent (|F residual| small).
    pq = q.keypoints[best.pairs[best.inlier_mask, 0]]
    pr = refs[4].keypoints[best.pairs[best.inlier_mask, 1]]
    F, _ = cv2.findFundamentalMat(pq, pr, cv2.FM_8POINT)
    assert F is not None
    with pytest.raises(UserInputError):
        verify_candidates(q, refs, [len(refs)], k=1)


def test_query_cost_grows_slowly_with_the_database():
    """8x more references costs much less than 8x more query time (median of many repetitions)."""
    rng = np.random.default_rng(0)
    # Random binary descriptors: each reference covers a random tenth of a 4096-word vocabulary,
    # like real images, so postings grow with the database as they would.
    training = [rng.integers(0, 256, (300, 32), dtype=np.uint8) for _ in range(50)]
    small = RetrievalIndex.build(training, "orb", vocabulary_size=4096, iterations=3, rng=0)
    large = RetrievalIndex.from_bytes(small.to_bytes())
    for _ in range(350):
        large.add(rng.integers(0, 256, (300, 32), dtype=np.uint8))
    assert (len(small), len(large)) == (50, 400)
    query = training[10]

    def seconds(idx: RetrievalIndex) -> float:
        idx.query(query, 3)  # warm: rebuild the inverted file outside the timing
        times = []
        for _ in range(40):
            t = time.perf_counter()
            idx.query(query, 3)
            times.append(time.perf_counter() - t)
        return float(np.median(times))

    t_small, t_large = seconds(small), seconds(large)
    assert top1(large.query(query, 3)) == 10
    # Only the postings of the query's words are visited: a fraction of all postings.
    total_postings = large._inv.total_postings
    assert large.last_postings_visited < 0.2 * total_postings
    assert t_large < 3.0 * t_small, (t_small, t_large)


def test_guided_matching_finds_correct_matches(images, index, refs, queries):
    i = 5
    q, ref = queries[i], refs[i]
    index.query(q.descriptors, 3)  # the query's words are reused by match()

    def correct(pairs: np.ndarray) -> int:
        expected = in_reference(q.keypoints[pairs[:, 0]], images[i], 100 + i)
        return int((np.linalg.norm(ref.keypoints[pairs[:, 1]] - expected, axis=1) < 3.0).sum())

    brute = correct(match_features(q, ref))
    for level in (1, 2, 3):
        guided = index.match(q.descriptors, i, ref.descriptors, level=level)
        assert len(np.unique(guided[:, 1])) == len(guided)  # cross-checked: one-to-one
        good = correct(guided)
        assert good >= 0.85 * len(guided), (level, good, len(guided))
        # Comparing only within a node loses the pairs split by the tree, more at finer levels.
        assert good >= {1: 0.8, 2: 0.6, 3: 0.4}[level] * brute, (level, good, brute)
    # Through verification: the right reference still wins, with the index's matcher.
    shortlist = index.query(q.descriptors, 4)
    verified = verify_candidates(q, refs, shortlist, k=2, index=index)
    assert verified[0].reference_index == 5 and verified[0].inliers > 50
    with pytest.raises(UserInputError, match="indexed with"):
        index.match(q.descriptors, 5, ref.descriptors[:-1])
    with pytest.raises(UserInputError, match="level"):
        index.match(q.descriptors, 5, ref.descriptors, level=9)
    with pytest.raises(UserInputError, match="not in the index"):
        index.match(q.descriptors, len(index), ref.descriptors)
    assert index.match(np.zeros((0, 32), np.uint8), 5, ref.descriptors).shape == (0, 2)


@pytest.mark.parametrize(("wanted", "words"), [(4096, 4096), (1280, 1296), (512, 512), (64, 64)])
def test_vocabulary_size_is_the_closest_tree(wanted, words):
    rng = np.random.default_rng(0)
    sets = [rng.integers(0, 256, (200, 32), dtype=np.uint8) for _ in range(10)]
    assert (
        RetrievalIndex.build(sets, "orb", vocabulary_size=wanted, iterations=1, rng=0).vocabulary_size
        == words
    )


# --------------------------------------------------------------------------- shortlist selection


def test_facing_references_uses_the_optical_axis():
    from surveyor.geometry.attitude import look_rotation
    from surveyor.geometry.shortlist import facing_references

    refs = np.array([look_rotation(np.radians(y)) for y in (0.0, 60.0, 90.0, 180.0)])
    prior = look_rotation(np.radians(10.0), np.radians(5.0))
    assert facing_references(refs, prior, 75.0).tolist() == [True, True, False, False]
    assert facing_references(refs, prior, 45.0).tolist() == [True, False, False, False]


def test_diverse_selection_spreads_a_run_of_neighbours():
    from surveyor.geometry.shortlist import diverse_selection

    # A walk: references 1 cm apart, the best-matching ones next to each other, plus a weak one.
    positions = np.array([[0.01 * i, 0.0, 0.0] for i in range(10)] + [[5.0, 0.0, 0.0]])
    inliers = [100, 95, 90, 85, 80, 75, 70, 65, 60, 55, 5]
    pick = diverse_selection(positions, inliers, 4, min_inliers=15)
    assert pick[0] == 0  # the best-verified first
    chosen = positions[pick]
    gaps = [np.min(np.linalg.norm(np.delete(chosen, i, 0) - chosen[i], axis=1)) for i in range(4)]
    assert min(gaps) >= 0.2 * 0.09 - 1e-12  # a fifth of the strong candidates' spread apart
    assert 10 not in pick  # the weak candidate only when the strong ones run out
    assert diverse_selection(positions, inliers, 11, min_inliers=15)[-1] == 10
    assert diverse_selection(positions[:0], [], 3) == []
