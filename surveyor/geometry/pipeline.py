"""The localization pipeline: query image → retrieval → pair poses → position.

This is the one entry point the CLI (``surveyor localize``/``evaluate``), the GUI, the demo and
the benchmarks use::

    refs = [ReferenceView(id, name, camera, R_wc, C_w, {"orb": feats}), ...]
    loc = Localizer(refs, LocalizerParams(k=3, method="fused"))
    result = loc.localize(image, camera, prior_R_wc=phone_R_wc)
    result.to_json()            # the `surveyor localize --json` object

:meth:`Localizer.localize_all` runs every method on one set of pair poses (pose work shared).
Bad input gives a :class:`~surveyor.errors.UserInputError` (bad references or parameters) or a
result with ``position = None`` and ``error`` (a query that cannot be localized).
"""

from __future__ import annotations

import time
from collections.abc import Collection, Sequence
from dataclasses import dataclass

import numpy as np

from surveyor.errors import UserInputError
from surveyor.geometry.camera import CameraModel
from surveyor.geometry.features import Features, extract_features, match_features
from surveyor.geometry.fusion import conclusive_pnp
from surveyor.geometry.localizer_params import LocalizerParams
from surveyor.geometry.methods import (
    METHODS,
    PairEvidence,
    canonical_method,
    solve,
)
from surveyor.geometry.partition import group_references
from surveyor.geometry.relpose import (
    PoseOptions,
    RelativePose,
    estimate_relative_pose,
    normalized_points,
    not_posed,
)
from surveyor.geometry.results import (
    LocalizationResult,
    PairLine,
    RetrievedReference,
    failure_result,
    to_localization_result,
)
from surveyor.geometry.retrieval import RetrievalIndex, match_count_retrieval, verify_candidates
from surveyor.geometry.shortlist import diverse_selection, facing_references, verification_stop
from surveyor.geometry.structure import PairStructure, PnPPose, pnp_pose, reference_pair_structure
from surveyor.geometry.structure_store import StructureStore, covisible_pairs
from surveyor.geometry.vocabulary import scaled_vocabulary_size, training_descriptors
from surveyor.progress import Progress, report

__all__ = [
    "LocalizationResult",
    "Localizer",
    "LocalizerParams",
    "PairLine",
    "ReferenceView",
    "RetrievedReference",
    "to_localization_result",
]


@dataclass
class ReferenceView:
    """A labelled reference image with its cached features.

    Attributes
    ----------
    id:
        Identifier (the project file's capture id, or any hashable).
    name:
        Display name, e.g. the image file name.
    camera:
        Intrinsics of the image.
    R_wc:
        ``(3, 3)`` labelled attitude (camera → world).
    C_w:
        ``(3,)`` labelled camera centre, metres.
    features:
        Features by detector name (``"orb"``, ``"sift"``); the ones the parameters need must exist.
    """

    id: object
    name: str
    camera: CameraModel
    R_wc: np.ndarray
    C_w: np.ndarray
    features: dict[str, Features]


class Localizer:
    """Localizes query images against a set of references.

    Parameters
    ----------
    references:
        The reference views (non-empty; every one needs the detectors the parameters name).
    params:
        :class:`LocalizerParams`.
    progress:
        Optional progress sink while the retrieval index is built.
    match_cache:
        Optional dict shared between localizers over the same references (e.g. one per pose
        estimator): reference–reference matches are estimator-independent and are kept there.
    index:
        A prebuilt :class:`~surveyor.geometry.retrieval.RetrievalIndex` over exactly these
        references (e.g. loaded from the project file's cache) instead of training one; used
        whatever ``params.index_min_references`` says; grouped by the references' poses
        (:func:`~surveyor.geometry.partition.group_references`) like a trained one.

    The query-independent metric structure between two references is kept in :attr:`structures`
    (:meth:`prepare_structures` makes them in advance), as are the references' undistorted keypoints.

    Raises
    ------
    UserInputError
        No references, ``k`` larger than their number, non-finite labels, missing features.
    """

    def __init__(
        self,
        references: Sequence[ReferenceView],
        params: LocalizerParams | None = None,
        progress: Progress | None = None,
        match_cache: dict | None = None,
        index: RetrievalIndex | None = None,
    ) -> None:
        self.params = (params or LocalizerParams()).validated()
        self._ref_matches = match_cache if match_cache is not None else {}
        self.references = list(references)
        if not self.references:
            raise UserInputError("no reference images to localize against")
        if self.params.k > len(self.references):
            raise UserInputError(f"k = {self.params.k} is larger than the {len(self.references)} references")
        for ref in self.references:
            ref.C_w = np.asarray(ref.C_w, float).reshape(3)
            ref.R_wc = np.asarray(ref.R_wc, float).reshape(3, 3)
            if not (np.isfinite(ref.C_w).all() and np.isfinite(ref.R_wc).all()):
                raise UserInputError(f"reference {ref.name!r} has a non-finite position or attitude")
            for det in {self.params.features, self.params.retrieval_features}:
                if det not in ref.features:
                    raise UserInputError(f"reference {ref.name!r} has no {det} features")
        self._ref_C_w = np.array([r.C_w for r in self.references])
        self._ref_R_wc = np.array([r.R_wc for r in self.references])
        self._ref_retrieval = [r.features[self.params.retrieval_features] for r in self.references]
        self.structures = StructureStore(self._compute_structure)
        self._ref_points: dict[tuple[str, int], np.ndarray] = {}
        self._index: RetrievalIndex | None = None
        if index is not None:
            if len(index) != len(self.references):
                raise UserInputError(
                    f"the retrieval index holds {len(index)} references, not {len(self.references)}"
                )
            self._index = index
        elif len(self.references) >= self.params.index_min_references:
            report(progress, 0.0, "building the retrieval index")
            # ~32 words per reference up to 4096, then 8 (docs/retrieval.md, "At scale").
            size = scaled_vocabulary_size(len(self.references))
            self._index = RetrievalIndex.build(
                [f.descriptors for f in self._ref_retrieval],
                detector=self.params.retrieval_features,
                vocabulary_size=size,
                max_training_descriptors=training_descriptors(size),
                rng=self.params.seed,
            )
        if self._index is not None:  # the heading/floor filters then read fewer postings
            group_references(self._index, self._ref_R_wc, self._ref_C_w)
        report(progress, 1.0, "retrieval ready")

    @property
    def index(self) -> RetrievalIndex | None:
        """The retrieval index (``None``: brute-force match counting), read-only."""
        return self._index

    def reference_points(self, ref_index: int, detector: str | None = None) -> np.ndarray:
        """Normalised (undistorted) coordinates ``(N, 2)`` of a reference's keypoints (cached)."""
        det = detector or self.params.features
        key = (det, ref_index)
        if key not in self._ref_points:
            ref = self.references[ref_index]
            self._ref_points[key] = normalized_points(ref.features[det].keypoints, ref.camera)
        return self._ref_points[key]

    # ---------------------------------------------------------------- building blocks

    def query_features(self, image: np.ndarray) -> dict[str, Features]:
        """Features of a query image for the retrieval and pose detectors (may raise UserInputError)."""
        out = {}
        for det in dict.fromkeys((self.params.retrieval_features, self.params.features)):
            out[det] = extract_features(image, det, self.params.max_features, spread=self.params.spread)
        return out

    def retrieve(
        self,
        feats: dict[str, Features],
        k: int | None = None,
        exclude: Collection[object] | None = None,
        prior_R_wc: np.ndarray | None = None,
    ) -> list[tuple[int, float, np.ndarray | None, np.ndarray | None]]:
        """The references to pose ``(index, score, matches or None, verified or None)``, best first.

        Candidates are ranked by the visual-word index (or by match counting when there is none),
        the first ``params.shortlist`` are verified geometrically (fundamental-matrix inliers of
        the retrieval features by USAC, :func:`~surveyor.geometry.retrieval.verify_candidates`),
        and up to ``k`` (default ``max(params.k, params.pose_references)``) are chosen,
        best-verified first and spread in space
        (:func:`~surveyor.geometry.shortlist.diverse_selection`). With ``prior_R_wc`` (the query
        phone's attitude), references looking more than ``params.max_view_angle_deg`` away are no
        candidates. ``score`` is the verification inlier count; ``matches`` are (query, reference)
        pose-detector index pairs when the two detectors are the same, so the pose step reuses
        them, and ``verified`` the bool mask of those the fundamental matrix kept (the pose's
        essential matrix is fitted on them, PnP uses all matches). ``exclude``:
        :attr:`ReferenceView.id` values never to retrieve (leave-one-out).
        """
        k = k or max(self.params.k, self.params.pose_references)
        rdet = self.params.retrieval_features
        shortlist = self._shortlist(feats[rdet], exclude, prior_R_wc, max(self.params.shortlist, k))
        if not shortlist:
            return []
        # With an index, the shortlist is verified by vocabulary-guided matching (same-node pairs
        # only: a fraction of the cost, fewer but enough inliers to rank by); the references
        # finally posed are then matched in full by the pose step.
        guided = self._index if self.params.guided_verification else None
        stop = (verification_stop(self._ref_C_w, shortlist, k, 2 * self.params.solver.min_inliers)
                if self.params.adaptive_verification else None)
        verified = verify_candidates(feats[rdet], self._ref_retrieval, shortlist, len(shortlist),
                                     index=guided, enough=stop)
        pick = diverse_selection(
            self._ref_C_w[[v.reference_index for v in verified]],
            [v.inliers for v in verified],
            k,
            min_inliers=self.params.solver.min_inliers,
        )
        same = rdet == self.params.features and guided is None
        return [
            (v.reference_index, float(v.inliers), v.pairs, v.inlier_mask)
            if same
            else (v.reference_index, float(v.inliers), None, None)
            for v in (verified[i] for i in pick)
        ]

    def _shortlist(
        self,
        q: Features,
        exclude: Collection[object] | None,
        prior_R_wc: np.ndarray | None,
        want: int,
    ) -> list[int]:
        """The first ``want`` allowed references by the index's score (or match counting)."""
        allowed = np.ones(len(self.references), bool)
        if exclude:
            allowed &= [r.id not in exclude for r in self.references]
        if prior_R_wc is not None:
            allowed &= facing_references(self._ref_R_wc, prior_R_wc, self.params.max_view_angle_deg)
        if not allowed.any():
            return []
        if self._index is None:
            ids = np.flatnonzero(allowed)
            ranked = match_count_retrieval(q.descriptors, [self._ref_retrieval[i].descriptors for i in ids],
                                           want, detector=self.params.retrieval_features)
            return [int(ids[c.reference_index]) for c in ranked]
        scores = self._index.scores(q.descriptors, allowed)  # the others' postings are not weighed
        scores[~allowed] = -np.inf
        order = np.argsort(-scores, kind="stable")[: min(want, int(allowed.sum()))]
        return [int(i) for i in order]

    def pair_pose(
        self,
        query_feats: Features,
        camera: CameraModel,
        ref_index: int,
        matches: np.ndarray | None = None,
        query_points: np.ndarray | None = None,
        fit_mask: np.ndarray | None = None,
    ) -> RelativePose:
        """Relative pose of the query w.r.t. reference ``ref_index`` (pose detector features).

        ``query_points``: optional normalised coordinates of all query keypoints
        (:func:`~surveyor.geometry.relpose.normalized_points`), shared by the query's pairs;
        ``fit_mask``: the matches the essential matrix is fitted on (``estimate_relative_pose``).
        """
        ref = self.references[ref_index]
        return estimate_relative_pose(
            query_feats,
            camera,
            ref.features[self.params.features],
            ref.camera,
            PoseOptions(estimator=self.params.pose, seed=self.params.seed),
            matches=matches,
            query_points=query_points,
            ref_points=self.reference_points(ref_index),
            fit_mask=fit_mask,
        )

    def evidence(
        self, ref_indices: Sequence[int], poses: Sequence[RelativePose], scores=None
    ) -> list[PairEvidence]:
        """Pair evidence for the solver from reference indices and their poses."""
        scores = scores if scores is not None else [0.0] * len(ref_indices)
        return [
            PairEvidence(i, self.references[i].name, self.references[i].C_w, self.references[i].R_wc, pose, s)
            for i, pose, s in zip(ref_indices, poses, scores, strict=True)
        ]

    def structure(self, a: int, b: int) -> PairStructure | None:
        """Metric structure between references ``a`` and ``b`` (kept in :attr:`structures`)."""
        return self.structures.get(a, b)

    def _compute_structure(self, a: int, b: int) -> PairStructure | None:
        ra, rb = self.references[a], self.references[b]
        det = self.params.features
        if (det, a, b) not in self._ref_matches:
            self._ref_matches[(det, a, b)] = match_features(rb.features[det], ra.features[det])
        return reference_pair_structure(
            ra.features[det], ra.camera, ra.C_w, ra.R_wc, rb.features[det], rb.camera, rb.C_w,
            ref_a=a, ref_b=b, estimator=self.params.structure_pose, seed=self.params.seed,
            matches=self._ref_matches[(det, a, b)],
            points_a=self.reference_points(a), points_b=self.reference_points(b),
        )

    def prepare_structures(self, progress: Progress | None = None) -> int:
        """Compute in advance the structures queries pose against: each reference with its
        ``params.structure_neighbours`` most similar others by the index, every pair without one
        (fewer than ``params.index_min_references``); returns how many were computed (those in
        :attr:`structures` already are kept). A database step: the survey file keeps them."""
        n, wanted = len(self.references), self.params.structure_neighbours
        if wanted <= 0:
            pairs = []
        elif self._index is not None:
            pairs = covisible_pairs(self._index, [f.descriptors for f in self._ref_retrieval], wanted)
        else:
            pairs = [(a, b) for a in range(n) for b in range(n) if a != b]
        return self.structures.prepare(pairs, progress)

    def pnp_for_pair(
        self,
        query_feats: Features,
        camera: CameraModel,
        pa: PairEvidence,
        pb: PairEvidence,
        query_points: np.ndarray | None = None,
    ) -> PnPPose | None:
        """6-DoF query pose by PnP against the metric structure of references ``pa``, ``pb``.

        The anchor is the reference with more verified query inliers (``score``: its matches are
        the more trustworthy 2D–2D links to the triangulated points), known before any pair pose.
        """
        if pb.score > pa.score:
            pa, pb = pb, pa
        if len(pa.pose.matches) == 0 or pa.ref_id == pb.ref_id:
            return None
        s = self.structure(int(pa.ref_id), int(pb.ref_id))  # type: ignore[call-overload]
        if s is None:
            return None
        return pnp_pose(query_feats, camera, pa.pose.matches, s, pa.C_w, pa.R_wc,
                        seed=self.params.seed, query_points=query_points)

    def pnp_estimates(
        self,
        query_feats: Features,
        camera: CameraModel,
        pairs: Sequence[PairEvidence],
        query_points: np.ndarray | None = None,
    ) -> list[PnPPose]:
        """:meth:`pnp_for_pair` over every pair of retrieved references (successes only)."""
        out = []
        for i in range(len(pairs)):
            for j in range(i + 1, len(pairs)):
                est = self.pnp_for_pair(query_feats, camera, pairs[i], pairs[j], query_points)
                if est is not None:
                    out.append(est)
        return out

    # ---------------------------------------------------------------- public API

    def localize(
        self,
        image: np.ndarray,
        camera: CameraModel,
        prior_R_wc: np.ndarray | None = None,
        name: str = "query",
        exclude: Collection[object] | None = None,
    ) -> LocalizationResult:
        """Localize one query image with the default method (see :meth:`localize_all`)."""
        return self.localize_all(
            image, camera, prior_R_wc, name, methods=(self.params.method,), exclude=exclude
        )[self.params.method]

    def localize_all(
        self,
        image: np.ndarray,
        camera: CameraModel,
        prior_R_wc: np.ndarray | None = None,
        name: str = "query",
        methods: Sequence[str] = METHODS,
        exclude: Collection[object] | None = None,
    ) -> dict[str, LocalizationResult]:
        """Localize one query image with several methods sharing one retrieval and one set of poses.

        Parameters
        ----------
        image:
            ``(H, W)`` or ``(H, W, 3)`` uint8 query image.
        camera:
            Its intrinsics.
        prior_R_wc:
            Optional ``(3, 3)`` attitude from the query's phone (used by ``fused``); NaN is ignored.
        name:
            Reported as ``query``.
        methods:
            Which methods to run.
        exclude:
            :attr:`ReferenceView.id` values not to retrieve (leave-one-out: the query's own
            captures); ``None`` or empty retrieves from every reference.

        Returns
        -------
        dict
            Method name → :class:`LocalizationResult`; failures have ``position None`` and ``error``.
        """
        methods = [canonical_method(m) for m in methods]
        if prior_R_wc is not None:
            prior_R_wc = np.asarray(prior_R_wc, float)
            if prior_R_wc.shape != (3, 3) or not np.isfinite(prior_R_wc).all():
                prior_R_wc = None
        t0 = time.perf_counter()
        timings: dict[str, float] = {}
        try:
            feats = self.query_features(image)
        except UserInputError as error:
            return {m: failure_result(name, m, f"bad query image: {error}", timings) for m in methods}
        timings["features"] = 1000 * (time.perf_counter() - t0)
        qf = feats[self.params.features]
        if len(feats[self.params.retrieval_features]) < 8 or len(qf) < 8:
            timings["total"] = 1000 * (time.perf_counter() - t0)
            return {
                m: failure_result(name, m, "too few features in the query image (no texture?)", timings)
                for m in methods
            }

        t1 = time.perf_counter()
        hits = self.retrieve(feats, exclude=exclude, prior_R_wc=prior_R_wc)
        timings["retrieval"] = 1000 * (time.perf_counter() - t1)
        if not hits:
            timings["total"] = 1000 * (time.perf_counter() - t0)
            return {m: failure_result(name, m, "no similar reference image found", timings) for m in methods}

        t2 = time.perf_counter()
        # The query's keypoints undistorted once for all its pairs and the PnP.
        q_points = normalized_points(qf.keypoints, camera)
        refs, scores, verified = [h[0] for h in hits], [h[1] for h in hits], [h[3] for h in hits]
        matches = [self._pose_matches(qf, i, m) for i, _, m, _ in hits]
        # PnP needs the pairs' matches, not their poses: when its structures agree, fused is
        # decided (fusion.conclusive_pnp) and the pair poses, a third of a query, are skipped.
        unposed = [not_posed(m, v, self.params.pose) for m, v in zip(matches, verified, strict=True)]
        pairs = self.evidence(refs, unposed, scores)
        pnp = (self.pnp_estimates(qf, camera, pairs[: self.params.pnp_references], q_points)
               if self.params.use_pnp and "fused" in methods else None)
        if not (self.params.pnp_first and methods == ["fused"]
                and conclusive_pnp(pnp, pairs, prior_R_wc, self.params.solver_params()) is not None):
            poses = [self.pair_pose(qf, camera, i, m, q_points, v)
                     for i, m, v in zip(refs, matches, verified, strict=True)]
            pairs = self.evidence(refs, poses, scores)
        timings["pose"] = 1000 * (time.perf_counter() - t2)

        return self._solve_all(name, methods, pairs, prior_R_wc, pnp, timings)

    def _pose_matches(self, query_feats: Features, ref_index: int, matches: np.ndarray | None) -> np.ndarray:
        """The retrieval's matches of a hit, or (its detector differs) those of the pose features."""
        if matches is not None:
            return matches
        return match_features(query_feats, self.references[ref_index].features[self.params.features])

    def _solve_all(
        self,
        name: str,
        methods: Sequence[str],
        pairs: list[PairEvidence],
        prior_R_wc: np.ndarray | None,
        pnp: list[PnPPose] | None,
        timings: dict[str, float],
    ) -> dict[str, LocalizationResult]:
        """Every method on one set of pair evidence; the paper's take the first k, ``fused`` all."""
        out = {}
        solver = self.params.solver_params()
        for m in methods:
            evidence = pairs if m == "fused" else pairs[: self.params.k]
            res = solve(m, evidence, prior_R_wc, solver, pnp)
            t = dict(timings, solve=res.solve_ms)
            t["total"] = timings["features"] + timings["retrieval"] + timings["pose"] + res.solve_ms
            ids = [self.references[int(p.ref_id)].id for p in evidence]  # type: ignore[call-overload]
            out[m] = to_localization_result(name, res, evidence, t, ids=ids, raw=solver.paper_poses)
        return out
