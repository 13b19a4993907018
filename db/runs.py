"""Localization / evaluation / coverage runs and their per-query results."""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

from db.core import SurveyBase, _json, decode_json, utc_now
from db.models import (
    ResultRow,
)
from surveyor import __version__


class RunsMixin(SurveyBase):
    """Stored runs."""

    # -- localization runs -----------------------------------------------------------------------
    def add_run(self, kind: str, params: Mapping, results: Iterable[ResultRow] = (),
                summary: Mapping | None = None) -> int:
        """Store a localization/evaluation/coverage run and its per-query results in one transaction.

        Errors (``error_3d``/``error_2d``, metres) are computed from ``estimate`` and ``truth``.
        """
        with self.transaction():
            run_id = self._insert("runs", {
                "kind": kind, "created_at": utc_now(), "program_version": __version__,
                "params": _json(dict(params)), "summary": _json(dict(summary or {})),
            })
            rows = []
            for r in results:
                est = None if r.estimate is None else np.asarray(r.estimate, float)
                truth = None if r.truth is None else np.asarray(r.truth, float)
                e3 = e2 = None
                if est is not None and truth is not None:
                    e3 = float(np.linalg.norm(est - truth))
                    e2 = float(np.linalg.norm(est[:2] - truth[:2]))
                rows.append((run_id, r.query, r.capture_id, r.method,
                             *(est.tolist() if est is not None else (None,) * 3),
                             *(truth.tolist() if truth is not None else (None,) * 3),
                             e3, e2, r.error, _json(dict(r.timings_ms)), _json(dict(r.data))))
            self.conn.executemany(
                "INSERT INTO results(run_id, query, capture_id, method, x, y, z, truth_x, truth_y, "
                "truth_z, error_3d, error_2d, error, timings, data) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", rows)
        return int(run_id)

    def runs(self, kind: str | None = None) -> list[dict]:
        where, params = ("WHERE kind=?", (kind,)) if kind else ("", ())
        rows = self._rows(f"SELECT * FROM runs {where} ORDER BY id", params)
        for r in rows:
            r["params"] = decode_json(r["params"], f"run {r['id']}: params", self.path)
            r["summary"] = decode_json(r["summary"], f"run {r['id']}: summary", self.path)
        return rows

    def results(self, run_id: int) -> list[dict]:
        rows = self._rows("SELECT * FROM results WHERE run_id=? ORDER BY id", (run_id,))
        for r in rows:
            r["timings"] = decode_json(r["timings"], f"result {r['id']}: timings", self.path)
            r["data"] = decode_json(r["data"], f"result {r['id']}: data", self.path)
        return rows

    def latest_run(self, kind: str) -> tuple[dict, list[dict]] | None:
        """The newest stored run of ``kind`` (e.g. ``"localizability"``, ``"coverage"``) and its
        result rows, or ``None``: what a front end shows again after a restart."""
        run_id = self._scalar("SELECT max(id) FROM runs WHERE kind=?", (kind,))
        if run_id is None:
            return None
        (run,) = [r for r in self.runs(kind) if r["id"] == run_id]
        return run, self.results(int(run_id))
