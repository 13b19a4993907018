"""The parameters of :class:`~surveyor.geometry.pipeline.Localizer` (re-exported there), with
what each one costs and buys."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from surveyor.errors import UserInputError
from surveyor.geometry.features import DEFAULT_MAX_FEATURES, DETECTORS
from surveyor.geometry.methods import DEFAULT_METHOD, SolverParams, canonical_method
from surveyor.geometry.relpose import ESTIMATORS


@dataclass(frozen=True)
class LocalizerParams:
    """Parameters of :class:`Localizer`.

    Attributes
    ----------
    k:
        Number of references used per query (the paper: 3).
    method:
        Default position method (:data:`~surveyor.geometry.methods.METHODS`).
    threshold_m:
        ``tds`` switch distance.
    features:
        Detector for the pose step (``"orb"`` or ``"sift"``).
    retrieval_features:
        Detector for retrieval.
    pose:
        Essential-matrix estimator of the query–reference pairs: ``"usac"`` (default,
        USAC_DEFAULT: about 6× faster than RANSAC per pair, and on the paper protocol as
        accurate for `fused` and more accurate for the paper's line methods), or the paper's
        ``"ransac"``, ``"lmeds"``, ``"magsac"`` (what ``benchmarks.paper_protocol`` evaluates).
    structure_pose:
        Estimator of the reference–reference poses behind ``fused``' metric structure
        (internal to ``fused``; ``"usac"`` = USAC_ACCURATE, about 6× faster than RANSAC per pair).
    seed:
        Seed of every random step (retrieval vocabulary, RANSAC).
    max_features:
        Keypoints per query image (and what the benchmarks extract per reference); brute-force
        matching is quadratic in it.
    spread:
        ORB query keypoints spread over the image (``extract_features(..., spread=)``); the
        references' features should be extracted the same way.
    index_min_references:
        From this many references on, retrieval uses the visual-word index (plus geometric
        verification of a shortlist) instead of brute-force match counting.
    shortlist:
        Candidates (from the index, or from match counting) verified geometrically per query;
        each costs one match of the retrieval features and one fundamental-matrix RANSAC.
    pose_references:
        References posed per query (at least ``k``), chosen among the verified candidates best
        first and spread in space (:func:`~surveyor.geometry.shortlist.diverse_selection`):
        ``fused`` uses all of them, the paper's methods the first ``k``.
    pnp_references:
        ``fused`` runs PnP against the structure of every pair among the first this-many posed
        references.
    max_view_angle_deg:
        With a query attitude prior, references whose optical axis is farther than this from the
        query's are not retrieved.
    guided_verification:
        Verify the index's shortlist with vocabulary-guided matching
        (:meth:`~surveyor.geometry.retrieval.RetrievalIndex.match`) instead of full matching:
        cheaper, but on tum_fr3_teddy the fewer inliers ranked worse (lines 8–21 cm off where full
        verification found PnP to 1 cm), so it is off by default.
    adaptive_verification:
        Stop verifying the shortlist (ranking order) once it offers what the pose step chooses
        from (:func:`~surveyor.geometry.shortlist.verified_enough`; measured: docs/solver.md, Speed).
    use_pnp:
        Let ``fused`` triangulate between retrieved references and run PnP.
    structure_neighbours:
        :meth:`Localizer.prepare_structures` computes in advance the metric structure of each
        reference with this many of its most similar others (0: none, each on first use).
    pnp_first:
        ``fused`` alone: run PnP before the pair poses and skip them when two or more structures
        agree (``fusion.conclusive_pnp``: the same answer, a third faster; its result then has no
        pair lines). ``False``: every pair posed (what running several methods does anyway).
    solver:
        :class:`~surveyor.geometry.methods.SolverParams` (``threshold_m`` overrides its own).
    """

    k: int = 3
    method: str = DEFAULT_METHOD
    threshold_m: float = 0.3
    features: str = "sift"
    retrieval_features: str = "sift"
    pose: str = "usac"
    structure_pose: str = "usac"
    seed: int = 0
    max_features: int = DEFAULT_MAX_FEATURES
    spread: bool = True
    index_min_references: int = 40
    shortlist: int = 16
    pose_references: int = 5
    pnp_references: int = 4
    max_view_angle_deg: float = 75.0
    guided_verification: bool = False
    adaptive_verification: bool = True
    use_pnp: bool = True
    structure_neighbours: int = 12
    pnp_first: bool = True
    solver: SolverParams = field(default_factory=SolverParams)

    def validated(self) -> LocalizerParams:
        if isinstance(self.k, bool) or not isinstance(self.k, int) or self.k < 1:
            raise UserInputError(f"k must be a positive integer, got {self.k!r}")
        method = canonical_method(self.method)
        for name in (self.features, self.retrieval_features):
            if name not in DETECTORS:
                raise UserInputError(f"unknown features {name!r}; choose one of {', '.join(DETECTORS)}")
        for pose in (self.pose, self.structure_pose):
            if pose not in ESTIMATORS:
                raise UserInputError(
                    f"unknown pose estimator {pose!r}; choose one of {', '.join(ESTIMATORS)}"
                )
        if not (math.isfinite(self.threshold_m) and self.threshold_m > 0):
            raise UserInputError(f"threshold must be a positive number of metres, got {self.threshold_m}")
        return self if method == self.method else dataclasses.replace(self, method=method)

    def solver_params(self) -> SolverParams:
        s = self.solver
        return SolverParams(**{**s.__dict__, "threshold_m": self.threshold_m})
