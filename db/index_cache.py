"""The retrieval index kept in a survey file, and kept up to date without retraining.

One entry per retrieval configuration (detector, keypoint budget, spread, seed) in the file's
``caches`` table: the index (:meth:`RetrievalIndex.to_bytes`) and, beside it, one 64-bit
fingerprint per indexed reference (capture id + its cached features). When the references
change — a capture added, retaken or removed — the stored index is reused: the references whose
fingerprints match keep their postings, new ones are quantised with the stored vocabulary
(adding 100 to 20,000 costs seconds, not the minutes of training), and the vocabulary is trained
again only when the set has outgrown it (:func:`needs_training`).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence

import numpy as np

from db.repository import Survey
from surveyor.errors import UserInputError
from surveyor.geometry.pipeline import LocalizerParams, ReferenceView
from surveyor.geometry.retrieval import RetrievalIndex
from surveyor.geometry.vocabulary import scaled_vocabulary_size, training_descriptors
from surveyor.progress import Progress, report

PREFIX = "retrieval-index"
#: The keys of this format (:func:`index_key`); other keys under :data:`PREFIX` are older formats.
_CURRENT = f"{PREFIX}:v2:"


def index_key(params: LocalizerParams) -> str:
    """The cache key of the index for these parameters (the reference set is not part of it)."""
    return f"{_CURRENT}{params.retrieval_features}:{params.max_features}:{int(params.spread)}:{params.seed}"


def fingerprints(views: Sequence[ReferenceView], detector: str) -> np.ndarray:
    """One uint64 per reference: its id, feature count and the first 4 kB of its descriptors
    (float ones as float32: compact uint8 SIFT fingerprints as the float32 SIFT stored before, so
    an upgraded file keeps its index)."""
    out = np.empty(len(views), np.uint64)
    for i, view in enumerate(views):
        f = view.features[detector]
        digest = hashlib.blake2b(f"{view.id}:{len(f)}".encode(), digest_size=8)
        head = f.descriptors if detector == "orb" else np.asarray(f.descriptors[:32], np.float32)
        digest.update(np.ascontiguousarray(head).tobytes()[:4096])
        out[i] = int.from_bytes(digest.digest(), "little")
    return out


def needs_training(trained_references: int, kept: int, total: int) -> bool:
    """Train a new vocabulary when the database has more than doubled since the vocabulary was
    trained (it wants more words: :func:`scaled_vocabulary_size`) or fewer than half of the
    references are ones it indexed."""
    return trained_references <= 0 or total > 2 * trained_references or kept < total / 2


def train_index(views: Sequence[ReferenceView], params: LocalizerParams) -> RetrievalIndex:
    """A new index over ``views`` with the vocabulary size and training sample of their number."""
    words = scaled_vocabulary_size(len(views))
    return RetrievalIndex.build([v.features[params.retrieval_features].descriptors for v in views],
                                detector=params.retrieval_features, vocabulary_size=words,
                                max_training_descriptors=training_descriptors(words), rng=params.seed)


def _stored(survey: Survey, key: str) -> tuple[RetrievalIndex, np.ndarray] | None:
    blob, refs = survey.cache(key), survey.cache(key + ":refs")
    if blob is None or refs is None:
        return None
    try:
        index = RetrievalIndex.from_bytes(blob)
    except UserInputError:
        return None  # another version's format: train again
    stored = np.frombuffer(refs, np.uint64)
    return (index, stored) if len(stored) == len(index) else None


def cached_index(survey: Survey, views: Sequence[ReferenceView], params: LocalizerParams,
                 progress: Progress | None = None) -> tuple[RetrievalIndex, str]:
    """The index over ``views`` (in their order) and how it was obtained: ``"stored"``,
    ``"updated"`` (stored vocabulary, references added or removed) or ``"trained"``; written back
    to the file unless it is read-only or unchanged."""
    key = index_key(params)
    keys = fingerprints(views, params.retrieval_features)
    found = _stored(survey, key)
    how = "trained"
    if found is not None and np.array_equal(found[1], keys):
        return found[0], "stored"
    if found is not None:
        index, stored = found
        position = {int(k): i for i, k in enumerate(stored)}
        reuse = [position.get(int(k), -1) for k in keys]
        kept = sum(r >= 0 for r in reuse)
        if not needs_training(index.trained_references, kept, len(views)):
            report(progress, 0.0, f"updating the retrieval index ({len(views) - kept} new references)")
            how = "updated"
            n = len(stored)
            if reuse[:n] == list(range(n)):  # only appended: add to the stored index
                for view in views[n:]:
                    index.add(view.features[params.retrieval_features].descriptors)
            else:
                index = index.subset([r if r >= 0 else v.features[params.retrieval_features].descriptors
                                      for r, v in zip(reuse, views, strict=True)])
    if how == "trained":
        report(progress, 0.0, "training the retrieval index")
        index = train_index(views, params)
    if not survey.readonly:
        survey.put_cache(key, index.to_bytes())
        survey.put_cache(key + ":refs", keys.tobytes())
        for old in survey.cache_keys(PREFIX):
            if not old.startswith(_CURRENT):
                survey.delete_cache(old)  # the former one-entry-per-reference-set blobs
    return index, how
