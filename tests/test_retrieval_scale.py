"""Retrieval at scale: the compact inverted file, incremental growth, filters, and the index kept
up to date in the survey file without retraining."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_retrieval import texture, transformed

from db import create_survey, open_survey
from db.index_cache import cached_index, index_key, needs_training
from surveyor.errors import UserInputError
from surveyor.geometry.attitude import look_rotation
from surveyor.geometry.camera import paper_camera
from surveyor.geometry.features import extract_features
from surveyor.geometry.inverted_file import InvertedFile, top_k
from surveyor.geometry.pipeline import LocalizerParams, ReferenceView
from surveyor.geometry.retrieval import RetrievalIndex
from surveyor.geometry.vocabulary import bag, scaled_vocabulary_size, training_descriptors


def random_bags(rng: np.random.Generator, n: int, words: int = 5000) -> list[tuple[np.ndarray, np.ndarray]]:
    return [bag(rng.integers(0, words, int(rng.integers(50, 300)))) for _ in range(n)]


@pytest.mark.parametrize("scoring", ["l1", "l2"])
def test_grown_inverted_file_scores_like_one_built_at_once(scoring):
    rng = np.random.default_rng(1)
    docs = random_bags(rng, 700)
    grown = InvertedFile(5000, scoring)
    for w, c in docs[:600]:
        grown.append(w, c)
    q = bag(rng.integers(0, 5000, 400))
    before = grown.scores(*q)  # 600 documents: the delta was merged into the main segment
    assert grown._main_docs == 600
    for w, c in docs[600:]:
        grown.append(w, c)
    after = grown.scores(*q)
    assert grown._main_docs == 600 and len(grown._delta_bags) == 100  # a delta, no merge
    whole = InvertedFile(5000, scoring)
    for w, c in docs:
        whole.append(w, c)
    np.testing.assert_allclose(after, whole.scores(*q), rtol=1e-6, atol=1e-9)
    assert not np.allclose(before, after[:600])  # IDF and norms followed the new documents
    # Stored and read back: the same postings, the same scores.
    again = InvertedFile.from_postings(5000, scoring, grown.n_docs, *grown.postings())
    np.testing.assert_allclose(again.scores(*q), after, rtol=1e-6, atol=1e-9)
    # Brute force: the L1 score is the histogram intersection of the normalised TF-IDF vectors.
    if scoring == "l1":
        idf = np.log(700 / np.maximum(np.bincount(np.concatenate([w for w, _ in docs]), minlength=5000), 1))
        def vec(w, c):
            v = np.zeros(5000)
            v[w] = c * idf[w]
            return v / v.sum()
        qv = vec(*q)
        expected = [np.minimum(qv, vec(w, c)).sum() for w, c in docs[:50]]
        np.testing.assert_allclose(after[:50], expected, rtol=1e-5)


def test_filter_mask_and_partial_top_k():
    rng = np.random.default_rng(2)
    docs = random_bags(rng, 300)
    inv = InvertedFile(5000)
    for w, c in docs:
        inv.append(w, c)
    q = docs[17]
    full = inv.scores(*q)
    assert top_k(full, 3)[0] == 17
    allowed = np.ones(300, bool)
    allowed[17] = False
    masked = inv.scores(*q, allowed)
    assert masked[17] == 0 and np.allclose(masked[allowed], full[allowed])
    assert 17 not in top_k(masked, 5)
    # Ties go to the lower index, as a stable sort would order them.
    s = np.array([0.0, 0.5, 0.9, 0.5, 0.5, 0.9, 0.1] * 20)
    assert top_k(s, 4).tolist() == np.argsort(-s, kind="stable")[:4].tolist()
    assert top_k(np.zeros(5), 3).tolist() == []  # nothing shares a word: nothing retrieved


def test_index_allowed_argument_and_nbytes():
    rng = np.random.default_rng(3)
    sets = [rng.integers(0, 256, (200, 32), dtype=np.uint8) for _ in range(30)]
    index = RetrievalIndex.build(sets, "orb", vocabulary_size=512, iterations=2, rng=0)
    allowed = np.arange(30) % 2 == 0
    assert index.query(sets[4], 1, allowed=allowed)[0].reference_index == 4
    assert index.query(sets[5], 3, allowed=allowed)[0].reference_index != 5
    with pytest.raises(UserInputError, match="allowed"):
        index.scores(sets[0], allowed=np.ones(3, bool))
    assert index.nbytes > 30 * 200 * 4  # at least the per-descriptor words


def test_vocabulary_grows_with_the_database():
    assert scaled_vocabulary_size(40) == 1280 and scaled_vocabulary_size(500) == 4096
    assert scaled_vocabulary_size(20_000) == 160_000
    assert training_descriptors(4096) == 50_000 and training_descriptors(160_000) == 640_000


# --------------------------------------------------------------------------- the project file

N = 24


@pytest.fixture(scope="module")
def views() -> list[ReferenceView]:
    cam = paper_camera()
    return [ReferenceView(100 + i, f"r{i}", cam, look_rotation(0.1 * i), np.array([i, 0.0, 1.5]),
                          {"orb": extract_features(texture(i), "orb", 500, spread=False)})
            for i in range(N)]


@pytest.fixture(scope="module")
def queries() -> list[np.ndarray]:
    return [extract_features(transformed(texture(i), 100 + i), "orb", 500, spread=False).descriptors
            for i in range(N)]


PARAMS = LocalizerParams(retrieval_features="orb", features="orb", index_min_references=4)


def test_index_in_the_file_is_updated_not_retrained(tmp_path, views, queries, monkeypatch):
    path = tmp_path / "s.survey"
    with create_survey(path) as survey:
        survey.put_cache("retrieval-index:0123abcd", b"an index of the former key scheme")
        index, how = cached_index(survey, views[:20], PARAMS)
        assert how == "trained" and len(index) == 20 and index.trained_references == 20
        assert survey.cache_keys("retrieval-index") == [index_key(PARAMS), index_key(PARAMS) + ":refs"]
    trained = RetrievalIndex.build

    def no_training(*args, **kwargs):
        raise AssertionError("trained again")

    monkeypatch.setattr(RetrievalIndex, "build", no_training)
    with open_survey(path) as survey:
        again, how = cached_index(survey, views[:20], PARAMS)
        assert how == "stored" and len(again) == 20
        # Four captures added: the stored vocabulary indexes them, the old postings stay.
        grown, how = cached_index(survey, views, PARAMS)
        assert how == "updated" and len(grown) == N and grown.trained_references == 20
        for i in (2, 21, 23):
            assert grown.query(queries[i], 1)[0].reference_index == i
        # Exactly the scores of an index over all 24 on that vocabulary.
        whole = again.subset([v.features["orb"].descriptors for v in views])
        np.testing.assert_allclose(grown.scores(queries[22]), whole.scores(queries[22]), atol=1e-12)
        assert cached_index(survey, views, PARAMS)[1] == "stored"  # written back
        # One removed and two swapped: reordered on the same vocabulary, positions follow the views.
        changed = [v for v in views if v.id != 105]
        changed[0], changed[1] = changed[1], changed[0]
        moved, how = cached_index(survey, changed, PARAMS)
        assert how == "updated" and len(moved) == N - 1
        for pos in (0, 1, 9, 20):
            i = changed[pos].id - 100
            assert moved.query(queries[i], 1)[0].reference_index == pos
    # Outgrown (more than twice the references it was trained on): trained again.
    monkeypatch.setattr(RetrievalIndex, "build", trained)
    with create_survey(tmp_path / "t.survey") as survey:
        assert cached_index(survey, views[:8], PARAMS)[1] == "trained"
        assert cached_index(survey, views[:16], PARAMS)[1] == "updated"
        assert cached_index(survey, views, PARAMS)[1] == "trained"  # 24 > 2 × 8
    assert needs_training(100, 100, 201) and not needs_training(100, 100, 200)
    assert needs_training(100, 40, 100) and not needs_training(100, 50, 100)


def test_read_only_file_is_used_without_writing(tmp_path, views):
    path = tmp_path / "s.survey"
    with create_survey(path) as survey:
        cached_index(survey, views[:12], PARAMS)
    with open_survey(path, readonly=True) as survey:
        index, how = cached_index(survey, views[:14], PARAMS)
        assert how == "updated" and len(index) == 14
        assert cached_index(survey, views[:14], PARAMS)[1] == "updated"  # nothing was stored


def test_stop_words_skip_the_longest_postings():
    rng = np.random.default_rng(4)
    # Zipf-like words: a few very frequent ones, as real vocabularies have.
    docs = [bag(np.minimum(rng.zipf(1.3, 400), 4999)) for _ in range(200)]
    inv = InvertedFile(5000)
    for w, c in docs:
        inv.append(w, c)
    full = inv.scores(*docs[7])
    visited = inv.last_postings_visited
    inv.stop_df = 2.0
    stopped = inv.scores(*docs[7])
    assert inv.last_postings_visited < 0.5 * visited
    assert top_k(stopped, 1)[0] == top_k(full, 1)[0] == 7


# --------------------------------------------------------------------------- groups (sensor filters)


def test_grouped_postings_score_exactly_and_read_only_allowed_groups():
    rng = np.random.default_rng(5)
    docs = random_bags(rng, 400, words=3000)
    groups = rng.integers(0, 12, 400)
    plain, grouped = InvertedFile(3000), InvertedFile(3000)
    for w, c in docs:
        plain.append(w, c)
        grouped.append(w, c)
    grouped.set_groups(groups)
    assert grouped.n_groups == 12
    q = bag(rng.integers(0, 3000, 500))
    np.testing.assert_allclose(grouped.scores(*q), plain.scores(*q), atol=1e-12)
    for allowed in (np.isin(groups, [3, 4, 5]), np.isin(groups, [0, 11]) & (np.arange(400) % 3 > 0),
                    rng.random(400) < 0.5, np.zeros(400, bool)):
        expected = plain.scores(*q, allowed)
        np.testing.assert_allclose(grouped.scores(*q, allowed), expected, atol=1e-12)
        assert (expected[~allowed] == 0).all()
    grouped.scores(*q, np.isin(groups, [3, 4, 5]))
    assert grouped.last_postings_visited < 0.35 * plain.last_postings_visited
    # Appended documents (group 0 until grouped again) score and filter like the rest, also
    # once the delta is merged; stored and read back (no groups) the scores are the same.
    more = random_bags(rng, 300, words=3000)
    for w, c in more:
        plain.append(w, c)
        grouped.append(w, c)
    allowed = np.concatenate([np.isin(groups, [2, 7]), rng.random(300) < 0.3])
    np.testing.assert_allclose(grouped.scores(*q, allowed), plain.scores(*q, allowed), atol=1e-12)
    assert grouped._main_docs == 700  # merged and regrouped
    np.testing.assert_allclose(grouped.scores(*q, allowed), plain.scores(*q, allowed), atol=1e-12)
    again = InvertedFile.from_postings(3000, "l1", 700, *grouped.postings())
    np.testing.assert_allclose(again.scores(*q, allowed), plain.scores(*q, allowed), atol=1e-12)
    with pytest.raises(ValueError, match="groups"):
        grouped.set_groups(np.zeros(5, int))


def test_reference_groups_by_heading_sector_and_height_band():
    from surveyor.geometry.partition import reference_groups

    yaws = np.radians([0, 44, 46, 90, 181, 359])
    R = np.array([look_rotation(float(y)) for y in yaws])
    axes = R[:, :, 2]
    sectors = np.floor((np.arctan2(axes[:, 1], axes[:, 0]) % (2 * np.pi)) / (np.pi / 4)).astype(int)
    C = np.array([[0, 0, 1.5], [0, 0, 1.6], [0, 0, 5.0], [0, 0, 8.5], [0, 0, 1.0], [0, 0, 1.5]])
    g = reference_groups(R, C)
    bands = np.array([0, 0, 1, 2, 0, 0])
    assert g.tolist() == (sectors * 3 + bands).tolist()
    assert len(set(sectors)) >= 4  # the rotations do span several sectors
    assert reference_groups(R, C + np.array([0, 0, 99])).tolist() == g.tolist()  # bands from the lowest


def test_grouped_index_reads_only_the_facing_references_postings(views):
    from surveyor.geometry.partition import group_references
    from surveyor.geometry.shortlist import facing_references

    index = RetrievalIndex.build([v.features["orb"].descriptors for v in views], "orb", 512, rng=0)
    R, C = np.array([v.R_wc for v in views]), np.array([v.C_w for v in views])
    q = extract_features(transformed(texture(3), 103), "orb", 500, spread=False).descriptors
    allowed = facing_references(R, look_rotation(0.0), 75.0)  # yaw <= 75°: sectors 0 and 1
    plain = index.scores(q, allowed)
    visited = index.last_postings_visited
    group_references(index, R, C)
    assert index._inv.n_groups == 3  # yaws 0 … 2.3 rad: three 45° sectors, one height band
    np.testing.assert_allclose(index.scores(q, allowed), plain, atol=1e-12)
    assert index.last_postings_visited < visited
    assert index.query(q, 1, allowed)[0].reference_index == 3


def test_the_localizer_groups_its_index_trained_or_given(views, queries):
    """The Localizer groups the postings of the index it trains and of one it is given (the survey
    file's cached index), so the heading and floor filters of ``surveyor localize`` read only the
    allowed groups; the ranking is that of the ungrouped index."""
    from surveyor.geometry.pipeline import Localizer
    from surveyor.geometry.shortlist import facing_references

    trained = Localizer(views, PARAMS)
    assert trained.index is not None and trained.index._inv.n_groups > 1
    given = RetrievalIndex.build([v.features["orb"].descriptors for v in views], "orb", 512, rng=0)
    plain = RetrievalIndex.from_bytes(given.to_bytes())
    assert given._inv.n_groups == 1
    localizer = Localizer(views, PARAMS, index=given)
    assert localizer.index is given and given._inv.n_groups == trained.index._inv.n_groups
    allowed = facing_references(np.array([v.R_wc for v in views]), look_rotation(0.0), 75.0)
    for q in queries[:4]:
        np.testing.assert_allclose(given.scores(q, allowed), plain.scores(q, allowed), atol=1e-12)
        assert given.last_postings_visited < plain.last_postings_visited


def test_diverse_selection_leaves_a_far_look_alike_for_last():
    from surveyor.geometry.shortlist import diverse_selection

    # Strong candidates 0.3 m around the query's place and a far one (another floor's look-alike)
    # that clears the absolute floor (16 >= 15) but has a twentieth of the best one's inliers.
    positions = np.array([[0.0, 0, 0], [0.3, 0, 0], [0, 0.3, 0], [0.3, 0.3, 0], [2.0, 0, 3.5]])
    inliers = [300, 280, 250, 200, 16]
    assert diverse_selection(positions, inliers, 4, min_inliers=15) == [0, 1, 2, 3]
    # Without the relative floor the far one is taken second, for being far.
    assert diverse_selection(positions, inliers, 4, min_inliers=15, strong_share=0.0)[1] == 4
    assert diverse_selection(positions, inliers, 5, min_inliers=15)[-1] == 4  # still used last


def test_compact_sift_keeps_the_fingerprints_and_scores_of_float32_sift():
    """Compact (uint8) SIFT, as extracted now, fingerprints as the float32 SIFT that earlier
    versions cached, so an upgraded survey file keeps its stored index; an index built on either
    scores a query in either form identically."""
    from db.index_cache import fingerprints

    cam = paper_camera()
    compact = [extract_features(texture(i), "sift", 300) for i in range(6)]
    assert all(f.descriptors.dtype == np.uint8 for f in compact)
    as_float = [dataclasses.replace(f, descriptors=f.descriptors.astype(np.float32)) for f in compact]

    def views_of(feats):
        return [ReferenceView(i, f"r{i}", cam, np.eye(3), np.zeros(3), {"sift": f})
                for i, f in enumerate(feats)]

    np.testing.assert_array_equal(fingerprints(views_of(compact), "sift"),
                                  fingerprints(views_of(as_float), "sift"))
    built = [RetrievalIndex.build([f.descriptors for f in feats], "sift", vocabulary_size=64, rng=0)
             for feats in (compact, as_float)]
    query = extract_features(transformed(texture(3), 7), "sift", 300).descriptors
    for index in built:
        for q in (query, query.astype(np.float32)):
            np.testing.assert_array_equal(index.scores(q), built[1].scores(query.astype(np.float32)))
