"""The inverted file of :class:`~surveyor.geometry.retrieval.RetrievalIndex`.

Compact postings for tens of thousands of references: per visual word, the documents (int32) and
term frequencies (uint16) that contain it, in CSR form (``ptr``, ``doc``, ``tf``: 6 bytes per
posting, no Python objects per reference). Two segments: the **main** one and a small **delta**
of the references appended since, so that adding a few references costs a sort of the new
postings only; the delta is merged into the main segment (one linear pass, no sort) once it holds
more than an eighth of the main one.

Weights are TF-IDF, ``tf · log(N / n_w)``, normalised per document (L1 or L2). IDF and the
document norms follow the database: they are recomputed (one pass over the postings) on the first
query after an :meth:`InvertedFile.append`, so a grown index scores exactly like one that got all
references at once. A query visits only the postings of its own words.

**Groups** (:meth:`InvertedFile.set_groups`): each document may carry a small group number (e.g.
the heading sector and height band of the reference, :mod:`.partition`; the
:class:`~surveyor.geometry.pipeline.Localizer` groups every index it uses so). The main
segment then keeps every word's postings ordered by group, with an offset per (word, group) (2 bytes
up to 65,535 documents, 4 beyond), so a query whose ``allowed`` mask (heading cone, floor,
leave-one-out) leaves out whole groups never reads their postings; the mask is still applied to
what is read, so the scores are exactly those of an ungrouped file. The order within a word is
free in the stored CSR arrays, so a grouped file stores and reads back like any other (its groups
are set again by its user).
"""

from __future__ import annotations

import numpy as np

_TF_MAX = np.iinfo(np.uint16).max


class _Segment:
    """Word-major CSR postings of documents ``first ...``: word ``w`` owns ``[ptr[w], ptr[w+1])``."""

    def __init__(self, ptr: np.ndarray, doc: np.ndarray, tf: np.ndarray) -> None:
        self.ptr, self.doc, self.tf = ptr, doc, tf

    @classmethod
    def empty(cls, n_words: int) -> _Segment:
        return cls(np.zeros(n_words + 1, np.int64), np.zeros(0, np.int32), np.zeros(0, np.uint16))

    @classmethod
    def from_bags(cls, n_words: int, first: int, bags: list[tuple[np.ndarray, np.ndarray]]) -> _Segment:
        if not bags:
            return cls.empty(n_words)
        words = np.concatenate([w for w, _ in bags])
        tf = np.concatenate([c for _, c in bags])
        doc = np.repeat(np.arange(first, first + len(bags), dtype=np.int32), [len(w) for w, _ in bags])
        order = np.argsort(words, kind="stable")  # by word, documents ascending within a word
        ptr = np.concatenate(([0], np.cumsum(np.bincount(words, minlength=n_words)))).astype(np.int64)
        return cls(ptr, doc[order], tf[order])

    def merged(self, other: _Segment) -> _Segment:
        """Both segments' postings per word, this one's first (a linear scatter, no sort)."""
        a, b = np.diff(self.ptr), np.diff(other.ptr)
        ptr = np.concatenate(([0], np.cumsum(a + b))).astype(np.int64)
        doc = np.empty(len(self.doc) + len(other.doc), np.int32)
        tf = np.empty(len(doc), np.uint16)
        # Destination of every posting: its word's new start + its rank within its old segment.
        dst_a = np.repeat(ptr[:-1] - self.ptr[:-1], a) + np.arange(len(self.doc))
        dst_b = np.repeat(ptr[:-1] + a - other.ptr[:-1], b) + np.arange(len(other.doc))
        doc[dst_a], tf[dst_a] = self.doc, self.tf
        doc[dst_b], tf[dst_b] = other.doc, other.tf
        return _Segment(ptr, doc, tf)

    def gather(self, words: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flat posting indices of ``words`` and, per posting, which query word it belongs to."""
        return _ranges(self.ptr[words], self.ptr[words + 1], np.arange(len(words)))

    @property
    def nbytes(self) -> int:
        return self.ptr.nbytes + self.doc.nbytes + self.tf.nbytes


def _ranges(starts: np.ndarray, ends: np.ndarray, owners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The flat indices of the ranges ``[starts[i], ends[i])`` and, per index, ``owners[i]``."""
    lengths = ends - starts
    total = int(lengths.sum())
    idx = np.arange(total) + np.repeat(starts - (np.cumsum(lengths) - lengths), lengths)
    return idx, np.repeat(owners, lengths)


class InvertedFile:
    """TF-IDF postings of ``n_words`` visual words; documents are numbered in append order."""

    def __init__(self, n_words: int, scoring: str = "l1") -> None:
        self.n_words = n_words
        self.scoring = scoring
        self.n_docs = 0
        self._df = np.zeros(n_words, np.int64)
        self._main = _Segment.empty(n_words)
        self._main_docs = 0
        self._delta_bags: list[tuple[np.ndarray, np.ndarray]] = []
        self._delta: _Segment | None = _Segment.empty(n_words)
        self._idf = np.zeros(n_words, np.float32)
        self._norm = np.zeros(0, np.float64)
        self._stale = False
        #: Postings visited by the last :meth:`scores` (a machine-independent measure of its cost).
        self.last_postings_visited = 0
        #: Skip query words in more than this many times the mean documents per word (None: none).
        self.stop_df: float | None = None
        # Groups: per document (those appended since set_groups are group 0) and, for the main
        # segment, where every (word, group) run starts within the word: _gptr[w, g].
        self.n_groups = 1
        self._group = np.zeros(0, np.uint8)
        self._gptr: np.ndarray | None = None

    # ---- building

    def append(self, words: np.ndarray, tf: np.ndarray) -> int:
        """Add one document (sorted distinct words and their counts); returns its number."""
        self._delta_bags.append((words.astype(np.int32), np.minimum(tf, _TF_MAX).astype(np.uint16)))
        self._df[words] += 1
        self._delta = None
        self._stale = True
        self.n_docs += 1
        return self.n_docs - 1

    @classmethod
    def from_postings(cls, n_words: int, scoring: str, n_docs: int, ptr: np.ndarray, doc: np.ndarray,
                      tf: np.ndarray) -> InvertedFile:
        """An inverted file of ``n_docs`` documents from stored CSR arrays (:meth:`postings`)."""
        inv = cls(n_words, scoring)
        inv._main = _Segment(ptr.astype(np.int64), doc.astype(np.int32), tf.astype(np.uint16))
        inv.n_docs = inv._main_docs = n_docs
        inv._df = np.diff(inv._main.ptr)
        inv._stale = True
        return inv

    def postings(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(ptr, doc, tf)`` of all documents (merges the delta)."""
        self._merge()
        return self._main.ptr, self._main.doc, self._main.tf

    def bags(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per document its sorted words and counts (one pass over the postings)."""
        ptr, doc, tf = self.postings()
        words = np.repeat(np.arange(self.n_words, dtype=np.int32), np.diff(ptr))
        order = np.argsort(doc, kind="stable")  # words stay ascending within a document
        bounds = np.cumsum(np.bincount(doc, minlength=self.n_docs))[:-1]
        return list(zip(np.split(words[order], bounds), np.split(tf[order], bounds), strict=True))

    def _merge(self) -> None:
        self._build_delta()
        assert self._delta is not None
        if len(self._delta_bags):
            self._main = self._main.merged(self._delta)
            self._main_docs = self.n_docs
            self._delta_bags = []
            self._delta = _Segment.empty(self.n_words)
            self._regroup()

    def _build_delta(self) -> None:
        if self._delta is None:
            self._delta = _Segment.from_bags(self.n_words, self._main_docs, self._delta_bags)

    def set_groups(self, groups: np.ndarray) -> None:
        """Group number (``0 <= g < 256``) of every document; reorders the postings by group.

        Documents appended later are in group 0 until the next call."""
        g = np.asarray(groups)
        if g.shape != (self.n_docs,) or (len(g) and not (g.min() >= 0 and g.max() < 256)):
            raise ValueError(f"groups must be {self.n_docs} integers in [0, 256)")
        self._group = g.astype(np.uint8)
        self.n_groups = int(g.max()) + 1 if len(g) else 1
        if self._delta_bags:
            self._merge()  # regroups
        else:
            self._regroup()

    def _regroup(self) -> None:
        """Order each word's main postings by group (stable) and index the (word, group) runs."""
        self._group = np.concatenate([self._group[: self._main_docs],
                                      np.zeros(max(0, self._main_docs - len(self._group)), np.uint8)])
        if self.n_groups == 1:
            self._gptr = None
            return
        seg, n_g = self._main, self.n_groups
        g = self._group[seg.doc]
        word = np.repeat(np.arange(self.n_words, dtype=np.int32), np.diff(seg.ptr))
        key = word.astype(np.int64) * n_g + g
        if len(key) > 1 and not (key[1:] >= key[:-1]).all():  # not stored grouped already
            # By group first (radix sort of uint8), then stably by word: G sorted runs to merge.
            by_group = np.argsort(g, kind="stable")
            order = by_group[np.argsort(word[by_group], kind="stable")]
            seg.doc, seg.tf, key = seg.doc[order], seg.tf[order], key[order]
        counts = np.bincount(key, minlength=self.n_words * n_g)
        # Start of every group within its word, relative to the word's start: at most the word's
        # document count, so uint16 up to 65,535 documents (2 bytes per word and group).
        rel = (np.cumsum(counts.reshape(self.n_words, n_g), axis=1) - counts.reshape(self.n_words, n_g))
        self._gptr = rel.astype(np.uint16 if self.n_docs <= np.iinfo(np.uint16).max else np.uint32)

    def _gather_main(self, words: np.ndarray, allowed: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Main-segment postings of ``words``: only the groups with an allowed document, read as
        runs of consecutive groups (one range per word and run)."""
        if allowed is None or self._gptr is None:
            return self._main.gather(words)
        n_g = self.n_groups
        need = np.bincount(self._group[allowed[: self._main_docs]], minlength=n_g) > 0
        edges = np.flatnonzero(np.diff(np.concatenate(([False], need, [False])).astype(np.int8)))
        first, stop = edges[0::2], edges[1::2]  # runs [first, stop) of needed groups
        rel = self._gptr[words]  # (words, groups) starts within each word
        begin, end = self._main.ptr[words][:, None], self._main.ptr[words + 1][:, None]
        starts = begin + rel[:, first]
        ends = np.where(stop < n_g, begin + rel[:, np.minimum(stop, n_g - 1)], end)
        return _ranges(starts.ravel(), ends.ravel(), np.repeat(np.arange(len(words)), len(first)))

    def _refresh(self) -> None:
        """After appends: merge a large delta, then recompute IDF and every document's norm."""
        if not self._stale:
            return
        if len(self._delta_bags) > max(256, self._main_docs // 8):
            self._merge()
        self._build_delta()
        n = max(self.n_docs, 1)
        self._idf = np.where(self._df > 0, np.log(n / np.maximum(self._df, 1)), 0.0).astype(np.float32)
        norm = np.zeros(self.n_docs)
        for seg in (self._main, self._delta):
            assert seg is not None
            w = seg.tf * np.repeat(self._idf, np.diff(seg.ptr))
            norm += np.bincount(seg.doc, weights=w if self.scoring == "l1" else w * w, minlength=self.n_docs)
        self._norm = np.sqrt(norm) if self.scoring == "l2" else norm
        self._norm[self._norm == 0] = 1.0
        self._stale = False

    # ---- querying

    def scores(self, words: np.ndarray, tf: np.ndarray, allowed: np.ndarray | None = None) -> np.ndarray:
        """Similarity of a query bag to every document, ``(n_docs,)`` float64 in ``[0, 1]``.

        ``allowed`` (bool per document): the others score 0 and their postings are dropped before
        any weight is computed (a floor or heading filter).
        """
        self._refresh()
        out = np.zeros(self.n_docs)
        q = tf * self._idf[words]
        norm = np.abs(q).sum() if self.scoring == "l1" else np.sqrt((q * q).sum())
        keep = q > 0  # words in no document (or in all of them: idf 0) cannot change a score
        if self.stop_df is not None:  # stop words: the query's words with the longest postings
            keep &= self._df[words] <= self.stop_df * max(self.total_postings / self.n_words, 1.0)
        words, q = words[keep], (q[keep] / norm if norm > 0 else q[keep]).astype(np.float32)
        visited = 0
        for seg in (self._main, self._delta):
            assert seg is not None
            idx, owner = self._gather_main(words, allowed) if seg is self._main else seg.gather(words)
            visited += len(idx)
            doc = seg.doc[idx]
            if allowed is not None:
                ok = allowed[doc]
                idx, owner, doc = idx[ok], owner[ok], doc[ok]
            d = seg.tf[idx] * self._idf[words[owner]] / self._norm[doc].astype(np.float32)
            contrib = np.minimum(q[owner], d) if self.scoring == "l1" else q[owner] * d
            out += np.bincount(doc, weights=contrib, minlength=self.n_docs)
        self.last_postings_visited = visited
        return out

    @property
    def nbytes(self) -> int:
        """Bytes of the postings, document frequencies, IDF and norms (not the delta's bags)."""
        delta = self._delta.nbytes if self._delta is not None else 0
        groups = self._group.nbytes + (self._gptr.nbytes if self._gptr is not None else 0)
        return self._main.nbytes + delta + self._df.nbytes + self._idf.nbytes + self._norm.nbytes + groups

    @property
    def total_postings(self) -> int:
        return int(self._df.sum())


def top_k(scores: np.ndarray, k: int) -> np.ndarray:
    """Indices of the ``k`` highest positive scores, best first, ties to the lower index.

    A partial selection (``numpy.partition``, linear) then a sort of the few survivors, so the
    cost at 50,000 references is that of one pass, not of sorting them all.
    """
    positive = np.flatnonzero(scores > 0)
    if len(positive) > 4 * k:
        threshold = np.partition(scores[positive], len(positive) - k)[len(positive) - k]
        positive = positive[scores[positive] >= threshold]
    order = np.lexsort((positive, -scores[positive]))
    return positive[order[:k]]
