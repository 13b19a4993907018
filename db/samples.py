"""Sensor samples: logged around a shot or during a logging session."""

from __future__ import annotations

from collections.abc import Iterable

from db.core import SurveyBase
from surveyor.devices.base import SensorSample


class SamplesMixin(SurveyBase):
    """Raw sensor samples."""

    # -- sensor samples --------------------------------------------------------------------------
    def _insert_samples(self, samples: Iterable[SensorSample], capture_id: int | None, session: str) -> None:
        self.conn.executemany(
            "INSERT INTO sensor_samples(capture_id, session, sensor, t, x, y, z, source) "
            "VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            [(capture_id, session, s.sensor, float(s.t), s.x, s.y, s.z, s.source) for s in samples],
        )

    def add_sensor_samples(self, samples: Iterable[SensorSample], *, session: str = "",
                           capture_id: int | None = None) -> None:
        """Append a batch of logged samples (the Sensors tab's log) in one transaction."""
        with self.transaction():
            self._insert_samples(samples, capture_id, session)

    def sensor_samples(self, *, capture_id: int | None = None, session: str | None = None,
                       sensor: str | None = None) -> list[SensorSample]:
        """Samples of one capture or one logging session (optionally one sensor), by time."""
        clauses, params = [], []
        for column, value in (("capture_id", capture_id), ("session", session), ("sensor", sensor)):
            if value is not None:
                clauses.append(f"{column}=?")
                params.append(value)
        where = "WHERE " + " AND ".join(clauses) if clauses else ""
        return [SensorSample(r[0], r[1], r[2], r[3], r[4], r[5]) for r in self.conn.execute(
            f"SELECT sensor, t, x, y, z, source FROM sensor_samples {where} ORDER BY t, id", params)]
