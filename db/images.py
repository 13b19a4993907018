"""The deduplicated image store: encoded bytes by SHA-256, decoded on demand, and thumbnails."""

from __future__ import annotations

import cv2
import numpy as np

from db.core import SurveyBase, damaged, probe_image, sha256_hex
from surveyor.fileio import decode_image

#: Longest side of a stored thumbnail (px): the GUI's capture lists and the report draw these.
THUMBNAIL_SIDE = 160


class ImagesMixin(SurveyBase):
    """Stored images and their thumbnails."""

    def _add_image(self, data: bytes, name: str, probed: tuple[str, int, int] | None = None,
                   digest: str | None = None) -> int:
        """Store encoded image bytes (deduplicated by SHA-256); returns the ``images`` row id.

        ``probed`` (from :func:`probe_image`) and ``digest`` may be computed by the caller before
        its transaction, so the write lock is not held while an image decodes.
        """
        digest = digest or sha256_hex(data)
        existing = self._scalar("SELECT id FROM images WHERE sha256=? AND size_bytes=?", (digest, len(data)))
        if existing is not None:
            return int(existing)
        fmt, width, height = probed or probe_image(data, name)
        image_id = self._insert("images", {
            "sha256": digest, "format": fmt, "width": width, "height": height, "size_bytes": len(data),
        })
        self.conn.execute("INSERT INTO image_data(image_id, data) VALUES (?, ?)", (image_id, data))
        return image_id

    def image_bytes(self, capture_id: int) -> bytes:
        """The original encoded bytes of a capture's image."""
        row = self.conn.execute(
            "SELECT c.name, d.data FROM captures c LEFT JOIN image_data d ON d.image_id = c.image_id "
            "WHERE c.id=?", (capture_id,)).fetchone()
        if row is None:
            raise KeyError(f"no capture {capture_id}")
        if not isinstance(row[1], bytes):
            raise damaged(self.path, f"capture {capture_id} ({row[0]!r}): its image bytes are missing")
        return row[1]

    def image(self, capture_id: int, flags: int = cv2.IMREAD_COLOR) -> np.ndarray:
        """A capture's image decoded by OpenCV (BGR by default; one clear line if it does not decode)."""
        return decode_image(self.image_bytes(capture_id), f"capture {capture_id}", flags)


    def thumbnail(self, capture_id: int, max_side: int = THUMBNAIL_SIDE) -> bytes:
        """A JPEG of the capture's image at most ``max_side`` px on its longer side.

        Made once and stored with the survey (``thumbnails``), so lists of hundreds of captures
        never decode full images again; on a read-only survey it is made but not stored.
        """
        row = self.conn.execute(
            "SELECT c.image_id, t.max_side, t.data FROM captures c LEFT JOIN thumbnails t "
            "ON t.image_id = c.image_id WHERE c.id=?", (capture_id,)).fetchone()
        if row is None:
            raise KeyError(f"no capture {capture_id}")
        image_id, stored_side, data = row
        if data is not None and stored_side == max_side:
            return bytes(data)
        image = decode_image(self.image_bytes(capture_id), f"capture {capture_id}")
        scale = min(1.0, max_side / max(image.shape[:2]))
        if scale < 1:
            image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes()
        if not self.readonly:
            with self.transaction():
                self.conn.execute(
                    "INSERT OR REPLACE INTO thumbnails(image_id, max_side, data) VALUES (?, ?, ?)",
                    (image_id, int(max_side), encoded))
        return encoded
