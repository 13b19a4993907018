"""The localization pipeline: query image → retrieval → pair poses → position.

This is the one entry point the CLI (``surveyor localize``/``evaluate``), the GUI, the demo and
the benchmarks use::

    refs = [ReferenceView(id, name, camera, R_wc, C_w, {"orb": feats}), ...]
    loc = Localizer(refs, LocalizerParams(k=3, method="ours"))
    result = loc.localize(image, camera, prior_R_wc=phone_R_wc)
    result.to_json()            # the `surveyor localize --json` object

:meth:`Localizer.localize_all` runs every method on one set of pair poses (pose work shared).
Bad input gives a :class:`~surveyor.errors.UserInputError` (bad references or parameters) or a
result with ``position = None`` and ``error`` (a query that cannot be localized).
"""

from __future__ import annotations

import math
import time
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field

import numpy as np

from surveyor.errors import UserInputError
from surveyor.geometry.attitude import yaw_pitch_roll
from surveyor.geometry.camera import CameraModel
from surveyor.geometry.features import (
    DEFAULT_MAX_FEATURES,
    DETECTORS,
    Features,
    extract_features,
    match_features,
)
from surveyor.geometry.methods import (
    DEFAULT_METHOD,
    METHODS,
    MethodResult,
    PairEvidence,
    SolverParams,
    solve,
)
from surveyor.geometry.relpose import (
    ESTIMATORS,
    PairStructure,
    PnPPose,
    RelativePose,
    estimate_relative_pose,
    normalized_points,
    pnp_pose,
    reference_pair_structure,
)
from surveyor.geometry.retrieval import RetrievalIndex, match_count_retrieval, verify_candidates
from surveyor.progress import Progress, report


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
        Detector for retrieval (ORB is cheap and good enough).
    pose:
        Essential-matrix estimator of the query–reference pairs: ``"usac"`` (default,
        USAC_DEFAULT: about 6× faster than RANSAC per pair, and on the paper protocol as
        accurate for `ours` and more accurate for the paper's line methods), or the paper's
        ``"ransac"``, ``"lmeds"``, ``"magsac"`` (what ``benchmarks.paper_protocol`` evaluates).
    structure_pose:
        Estimator of the reference–reference poses behind ``ours``' metric structure
        (internal to ``ours``; ``"usac"`` = USAC_ACCURATE, about 6× faster than RANSAC per pair).
    seed:
        Seed of every random step (retrieval vocabulary, RANSAC).
    max_features:
        Keypoints per query image (and what the benchmarks extract per reference). Brute-force
        matching is quadratic in it; with ORB's spread selection
        (:func:`~surveyor.geometry.features.extract_features`) 500 gave `ours` a lower paper-
        protocol error than 2000 strongest-first keypoints did, at a fraction of the cost.
    spread:
        ORB query keypoints spread over the image (``extract_features(..., spread=)``); the
        references' features should be extracted the same way.
    index_min_references:
        From this many references on, retrieval uses the visual-word index (plus geometric
        verification of a shortlist) instead of brute-force match counting.
    shortlist:
        Index candidates verified geometrically per query (at least ``k`` are; each one beyond
        ``k`` costs a full match; ``k + 1`` gives the verification one spare candidate).
    use_pnp:
        Let ``ours`` triangulate between retrieved references and run PnP.
    solver:
        :class:`~surveyor.geometry.methods.SolverParams` (``threshold_m`` overrides its own).
    """

    k: int = 3
    method: str = DEFAULT_METHOD
    threshold_m: float = 0.3
    features: str = "orb"
    retrieval_features: str = "orb"
    pose: str = "usac"
    structure_pose: str = "usac"
    seed: int = 0
    max_features: int = DEFAULT_MAX_FEATURES
    spread: bool = True
    index_min_references: int = 40
    shortlist: int = 4
    use_pnp: bool = True
    solver: SolverParams = field(default_factory=SolverParams)

    def validated(self) -> LocalizerParams:
        if isinstance(self.k, bool) or not isinstance(self.k, int) or self.k < 1:
            raise UserInputError(f"k must be a positive integer, got {self.k!r}")
        if self.method not in METHODS:
            raise UserInputError(f"unknown method {self.method!r}; choose one of {', '.join(METHODS)}")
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
        return self

    def solver_params(self) -> SolverParams:
        s = self.solver
        return SolverParams(**{**s.__dict__, "threshold_m": self.threshold_m})


@dataclass
class RetrievedReference:
    """One retrieved reference in a :class:`LocalizationResult`.

    ``id`` is the :attr:`ReferenceView.id` (e.g. the project file's capture id), ``index`` its
    position in the localizer's reference list.
    """

    id: object
    name: str
    score: float
    position: np.ndarray
    inliers: int
    used: bool
    pose_reason: str | None = None
    index: int = -1

    def to_json(self) -> dict:
        return {
            "id": _json_id(self.id),
            "name": self.name,
            "score": float(self.score),
            "position": [float(v) for v in self.position],
            "inliers": int(self.inliers),
            "used": bool(self.used),
            "pose_reason": self.pose_reason,
        }


@dataclass(frozen=True)
class PairLine:
    """The world line of one retrieved reference, for display (see :mod:`surveyor.geometry.lines`).

    Attributes
    ----------
    ref_id:
        The reference's :attr:`ReferenceView.id`.
    origin:
        ``(3,)`` reference centre, metres.
    direction:
        ``(3,)`` unit direction from the reference towards the query (world frame).
    weight:
        The pair's essential-matrix inliers (what ``ndis`` weights by).
    used:
        Whether the method used this line.
    residual_m:
        Distance of the estimate to the line (NaN without an estimate).
    """

    ref_id: object
    origin: np.ndarray
    direction: np.ndarray
    weight: float
    used: bool
    residual_m: float

    def to_json(self) -> dict:
        return {
            "id": _json_id(self.ref_id),
            "origin": [float(v) for v in self.origin],
            "direction": [float(v) for v in self.direction],
            "weight": float(self.weight),
            "used": bool(self.used),
            "residual_m": float(self.residual_m) if math.isfinite(self.residual_m) else None,
        }


def _json_id(value: object) -> int | str:
    return int(value) if isinstance(value, (int, np.integer)) else str(value)


@dataclass
class LocalizationResult:
    """The localization of one query image by one method.

    Attributes
    ----------
    query:
        Query name (file name).
    position:
        ``(3,)`` metres, or ``None`` with ``error`` set.
    R_wc:
        ``(3, 3)`` estimated query attitude, or ``None``.
    method, method_used:
        Requested and actually used method.
    retrieved:
        The retrieved references, best first.
    residual_m:
        RMS distance of ``position`` to the lines of the pairs used (NaN if none).
    quality, uncertainty_m, note:
        From :class:`~surveyor.geometry.methods.MethodResult`.
    timings_ms:
        ``features``, ``retrieval``, ``pose``, ``solve``, ``total``.
    error:
        Why the query could not be localized (``None`` on success).
    lines:
        The world line of every retrieved reference whose pair has a pose (:class:`PairLine`).
    """

    query: str
    position: np.ndarray | None
    R_wc: np.ndarray | None
    method: str
    method_used: str | None
    retrieved: list[RetrievedReference]
    residual_m: float
    quality: float
    uncertainty_m: float
    timings_ms: dict[str, float]
    error: str | None = None
    note: str = ""
    lines: list[PairLine] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.position is not None

    def to_json(self) -> dict:
        """The ``surveyor localize --json`` object (protocols/cli-json.md) plus extra fields."""

        def num(v: float) -> float | None:
            return float(v) if v is not None and math.isfinite(v) else None

        euler = None
        if self.R_wc is not None:
            yaw, pitch, roll = yaw_pitch_roll(self.R_wc)
            euler = {"yaw": math.degrees(yaw), "pitch": math.degrees(pitch), "roll": math.degrees(roll)}
        return {
            "query": self.query,
            "position": None if self.position is None else [float(v) for v in self.position],
            "rotation_wc": None if self.R_wc is None else [[float(v) for v in row] for row in self.R_wc],
            "method": self.method,
            "method_used": self.method_used,
            "retrieved": [r.to_json() for r in self.retrieved],
            "residual_m": num(self.residual_m),
            "timings_ms": {k: float(v) for k, v in self.timings_ms.items()},
            "error": self.error,
            "quality": num(self.quality),
            "uncertainty_m": num(self.uncertainty_m),
            "attitude_deg": euler,
            "note": self.note,
            "lines": [line.to_json() for line in self.lines],
        }


_STAGES = ("features", "retrieval", "pose", "solve", "total")


def _failure(
    query: str, method: str, error: str, timings: dict[str, float], retrieved=(), lines=()
) -> LocalizationResult:
    return LocalizationResult(
        query,
        None,
        None,
        method,
        None,
        list(retrieved),
        float("nan"),
        0.0,
        float("nan"),
        {s: timings.get(s, 0.0) for s in _STAGES},
        error=error,
        lines=list(lines),
    )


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
        whatever ``params.index_min_references`` says.

    The metric structure between two references (their relative pose and triangulated points)
    does not depend on the query: it is computed on first use and kept per ``(anchor, other)``
    pair for every later query, as are the references' undistorted keypoints.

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
        self._structures: dict[tuple[int, int], PairStructure | None] = {}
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
            self._index = RetrievalIndex.build(
                [r.features[self.params.retrieval_features].descriptors for r in self.references],
                detector=self.params.retrieval_features,
                # ~32 words per reference: enough to tell them apart, cheap to train.
                vocabulary_size=min(4096, 32 * len(self.references)),
                max_training_descriptors=50_000,
                rng=self.params.seed,
            )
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
        self, feats: dict[str, Features], k: int | None = None, exclude: Collection[object] | None = None
    ) -> list[tuple[int, float, np.ndarray | None]]:
        """Top-``k`` references ``(index, score, matches or None)``, best first.

        ``matches`` are (query, reference) pose-detector index pairs when retrieval already
        computed them (same detector for both steps), so the pose step can reuse them.
        ``exclude``: :attr:`ReferenceView.id` values never to retrieve (leave-one-out).
        """
        k = k or self.params.k
        rdet = self.params.retrieval_features
        q = feats[rdet]
        skip = {i for i, r in enumerate(self.references) if r.id in exclude} if exclude else set()
        if self._index is None:
            allowed = [i for i in range(len(self.references)) if i not in skip]
            if not allowed:
                return []
            descriptors = [self.references[i].features[rdet].descriptors for i in allowed]
            cands = match_count_retrieval(q.descriptors, descriptors, k, detector=rdet)
            return [(allowed[c.reference_index], c.score, None) for c in cands]
        want = max(self.params.shortlist, k)
        ranked = self._index.query(q.descriptors, want + len(skip))
        shortlist = [c for c in ranked if c.reference_index not in skip][:want]
        verified = verify_candidates(q, [r.features[rdet] for r in self.references], shortlist, k)
        same = rdet == self.params.features
        return [(v.reference_index, float(v.inliers), v.pairs if same else None) for v in verified]

    def pair_pose(
        self,
        query_feats: Features,
        camera: CameraModel,
        ref_index: int,
        matches: np.ndarray | None = None,
        query_points: np.ndarray | None = None,
    ) -> RelativePose:
        """Relative pose of the query w.r.t. reference ``ref_index`` (pose detector features).

        ``query_points``: optional normalised coordinates of all query keypoints
        (:func:`~surveyor.geometry.relpose.normalized_points`), shared by the query's pairs.
        """
        ref = self.references[ref_index]
        return estimate_relative_pose(
            query_feats,
            camera,
            ref.features[self.params.features],
            ref.camera,
            estimator=self.params.pose,
            seed=self.params.seed,
            matches=matches,
            query_points=query_points,
            ref_points=self.reference_points(ref_index),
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
        """Metric structure between references ``a`` and ``b`` (cached; query-independent)."""
        key = (a, b)
        if key not in self._structures:
            ra, rb = self.references[a], self.references[b]
            det = self.params.features
            if (det, a, b) not in self._ref_matches:
                self._ref_matches[(det, a, b)] = match_features(rb.features[det], ra.features[det])
            self._structures[key] = reference_pair_structure(
                ra.features[det],
                ra.camera,
                ra.C_w,
                ra.R_wc,
                rb.features[det],
                rb.camera,
                rb.C_w,
                ref_a=a,
                ref_b=b,
                estimator=self.params.structure_pose,
                seed=self.params.seed,
                matches=self._ref_matches[(det, a, b)],
                points_a=self.reference_points(a),
                points_b=self.reference_points(b),
            )
        return self._structures[key]

    def pnp_for_pair(
        self,
        query_feats: Features,
        camera: CameraModel,
        pa: PairEvidence,
        pb: PairEvidence,
        query_points: np.ndarray | None = None,
    ) -> PnPPose | None:
        """6-DoF query pose by PnP against the metric structure of references ``pa``, ``pb``.

        The anchor is the reference with more query inliers (its matches are the more
        trustworthy 2D–2D links to the triangulated points).
        """
        if pb.pose.inliers > pa.pose.inliers:
            pa, pb = pb, pa
        if len(pa.pose.matches) == 0 or pa.ref_id == pb.ref_id:
            return None
        s = self.structure(pa.ref_id, pb.ref_id)
        if s is None:
            return None
        return pnp_pose(
            query_feats,
            camera,
            pa.pose.matches,
            s,
            pa.C_w,
            pa.R_wc,
            seed=self.params.seed,
            query_points=query_points,
        )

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
            Optional ``(3, 3)`` attitude from the query's phone (used by ``ours``); NaN is ignored.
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
        for m in methods:
            if m not in METHODS:
                raise UserInputError(f"unknown method {m!r}; choose one of {', '.join(METHODS)}")
        if prior_R_wc is not None:
            prior_R_wc = np.asarray(prior_R_wc, float)
            if prior_R_wc.shape != (3, 3) or not np.isfinite(prior_R_wc).all():
                prior_R_wc = None
        t0 = time.perf_counter()
        timings: dict[str, float] = {}
        try:
            feats = self.query_features(image)
        except UserInputError as error:
            return {m: _failure(name, m, f"bad query image: {error}", timings) for m in methods}
        timings["features"] = 1000 * (time.perf_counter() - t0)
        qf = feats[self.params.features]
        if len(feats[self.params.retrieval_features]) < 8 or len(qf) < 8:
            timings["total"] = 1000 * (time.perf_counter() - t0)
            return {
                m: _failure(name, m, "too few features in the query image (no texture?)", timings)
                for m in methods
            }

        t1 = time.perf_counter()
        # Only pass `exclude` when there is one: subclasses may override retrieve(feats, k).
        hits = self.retrieve(feats, exclude=exclude) if exclude else self.retrieve(feats)
        timings["retrieval"] = 1000 * (time.perf_counter() - t1)
        if not hits:
            timings["total"] = 1000 * (time.perf_counter() - t0)
            return {m: _failure(name, m, "no similar reference image found", timings) for m in methods}

        t2 = time.perf_counter()
        # The query's keypoints undistorted once for all its pairs and the PnP.
        q_points = normalized_points(qf.keypoints, camera)
        poses = [self.pair_pose(qf, camera, i, matches, q_points) for i, _, matches in hits]
        pairs = self.evidence([h[0] for h in hits], poses, [h[1] for h in hits])
        use_pnp = self.params.use_pnp and "ours" in methods
        pnp = self.pnp_estimates(qf, camera, pairs, q_points) if use_pnp else None
        timings["pose"] = 1000 * (time.perf_counter() - t2)

        out = {}
        solver = self.params.solver_params()
        for m in methods:
            res = solve(m, pairs, prior_R_wc, solver, pnp)
            t = dict(timings, solve=res.solve_ms)
            t["total"] = timings["features"] + timings["retrieval"] + timings["pose"] + res.solve_ms
            out[m] = to_localization_result(
                name, res, pairs, t, ids=[self.references[p.ref_id].id for p in pairs], raw=solver.paper_poses
            )
        return out


def to_localization_result(
    name: str,
    res: MethodResult,
    pairs: Sequence[PairEvidence],
    timings: dict[str, float],
    ids: Sequence[object] | None = None,
    raw: bool = False,
) -> LocalizationResult:
    """Wrap a solver result with its pair evidence into a :class:`LocalizationResult`.

    ``ids`` are the references' :attr:`ReferenceView.id` (default: the pairs' ``ref_id``, i.e.
    the position in the localizer's list); ``raw``: the lines come from the unrefined poses
    (:attr:`SolverParams.paper_poses`) for the paper's methods.
    """
    ids = list(ids) if ids is not None else [p.ref_id for p in pairs]
    retrieved = [
        RetrievedReference(
            ref_id, p.name, p.score, p.C_w, p.pose.inliers, bool(u), p.pose.reason, index=int(p.ref_id)
        )
        for ref_id, p, u in zip(ids, pairs, res.used, strict=True)
    ]
    line_raw = raw and res.method != "ours"
    lines = []
    for ref_id, p, u, r in zip(ids, pairs, res.used, res.residuals_m, strict=True):
        if p.pose.usable:
            wl = p.line(weight=float(p.pose.inliers), raw=line_raw)
            lines.append(PairLine(ref_id, wl.origin, wl.direction, wl.weight, bool(u), float(r)))
    used_res = res.residuals_m[res.used & np.isfinite(res.residuals_m)]
    residual = float(np.sqrt(np.mean(used_res**2))) if used_res.size else float("nan")
    if res.position is None:
        return _failure(name, res.method, res.error or "not localized", timings, retrieved, lines)
    return LocalizationResult(
        name,
        res.position,
        res.R_wc,
        res.method,
        res.method_used,
        retrieved,
        residual,
        res.quality,
        res.uncertainty_m,
        {s: timings.get(s, 0.0) for s in _STAGES},
        note=res.note,
        lines=lines,
    )
