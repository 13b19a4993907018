"""The vocabulary tree behind :class:`~surveyor.geometry.retrieval.RetrievalIndex`.

A hierarchical k-means tree (Nistér & Stewénius 2006): ORB descriptors clustered by k-majority
in Hamming space (as DBoW2), SIFT by k-means on RootSIFT; every level's nodes iterated at once
(vectorised numpy, no recursion). Also the same-node matching of
:meth:`~surveyor.geometry.retrieval.RetrievalIndex.match`.
"""

from __future__ import annotations

import math

import numpy as np

#: Work arrays of the tree descent are processed in chunks of about this many bytes.
CHUNK_BYTES = 1 << 24


if hasattr(np, "bitwise_count"):  # numpy >= 2.0

    def _popcount_rows(x: np.ndarray) -> np.ndarray:
        """Number of set bits along the last axis of a uint64/uint8 array."""
        return np.bitwise_count(x).sum(axis=-1, dtype=np.int32)

else:  # pragma: no cover - numpy 1.26
    _POPCOUNT8 = np.array([bin(i).count("1") for i in range(256)], np.uint8)

    def _popcount_rows(x: np.ndarray) -> np.ndarray:
        return _POPCOUNT8[x.view(np.uint8)].sum(axis=-1, dtype=np.int32)


def root_sift(descriptors: np.ndarray) -> np.ndarray:
    """RootSIFT (Arandjelović & Zisserman 2012): L1-normalise, then square root (Hellinger kernel)."""
    d = np.abs(descriptors.astype(np.float32, copy=False))
    d = d / np.maximum(d.sum(axis=1, keepdims=True), 1e-12)
    return np.sqrt(d)


class Vocabulary:
    """A hierarchical k-means (k-majority for binary descriptors) tree of ``branching ** depth`` words.

    ``levels[l]`` holds the ``branching ** (l + 1)`` centres of level ``l``; the children of node
    ``n`` of the level above are rows ``n * branching ... n * branching + branching - 1``.
    Binary centres are stored as packed bytes (viewed as uint64 when ``D % 8 == 0`` so Hamming
    distances take a quarter of the popcounts).
    """

    def __init__(self, levels: list[np.ndarray], branching: int, binary: bool) -> None:
        self.levels = levels
        self.branching = branching
        self.binary = binary
        self._sq: list[np.ndarray] | None = None  # squared norms of float centres, per level

    @property
    def size(self) -> int:
        return self.branching ** len(self.levels)

    @property
    def width(self) -> int:
        return self.levels[0].shape[1]

    def _prepare(self, x: np.ndarray) -> np.ndarray:
        if self.binary and x.shape[1] % 8 == 0:
            return x.view(np.uint64)
        return x

    def _distances(self, x: np.ndarray, centres: np.ndarray) -> np.ndarray:
        """``(n, b)`` Hamming distances between binary rows ``x`` (n, D) and their candidate centres
        (n, b, D); float descriptors are ranked by ``|c|² − 2 x·c`` in :meth:`_descend`."""
        return _popcount_rows(np.bitwise_xor(x[:, None, :], centres))

    def _descend(self, x: np.ndarray, node: np.ndarray, centres: np.ndarray,
                 sq: np.ndarray | None = None) -> np.ndarray:
        """Nearest child (row of ``centres``) of each row's current ``node``, chunked; ``sq``: the
        centres' squared norms if known (float descriptors)."""
        b = self.branching
        out = np.empty(len(x), np.int64)
        step = max(1, CHUNK_BYTES // (b * x.shape[1] * x.itemsize))
        offsets = np.arange(b)
        # Float: |c|² − 2 x·c ranks like |x − c|² and needs no (n, b, D) difference array (1.4× faster).
        if sq is None and not self.binary:
            sq = np.einsum("kd,kd->k", centres, centres)
        for s in range(0, len(x), step):
            cand = node[s : s + step, None] * b + offsets
            if sq is None:
                d = self._distances(x[s : s + step], centres[cand])
            else:
                d = sq[cand] - 2 * np.einsum("nd,nbd->nb", x[s : s + step], centres[cand])
            out[s : s + step] = cand[np.arange(len(cand)), np.argmin(d, axis=1)]
        return out

    def words(self, descriptors: np.ndarray) -> np.ndarray:
        """Leaf word of each descriptor, ``(N,)`` int64 in ``[0, size)``."""
        x = self._prepare(descriptors)
        node = np.zeros(len(x), np.int64)
        if not self.binary and self._sq is None:
            # Per level once: a query's 1000 descriptors touch 7 of a level's 117,649 centres each.
            self._sq = [np.einsum("kd,kd->k", c, c) for c in self.levels]
        for i, centres in enumerate(self.levels):
            node = self._descend(x, node, self._prepare(centres), self._sq[i] if self._sq else None)
        return node

    @classmethod
    def train(
        cls,
        descriptors: np.ndarray,
        branching: int,
        depth: int,
        binary: bool,
        iterations: int,
        rng: np.random.Generator,
    ) -> Vocabulary:
        """Hierarchical Lloyd iterations, all nodes of one level at once (vectorised, no recursion)."""
        n, dim = descriptors.shape
        b = branching
        voc = cls([], b, binary)
        x = voc._prepare(descriptors)
        # Centre updates: majority vote per bit for binary descriptors, mean for float ones.
        values = (
            np.unpackbits(descriptors, axis=1).astype(np.uint16) if binary else descriptors.astype(np.float64)
        )
        node = np.zeros(n, np.int64)
        offsets = np.arange(b)
        for level in range(depth):
            n_nodes = b**level
            # Initialise each node's b children with b distinct random members (cycled when the
            # node has fewer); children of an empty node copy their parent (they stay unused).
            counts = np.bincount(node, minlength=n_nodes)
            order = np.lexsort((np.asarray(rng.random(n)), node))
            starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
            pick = starts[:, None] + offsets[None, :] % np.maximum(counts, 1)[:, None]
            centres = descriptors[order[np.minimum(pick, n - 1)]].reshape(n_nodes * b, dim).copy()
            empty = np.flatnonzero(counts == 0)
            if len(empty):
                centres.reshape(n_nodes, b, dim)[empty] = voc.levels[-1][empty][:, None, :]
            child = None
            for _ in range(iterations):
                new_child = voc._descend(x, node, voc._prepare(centres))
                if child is not None and np.array_equal(new_child, child):
                    break
                child = new_child
                centres = cls._update(centres, values, child, binary)
            voc.levels.append(centres)
            node = voc._descend(x, node, voc._prepare(centres))
        return voc

    @staticmethod
    def _update(centres: np.ndarray, values: np.ndarray, child: np.ndarray, binary: bool) -> np.ndarray:
        counts = np.bincount(child, minlength=len(centres))
        filled = np.flatnonzero(counts)
        order = np.argsort(child, kind="stable")
        starts = np.concatenate(([0], np.cumsum(counts[filled])[:-1]))
        if binary and counts.max() <= np.iinfo(np.uint16).max:
            # SWAR: the bits are uint16 lanes of uint64 words, so one uint64 addition sums four
            # bits at once (8x faster than an int32 reduceat); lanes cannot overflow below 65536.
            sums = np.add.reduceat(values[order].view(np.uint64), starts, axis=0).view(np.uint16)
        else:
            sums = np.add.reduceat(values[order], starts, axis=0, dtype=np.int64 if binary else np.float64)
        out = centres.copy()
        if binary:
            # Ties (exactly half the members set) resolve to 0; any fixed rule keeps it deterministic.
            out[filled] = np.packbits(sums * 2 > counts[filled, None], axis=1)
        else:
            out[filled] = (sums / counts[filled, None]).astype(centres.dtype)
        return out


# --------------------------------------------------------------------------- the index


def train_vocabulary(sets: list[np.ndarray], binary: bool, vocabulary_size: int, branching: int,
                     iterations: int, max_training_descriptors: int, rng: np.random.Generator) -> Vocabulary:
    """A tree of about ``vocabulary_size`` words (see ``RetrievalIndex.build``) trained on a random
    sample of at most ``max_training_descriptors`` of the descriptors in ``sets`` (checked arrays)."""
    counts = np.array([len(d) for d in sets], np.int64)
    total = int(counts.sum())
    pick = np.arange(total)
    if total > max_training_descriptors:
        pick = np.sort(rng.choice(total, max_training_descriptors, replace=False))
    # Gather the sample per reference (never concatenating 20,000 references' descriptors).
    ends = np.cumsum(counts)
    owner = np.searchsorted(ends, pick, side="right")
    cut = np.searchsorted(owner, np.arange(len(sets) + 1))
    train = np.concatenate([sets[i][pick[cut[i]:cut[i + 1]] - (ends[i] - counts[i])]
                            for i in range(len(sets)) if cut[i + 1] > cut[i]])
    if not binary:
        train = root_sift(train)
    branching = min(branching, vocabulary_size)
    depth = max(1, math.ceil(math.log(vocabulary_size) / math.log(branching) - 1e-9))
    # The fewest levels with at most `branching` children, then the branching whose power is
    # closest to the wanted size (1280 words -> 6^4 = 1296, not 8^4 = 4096).
    branching = max(2, round(vocabulary_size ** (1.0 / depth)))
    return Vocabulary.train(train, branching, depth, binary, iterations, rng)




def scaled_vocabulary_size(n_references: int) -> int:
    """Visual words for a database of ``n_references`` images: 32 per image up to 4096 words (the
    pipeline's choice on one floor), then 8 per image, so that a word's postings — what a query
    visits — stay about as long at 50,000 references as at 500 (``docs/retrieval.md``, "At scale")."""
    return max(min(4096, 32 * n_references), 8 * n_references)


def training_descriptors(vocabulary_size: int) -> int:
    """Descriptors sampled to train a vocabulary: 4 per word, at least 50,000 (training cost
    grows with the sample, not with the database)."""
    return max(50_000, 4 * vocabulary_size)




def bag(words: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sorted distinct words and their counts (the term frequencies of one image)."""
    uniq, counts = np.unique(words, return_counts=True)
    return uniq.astype(np.int32), counts.astype(np.float32)


def same_node_matches(
    q: np.ndarray,
    r: np.ndarray,
    q_node: np.ndarray,
    r_node: np.ndarray,
    voc: Vocabulary,
    level: int,
    *,
    ratio: float,
    cross_check: bool,
    max_distance: float,
) -> np.ndarray:
    """Ratio-test (and mutual) matches among descriptor pairs that share a tree node at ``level``.

    ``q_node``, ``r_node``: the node of each query / reference descriptor; see
    :meth:`surveyor.geometry.retrieval.RetrievalIndex.match`. Returns ``(K, 2)`` int32 pairs.
    """
    # All same-node (query, reference) pairs, grouped by query, without a Python loop.
    n_nodes = voc.branching**level
    r_order = np.argsort(r_node, kind="stable")
    r_count = np.bincount(r_node, minlength=n_nodes)
    r_start = np.concatenate(([0], np.cumsum(r_count)[:-1]))
    per_q = r_count[q_node]
    total = int(per_q.sum())
    if total == 0:
        return np.zeros((0, 2), np.int32)
    pq = np.repeat(np.arange(len(q)), per_q)
    offsets = np.arange(total) - np.repeat(np.cumsum(per_q) - per_q, per_q)
    pr = r_order[np.repeat(r_start[q_node], per_q) + offsets]
    if voc.binary:
        qq, rr = voc._prepare(q), voc._prepare(r)
        dist = _popcount_rows(np.bitwise_xor(qq[pq], rr[pr])).astype(np.float32)
    else:
        qq, rr = root_sift(q), root_sift(r)
        diff = qq[pq] - rr[pr]
        dist = np.sqrt(np.einsum("nd,nd->n", diff, diff))

    # Best and second best per query (pairs are grouped by query; sort within groups).
    order = np.lexsort((dist, pq))
    pq, pr, dist = pq[order], pr[order], dist[order]
    first = np.flatnonzero(np.r_[True, pq[1:] != pq[:-1]])
    has_second = np.r_[first[1:], total] - first > 1
    d1 = dist[first]
    d2 = np.where(has_second, dist[np.minimum(first + 1, total - 1)], np.inf)
    good = np.where(has_second, d1 < ratio * d2, d1 <= max_distance)
    pairs = np.column_stack([pq[first], pr[first]])[good]
    if cross_check and len(pairs):
        # Best query of each reference descriptor among its same-node pairs.
        back = np.lexsort((dist, pr))
        r_first = back[np.r_[True, pr[back][1:] != pr[back][:-1]]]
        best_q = np.full(len(r), -1, np.int64)
        best_q[pr[r_first]] = pq[r_first]
        pairs = pairs[best_q[pairs[:, 1]] == pairs[:, 0]]
    return pairs.astype(np.int32)
