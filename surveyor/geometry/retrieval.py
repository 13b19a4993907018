"""Image retrieval: which reference images show the same place as a query.

Three pieces, composed by the localization pipeline:

* :func:`match_count_retrieval` — the paper's way (§3.2, §4.4): brute-force matching with Lowe's
  ratio test against every reference, ranked by the number of good matches. Its cost is linear in
  the database (about one full descriptor matching per reference); it is the baseline.
* :class:`RetrievalIndex` — a bag of visual words (Nistér & Stewénius' vocabulary tree) with
  TF-IDF weights and an inverted file. A query costs one descent of the tree per descriptor
  (``branching × depth`` distances, independent of the database) plus one visit of the postings of
  its words, so it grows slowly with the database. Binary descriptors (ORB) are clustered by
  k-majority in Hamming space, float descriptors (SIFT) by k-means on RootSIFT.
* :func:`verify_candidates` — geometric verification of a shortlist: ratio-test matches plus the
  inliers of a fundamental matrix (pixel coordinates, so no intrinsics are needed), re-ranked by
  inlier count. The matches are returned so that the pose stage can reuse them.
* :meth:`RetrievalIndex.match` — vocabulary-guided matching: only descriptors that fall in the
  same tree node are compared (an option of :func:`verify_candidates`).

``docs/retrieval.md`` has the design choices and the measurements.

Descriptors are ``(N, D)`` arrays: ``uint8`` bytes for ``"orb"`` (Hamming distance); for
``"sift"`` (L2 distance) ``uint8`` as extracted (:func:`~surveyor.geometry.features.compact_sift`) or
float, computed on in ``float32``. Keypoints are ``(N, 2)`` pixel coordinates.
"""

from __future__ import annotations

import io
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np

from surveyor.errors import UserInputError
from surveyor.geometry.features import Features, match_features, ratio_test_count
from surveyor.geometry.inverted_file import InvertedFile, top_k
from surveyor.geometry.vocabulary import Vocabulary, bag, root_sift, same_node_matches, train_vocabulary

__all__ = [
    "Candidate",
    "RetrievalIndex",
    "VerifiedCandidate",
    "match_count_retrieval",
    "verify_candidates",
]

#: Detector names and whether their descriptors are binary (Hamming) or float (L2).
_BINARY = {"orb": True, "sift": False}
_FORMAT_VERSION = 2


class Candidate(NamedTuple):
    """One retrieved reference: its index in the database and a similarity score (higher = better)."""

    reference_index: int
    score: float


@dataclass(frozen=True)
class VerifiedCandidate:
    """A shortlist entry after geometric verification.

    Attributes
    ----------
    reference_index:
        Index of the reference in the database.
    score:
        Retrieval score the candidate came with.
    matches:
        Number of ratio-test matches.
    inliers:
        Number of matches consistent with the fundamental matrix (0 when it could not be fitted).
    pairs:
        ``(matches, 2)`` int32: query descriptor index, reference descriptor index.
    inlier_mask:
        ``(matches,)`` bool: which of ``pairs`` are fundamental-matrix inliers.
    """

    reference_index: int
    score: float
    matches: int
    inliers: int
    pairs: np.ndarray
    inlier_mask: np.ndarray


# --------------------------------------------------------------------------- input checking


def _detector_is_binary(detector: str) -> bool:
    try:
        return _BINARY[detector.lower()]
    except (KeyError, AttributeError):
        raise UserInputError(
            f"unknown detector {detector!r}: expected one of {', '.join(sorted(_BINARY))}"
        ) from None


def _check_descriptors(descriptors: np.ndarray | None, binary: bool, what: str) -> np.ndarray:
    """``descriptors`` as a C-contiguous ``(N, D)`` array, uint8 (ORB, compact SIFT) as given, float
    as float32; ``None`` (OpenCV's for an image without keypoints) becomes an empty array."""
    dtype = np.uint8 if binary else np.float32
    if descriptors is None:
        return np.zeros((0, 0), dtype)
    d = np.asarray(descriptors)
    if d.size == 0:
        return np.zeros((0, d.shape[1] if d.ndim == 2 else 0), dtype)
    if d.ndim != 2:
        raise UserInputError(f"{what}: descriptors must be an (N, D) array, got shape {d.shape}")
    if binary and d.dtype != np.uint8:
        raise UserInputError(f"{what}: binary (ORB) descriptors must be uint8, got {d.dtype}")
    if not binary and not (np.issubdtype(d.dtype, np.floating) or d.dtype == np.uint8):
        raise UserInputError(f"{what}: SIFT descriptors must be uint8 or floating point, got {d.dtype}")
    if d.dtype == np.uint8:  # no float32 copy per indexed reference: root_sift and
        return np.ascontiguousarray(d)  # ratio_test_count cast it, to the same values
    return np.ascontiguousarray(d, dtype=dtype)


def _check_k(k: int) -> int:
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise UserInputError(f"k must be a positive integer, got {k!r}")
    return int(k)


def _top(scores: np.ndarray, k: int) -> list[Candidate]:
    """The ``k`` best entries of ``scores``, best first; ties go to the lower index."""
    k = min(k, len(scores))
    if k == 0:
        return []
    # Stable sort on -score keeps ties in index order, so results do not depend on argpartition.
    order = np.argsort(-scores, kind="stable")[:k]
    return [Candidate(int(i), float(scores[i])) for i in order]


# --------------------------------------------------------------------------- the paper's retrieval


def match_count_retrieval(
    query_descriptors: np.ndarray,
    reference_descriptor_sets: Sequence[np.ndarray],
    k: int,
    detector: str = "orb",
    ratio: float = 0.8,
) -> list[Candidate]:
    """The paper's retrieval: rank every reference by its number of ratio-test matches.

    Parameters
    ----------
    query_descriptors:
        ``(N, D)`` descriptors of the query image.
    reference_descriptor_sets:
        One ``(M_i, D)`` descriptor array per reference image.
    k:
        Number of references to return; clamped to the database size.
    detector:
        ``"orb"`` or ``"sift"``.
    ratio:
        Lowe's ratio.

    Returns
    -------
    Up to ``k`` :class:`Candidate`, best first, score = number of good matches; an empty list
    when the query has no descriptors or the database is empty.
    """
    k = _check_k(k)
    binary = _detector_is_binary(detector)
    q = _check_descriptors(query_descriptors, binary, "query")
    if len(q) == 0 or len(reference_descriptor_sets) == 0:
        return []
    # Only counts are needed here, not pairs, so this does not go through match_features (which
    # also cross-checks): the paper ranks by plain ratio-test matches.
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
    counts = np.zeros(len(reference_descriptor_sets))
    for i, ref in enumerate(reference_descriptor_sets):
        r = _check_descriptors(ref, binary, f"reference {i}")
        if len(r) < 2:
            continue
        if binary:
            knn = matcher.knnMatch(q, r, k=2)
            counts[i] = sum(1 for m in knn if len(m) == 2 and m[0].distance < ratio * m[1].distance)
        else:  # SIFT: one matrix product (a castle-P30 query: 999 → 331 ms CPU in all)
            counts[i] = ratio_test_count(q, r, ratio)
    return _top(counts, k)


# --------------------------------------------------------------------------- vocabulary tree


class RetrievalIndex:
    """Bag-of-visual-words index with TF-IDF weights and an inverted file.

    Build it with :meth:`build` (trains the vocabulary), extend it with :meth:`add`, ask it with
    :meth:`query`, store it with :meth:`to_bytes` / :meth:`from_bytes`. Scoring: ``"l1"``
    (default) is the histogram intersection of L1-normalised TF-IDF vectors (``1 - ||q - d||_1 / 2``,
    Nistér & Stewénius 2006), ``"l2"`` their cosine; only the postings of the query's words are
    visited (:class:`~surveyor.geometry.inverted_file.InvertedFile`).

    The IDF weights ``log(N / n_w)`` follow the database: after :meth:`add` they are recomputed (lazily,
    on the next query), so an index grown by :meth:`add` scores like one built on all images at once
    with the same vocabulary. :attr:`trained_references` says how many references the vocabulary
    was trained for (callers retrain when the database has outgrown it).

    Queries update small caches (IDF and norms after :meth:`add`, the last query's words): one
    index should not be queried from several threads at once.
    """

    def __init__(self, vocabulary: Vocabulary, detector: str, scoring: str = "l1") -> None:
        if scoring not in ("l1", "l2"):
            raise UserInputError(f"scoring must be 'l1' or 'l2', got {scoring!r}")
        self._voc = vocabulary
        self.detector = detector.lower()
        self.scoring = scoring
        self._inv = InvertedFile(vocabulary.size, scoring)
        # Per reference the word of every descriptor (guided matching): one int32 array each.
        self._words: list[np.ndarray] = []
        self._last_query: tuple[np.ndarray | None, np.ndarray] = (None, np.zeros(0, np.int64))
        #: References the vocabulary was trained on (0: unknown).
        self.trained_references = 0

    @classmethod
    def build(
        cls,
        descriptor_sets: Sequence[np.ndarray],
        detector: str = "orb",
        vocabulary_size: int = 4096,
        branching: int = 8,
        *,
        scoring: str = "l1",
        iterations: int = 8,
        max_training_descriptors: int = 100_000,
        rng: np.random.Generator | int | None = None,
        training_sets: Sequence[np.ndarray] | None = None,
    ) -> RetrievalIndex:
        """Train a vocabulary on reference descriptors and index those references.

        Parameters
        ----------
        descriptor_sets:
            One ``(M_i, D)`` array per reference image (an empty or ``None`` entry is allowed: that
            reference can never be retrieved). Reference ``i`` gets index ``i``.
        detector:
            ``"orb"`` or ``"sift"`` (SIFT descriptors are turned into RootSIFT).
        vocabulary_size:
            Wanted number of visual words (:func:`~.vocabulary.scaled_vocabulary_size` of the database):
            ``b ** depth``, the closest with ``b <= branching`` (4096 → 8⁴, 1280 → 6⁴ = 1296).
        branching:
            Largest number of children per node (``>= vocabulary_size``: a flat vocabulary).
        scoring:
            ``"l1"`` or ``"l2"``, see the class docstring.
        iterations:
            Lloyd iterations per tree level (stops early when assignments no longer change).
        max_training_descriptors:
            Training uses a random subset of at most this many (:func:`~.vocabulary.training_descriptors`).
        rng:
            Seed or ``numpy.random.Generator``; the same seed gives the same index.
        training_sets:
            Train on these descriptor sets (e.g. a sample of a large database) instead of
            ``descriptor_sets``, which may then be empty (fill the index with :meth:`add_words`).
        """
        binary = _detector_is_binary(detector)
        if vocabulary_size < 2 or branching < 2:
            raise UserInputError("vocabulary_size and branching must be at least 2")
        sets = [_check_descriptors(d, binary, f"reference {i}") for i, d in enumerate(descriptor_sets)]
        train = sets if training_sets is None else [_check_descriptors(d, binary, "training set")
                                                    for d in training_sets]
        if not any(len(d) for d in train):
            raise UserInputError("cannot build a retrieval index: no reference has any descriptors")
        widths = {d.shape[1] for d in train + sets if len(d)}
        if len(widths) != 1:
            raise UserInputError(f"reference descriptors have different widths: {sorted(widths)}")
        voc = train_vocabulary(train, binary, vocabulary_size, branching, iterations,
                               max_training_descriptors, np.random.default_rng(rng))
        index = cls(voc, detector, scoring)
        for start in range(0, len(sets), 256):  # one tree descent per 256 references
            chunk = sets[start:start + 256]
            words = index.words(np.concatenate(chunk)) if any(len(d) for d in chunk) else np.zeros(0)
            for w in np.split(words, np.cumsum([len(d) for d in chunk])[:-1]):
                index.add_words(w)
        index.trained_references = len(sets)
        return index

    def words(self, descriptors: np.ndarray | None) -> np.ndarray:
        """Visual word of each descriptor, ``(N,)`` int64 (bulk quantisation for :meth:`add_words`)."""
        return self._words_of(descriptors, "descriptors")

    def add_words(self, words: np.ndarray) -> int:
        """Append one reference given its descriptors' :meth:`words`; returns its index."""
        w = np.asarray(words)
        if w.ndim != 1 or (len(w) and not (w.min() >= 0 and w.max() < self._voc.size)):
            raise UserInputError(f"words must be a 1-D array of word numbers below {self._voc.size}")
        self._append(w.astype(np.int32))
        return len(self._words) - 1

    def add(self, descriptors: np.ndarray | None) -> int:
        """Append one reference image; returns its index. The vocabulary is not retrained."""
        self._append(self._words_of(descriptors, f"reference {len(self._words)}").astype(np.int32))
        return len(self._words) - 1

    def _append(self, words: np.ndarray) -> None:
        self._words.append(words)
        self._inv.append(*bag(words))

    def subset(self, entries: Sequence[int | np.ndarray | None]) -> RetrievalIndex:
        """A new index on the same vocabulary (no training) of ``entries`` in order: an int reuses
        that reference of this one, an array (or ``None``) is a new reference's descriptors."""
        index = RetrievalIndex(self._voc, self.detector, self.scoring)
        for e in entries:
            if e is None or isinstance(e, np.ndarray):
                index.add(e)
            else:
                index._append(self._words[int(e)])
        index.trained_references = self.trained_references
        return index

    def set_groups(self, groups: np.ndarray) -> None:
        """Group number (``0 <= g < 256``) of every reference (:mod:`.partition`): a query's
        ``allowed`` mask then reads only the postings of its groups; the scores are unchanged."""
        self._inv.set_groups(groups)

    def __len__(self) -> int:
        return len(self._words)

    @property
    def vocabulary_size(self) -> int:
        return self._voc.size

    @property
    def last_postings_visited(self) -> int:
        """Postings visited by the last :meth:`query` (a machine-independent measure of its cost)."""
        return self._inv.last_postings_visited

    @property
    def nbytes(self) -> int:
        """Bytes of the index's arrays: vocabulary, inverted file and per-descriptor words."""
        return (sum(c.nbytes for c in self._voc.levels) + self._inv.nbytes
                + sum(w.nbytes for w in self._words))

    # ---- querying

    def _words_of(self, descriptors: np.ndarray | None, what: str, remember: bool = False) -> np.ndarray:
        """Leaf word of each descriptor (validated); ``remember`` keeps them for the same array.

        ``verify_candidates(index=...)`` matches the query right after :meth:`query` scored it,
        so its words are computed once (the array is recognised by identity, not content).
        """
        if descriptors is not None and descriptors is self._last_query[0]:
            return self._last_query[1]
        binary = self._voc.binary
        d = _check_descriptors(descriptors, binary, what)
        if len(d) == 0:
            return np.zeros(0, np.int64)
        if d.shape[1] != self._voc.width:
            raise UserInputError(
                f"{what}: descriptors are {d.shape[1]} wide, the vocabulary was trained on {self._voc.width}"
            )
        if not binary:
            d = root_sift(d)
        words = self._voc.words(d)
        if remember:
            self._last_query = (descriptors, words)
        return words

    def scores(self, descriptors: np.ndarray | None, allowed: np.ndarray | None = None) -> np.ndarray:
        """Similarity of the query to every reference, ``(len(self),)`` float64 in ``[0, 1]``.

        ``allowed``: optional bool mask over the references (a floor or heading filter); the
        others score 0, and their postings are dropped before any weight is computed.
        """
        if allowed is not None:
            allowed = np.asarray(allowed, bool)
            if allowed.shape != (len(self),):
                raise UserInputError(f"allowed must be {len(self)} booleans, got shape {allowed.shape}")
        words, tf = bag(self._words_of(descriptors, "query", remember=True))
        return self._inv.scores(words, tf, allowed)

    def query(self, descriptors: np.ndarray | None, k: int,
              allowed: np.ndarray | None = None) -> list[Candidate]:
        """The ``k`` most similar references, best first (ties: the lower index).

        ``k`` larger than the database is clamped to its size; ``k < 1`` is a
        :class:`~surveyor.errors.UserInputError`. A query without descriptors, or one sharing no
        informative word with any (allowed) reference, returns an empty list (nothing was
        retrieved). ``allowed`` as in :meth:`scores`. The top ``k`` are found by a partial
        selection (linear in the database, not a sort).
        """
        k = _check_k(k)
        s = self.scores(descriptors, allowed)
        return [Candidate(int(i), float(s[i])) for i in top_k(s, k)]

    # ---- guided matching

    def match(
        self,
        query_descriptors: np.ndarray,
        reference_index: int,
        reference_descriptors: np.ndarray,
        *,
        ratio: float = 0.8,
        cross_check: bool = True,
        level: int | None = None,
        max_distance: float | None = None,
    ) -> np.ndarray:
        """Match a query to an indexed reference, comparing only descriptors in the same tree node.

        The vocabulary tree already sorted both sides' descriptors into its nodes; comparing only
        pairs in the same node at ``level`` (Gálvez-López & Tardós 2012, ORB-SLAM's relocaliser)
        costs about ``1 / branching ** level`` of brute force. Lowe's ratio test is taken among the
        candidates of the node, and ``cross_check`` keeps mutual nearest neighbours only, as in
        :func:`~surveyor.geometry.features.match_features`.

        Parameters
        ----------
        query_descriptors, reference_index, reference_descriptors:
            ``(N, D)`` query descriptors (their words are reused from the last :meth:`query`), which
            indexed reference, and the ``(M, D)`` descriptors it was indexed with.
        ratio:
            Lowe's ratio (best < ratio × second best within the node).
        cross_check:
            Keep only mutual best matches.
        level:
            Tree level of the node (1 = the root's children); default ``depth - 2`` (at least 1),
            e.g. 64 nodes for the default 8⁴-word vocabulary.
        max_distance:
            A match whose node has no second candidate is kept when its distance is at most this
            (default: 64 bits for binary descriptors, i.e. a quarter of ORB's 256; never for float).

        Returns
        -------
        ``(K, 2)`` int32 (query index, reference index) pairs.
        """
        if not 0 <= reference_index < len(self._words):
            raise UserInputError(f"reference {reference_index} is not in the index (0..{len(self) - 1})")
        binary = self._voc.binary
        q = _check_descriptors(query_descriptors, binary, "query")
        r = _check_descriptors(reference_descriptors, binary, f"reference {reference_index}")
        r_words = self._words[reference_index]
        if len(r) != len(r_words):
            raise UserInputError(
                f"reference {reference_index} was indexed with {len(r_words)} descriptors, got {len(r)}"
            )
        if len(q) == 0 or len(r) == 0:
            return np.zeros((0, 2), np.int32)
        depth = len(self._voc.levels)
        level = max(1, depth - 2) if level is None else int(level)
        if not 1 <= level <= depth:
            raise UserInputError(f"level must be in 1..{depth}, got {level}")
        shift = self._voc.branching ** (depth - level)
        q_node = self._words_of(query_descriptors, "query") // shift
        r_node = r_words // shift
        if max_distance is None:
            max_distance = 64.0 if binary else -1.0
        return same_node_matches(q, r, q_node, r_node, self._voc, level, ratio=ratio,
                                 cross_check=cross_check, max_distance=max_distance)

    # ---- serialisation

    def to_bytes(self) -> bytes:
        """Vocabulary, postings and descriptor words (``numpy.savez``, uncompressed, no pickle)."""
        ptr, doc, tf = self._inv.postings()
        arrays = {
            "meta": np.array(
                [_FORMAT_VERSION, self._voc.branching, len(self._voc.levels), int(self._voc.binary),
                 len(self), self.trained_references], np.int64
            ),
            "detector": np.array(self.detector),
            "scoring": np.array(self.scoring),
            "doc_lengths": np.array([len(w) for w in self._words], np.int64),
            "words": np.concatenate(self._words) if self._words else np.zeros(0, np.int32),
            "ptr": ptr,
            "doc": doc,
            "tf": tf,
        }
        arrays.update({f"level{i}": c for i, c in enumerate(self._voc.levels)})
        buf = io.BytesIO()
        np.savez(buf, **arrays)  # type: ignore[arg-type]
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> RetrievalIndex:
        """Inverse of :meth:`to_bytes` ; a corrupt or foreign blob: UserInputError."""
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as z:
                meta = [int(v) for v in z["meta"]]
                version, branching, depth, binary = meta[:4]
                if version != _FORMAT_VERSION:
                    raise UserInputError(f"retrieval index format {version} is not supported")
                levels = [z[f"level{i}"] for i in range(depth)]
                index = cls(
                    Vocabulary(levels, branching, bool(binary)), str(z["detector"]), str(z["scoring"])
                )
                lengths = z["doc_lengths"]
                index._words = list(np.split(z["words"], np.cumsum(lengths)[:-1])) if len(lengths) else []
                index._inv = InvertedFile.from_postings(
                    index._voc.size, index.scoring, meta[4], z["ptr"], z["doc"], z["tf"]
                )
                index.trained_references = meta[5]
                if len(index._words) != index._inv.n_docs:
                    raise UserInputError("retrieval index: words and postings disagree")
        except UserInputError:
            raise
        except Exception as exc:  # zip/npz/key errors: all mean "not an index blob"
            raise UserInputError(f"not a retrieval index: {exc}") from None
        return index


# --------------------------------------------------------------------------- geometric verification

_FM_METHODS = {"usac": cv2.USAC_FM_8PTS, "ransac": cv2.FM_RANSAC}


def verify_candidates(
    query: Features,
    references: Sequence[Features],
    candidates: Sequence[Candidate | int],
    k: int,
    *,
    ratio: float = 0.8,
    cross_check: bool = True,
    index: RetrievalIndex | None = None,
    ransac_threshold_px: float = 3.0,
    confidence: float = 0.99,
    min_matches: int = 8,
    estimator: str = "usac",
    enough: Callable[[list[VerifiedCandidate]], bool] | None = None,
) -> list[VerifiedCandidate]:
    """Re-rank a retrieval shortlist by geometric consistency and keep the best ``k``.

    For each candidate: :func:`~surveyor.geometry.features.match_features` (the matcher the pose
    stage uses, so it can reuse ``pairs``), then a fundamental matrix by robust fitting on pixel
    coordinates (no intrinsics needed, so query and reference cameras may differ; OpenCV's RNG is
    seeded before each fit, so results are deterministic). Candidates are ordered by inlier count,
    then match count, then their retrieval order.

    Parameters
    ----------
    query:
        Query features.
    references:
        Features of every reference; ``candidates`` index into it.
    candidates, k:
        The shortlist (:class:`Candidate` or indices, e.g. ``index.query(d, m)``, ``m > k``);
        how many to keep (clamped to its length).
    ratio, cross_check:
        Passed to the matcher.
    index:
        The index the shortlist came from: match with :meth:`RetrievalIndex.match` (same-node
        pairs only, several times faster than brute force) instead of ``match_features``. The
        reference features must be the ones the index was built with.
    ransac_threshold_px, confidence, estimator:
        RANSAC inlier threshold (pixels) and confidence;
        ``"usac"`` (default, ``USAC_FM_8PTS``: ~1 ms per tum_fr3_teddy candidate) or
        ``"ransac"`` (``FM_RANSAC``: ~6 ms, up to 20 ms on hopeless ones); at most 1000 samples.
    min_matches:
        Below this many matches (at least 8) no fundamental matrix is fitted and inliers are 0.
    enough:
        Called before each candidate with those verified so far (shortlist order); ``True`` stops.

    Returns up to ``k`` :class:`VerifiedCandidate`, best first.
    """
    k = _check_k(k)
    if estimator not in _FM_METHODS:
        raise UserInputError(f"unknown verification estimator {estimator!r}; choose usac or ransac")
    out: list[tuple[int, VerifiedCandidate]] = []
    for rank, cand in enumerate(candidates):
        if enough is not None and enough([v for _, v in out]):
            break
        idx, score = (cand.reference_index, cand.score) if isinstance(cand, Candidate) else (int(cand), 0.0)
        if not 0 <= idx < len(references):
            raise UserInputError(f"candidate {idx} is not a reference index (0..{len(references) - 1})")
        ref = references[idx]
        if index is None:
            pairs = match_features(query, ref, ratio=ratio, cross_check=cross_check)
        else:
            pairs = index.match(query.descriptors, idx, ref.descriptors, ratio=ratio, cross_check=cross_check)
        mask = np.zeros(len(pairs), bool)
        if len(pairs) >= max(min_matches, 8):
            p, q = query.keypoints[pairs[:, 0]], ref.keypoints[pairs[:, 1]]
            m = _fundamental_inliers(p, q, _FM_METHODS[estimator], ransac_threshold_px, confidence)
            if m is not None and len(m) == len(pairs):
                mask = m.ravel().astype(bool)
        out.append((rank, VerifiedCandidate(idx, float(score), len(pairs), int(mask.sum()), pairs, mask)))
    out.sort(key=lambda rv: (-rv[1].inliers, -rv[1].matches, rv[0]))
    return [v for _, v in out[:k]]


def _fundamental_inliers(p: np.ndarray, q: np.ndarray, method: int, threshold_px: float,
                         confidence: float) -> np.ndarray | None:
    """The inlier mask of a seeded fundamental-matrix fit (``None``: no model). OpenCV 5's USAC
    raises (``!model.empty()``) on some degenerate match sets (seen on 304×228 demo renders) where
    FM_RANSAC finds a weak or no model: those are fitted by FM_RANSAC, as before USAC."""
    try:
        cv2.setRNGSeed(0)
        return cv2.findFundamentalMat(p, q, method, threshold_px, confidence, 1000)[1]
    except cv2.error:
        if method == cv2.FM_RANSAC:
            raise
    cv2.setRNGSeed(0)
    return cv2.findFundamentalMat(p, q, cv2.FM_RANSAC, threshold_px, confidence, 1000)[1]
