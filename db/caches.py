"""The feature cache per capture and detector, and opaque caches (retrieval index)."""

from __future__ import annotations

from db.core import SurveyBase, utc_now


class CachesMixin(SurveyBase):
    """Cached features and opaque cache entries."""

    # -- feature cache and opaque caches ---------------------------------------------------------
    def put_features(self, capture_id: int, detector: str, data: bytes, count: int = -1) -> None:
        """Cache serialised features (``Features.to_bytes()``) of a capture for one detector."""
        with self.transaction():
            self.conn.execute(
                "INSERT OR REPLACE INTO features(capture_id, detector, count, created_at, data) "
                "VALUES (?, ?, ?, ?, ?)", (capture_id, detector, int(count), utc_now(), data))

    def features(self, capture_id: int, detector: str) -> bytes | None:
        data = self._scalar("SELECT data FROM features WHERE capture_id=? AND detector=?",
                            (capture_id, detector))
        return None if data is None else bytes(data)

    def features_of(self, capture_id: int) -> dict[str, bytes]:
        """Detector → cached feature bytes of one capture."""
        return {detector: bytes(data) for detector, data in self.conn.execute(
            "SELECT detector, data FROM features WHERE capture_id=?", (capture_id,))}

    def features_for(self, detector: str) -> dict[int, bytes]:
        """Capture id → cached feature bytes for ``detector`` (one query)."""
        return {cid: bytes(data) for cid, data in self.conn.execute(
            "SELECT capture_id, data FROM features WHERE detector=?", (detector,))}

    def put_cache(self, key: str, data: bytes) -> None:
        """Store an opaque cache entry (e.g. a serialised retrieval index)."""
        with self.transaction():
            self.conn.execute("INSERT OR REPLACE INTO caches(key, created_at, data) VALUES (?, ?, ?)",
                              (key, utc_now(), data))

    def cache(self, key: str) -> bytes | None:
        data = self._scalar("SELECT data FROM caches WHERE key=?", (key,))
        return None if data is None else bytes(data)

    def cache_keys(self, prefix: str = "") -> list[str]:
        """Keys of the opaque cache entries starting with ``prefix`` (no data read)."""
        return [key for (key,) in self.conn.execute(
            "SELECT key FROM caches WHERE substr(key, 1, ?) = ? ORDER BY key", (len(prefix), prefix))]

    def delete_cache(self, key: str) -> None:
        """Remove one opaque cache entry (nothing happens when there is none)."""
        with self.transaction():
            self.conn.execute("DELETE FROM caches WHERE key=?", (key,))
