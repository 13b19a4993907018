"""Groups of references for the inverted file: heading sector and height band.

The pipeline's sensor filters — the query phone's heading (references facing more than
``max_view_angle_deg`` away are no candidates, :func:`~surveyor.geometry.shortlist.facing_references`)
and the barometer's floor (:mod:`surveyor.workflows.floors`, through ``exclude``) — leave out
most references of a large building. :func:`reference_groups` gives every reference a small
group number from its pose so that the inverted file
(:meth:`~surveyor.geometry.inverted_file.InvertedFile.set_groups`) keeps each word's postings by
group and a filtered query reads only the groups that hold an allowed reference. The grouping
decides only what is *read*; which references score is still the exact ``allowed`` mask, so the
result does not depend on the sector or band boundaries. The
:class:`~surveyor.geometry.pipeline.Localizer` groups the index it trains or is given (the survey
file's cached one, :mod:`db.index_cache`, included); ``benchmarks.scale`` measures it.

* **heading sector**: the yaw of the optical axis (camera +z in the world, z up), in
  ``sectors`` equal sectors; a 75° cone allows 4–5 of 8.
* **height band**: ``floor(z / band_m)`` of the camera centre, renumbered from the lowest
  occupied band; a storey of 3–4 m falls into one or two bands of ``band_m`` = 3 m. Bands beyond
  ``max_bands`` share the last one (the offset table is words × groups, so the groups are capped
  to keep the memory per reference bounded).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from surveyor.geometry.retrieval import RetrievalIndex

SECTORS = 8
BAND_M = 3.0
MAX_BANDS = 16


def reference_groups(
    reference_R_wc: np.ndarray,
    reference_C_w: np.ndarray,
    sectors: int = SECTORS,
    band_m: float = BAND_M,
    max_bands: int = MAX_BANDS,
) -> np.ndarray:
    """``(N,)`` group ``sector * bands + band`` of every reference (``(N, 3, 3)`` camera → world
    rotations, ``(N, 3)`` centres), fewer than 256."""
    if sectors < 1 or max_bands < 1 or sectors * max_bands > 256 or band_m <= 0:
        raise ValueError("need 1 <= sectors * max_bands <= 256 and band_m > 0")
    axes = np.asarray(reference_R_wc, float).reshape(-1, 3, 3)[:, :, 2]
    yaw = np.arctan2(axes[:, 1], axes[:, 0]) % (2 * np.pi)
    sector = np.minimum((yaw / (2 * np.pi) * sectors).astype(np.int64), sectors - 1)
    z = np.asarray(reference_C_w, float).reshape(-1, 3)[:, 2]
    if len(z) == 0:
        return np.zeros(0, np.int64)
    band = np.floor(z / band_m).astype(np.int64)
    band = np.minimum(band - band.min(), max_bands - 1)
    # Sector-major: a heading cone's sectors are consecutive groups (all bands), so a query
    # reads one or two runs of groups per word.
    return sector * (int(band.max()) + 1) + band


def group_references(index: RetrievalIndex, reference_R_wc: np.ndarray, reference_C_w: np.ndarray) -> None:
    """Group ``index``'s references by :func:`reference_groups` (reference ``i`` of the index is
    the ``i``-th pose); its scores are unchanged, a filtered query reads fewer postings."""
    index.set_groups(reference_groups(reference_R_wc, reference_C_w))
