"""Survey-wide settings (the solver's ``"localizer"`` parameters, …): JSON values by key, in the
``settings`` table, so ``db merge`` carries them."""

from __future__ import annotations

import json
import re

from db.core import _json, damaged
from db.sites import SitesMixin
from surveyor.survey.position import FloorReferences

# Before schema 5 the GUI stored a floor's reference planes as the setting "reference_planes:floorN";
# they are a table now, and this key keeps reading and writing them there.
_PLANES_KEY = re.compile(r"^reference_planes:floor(\d+)$")


class SettingsMixin(SitesMixin):
    """Survey-wide settings."""

    def set_setting(self, key: str, value) -> None:
        """Store a JSON-able survey-wide setting (e.g. ``"localizer"``: default solver parameters)."""
        planes = _PLANES_KEY.match(key)
        if planes:
            self.set_reference_planes(int(planes[1]), FloorReferences.from_dict(value))
            return
        with self.transaction():
            self.conn.execute("INSERT OR REPLACE INTO settings(key, value) VALUES (?, ?)",
                              (key, _json(value)))

    def setting(self, key: str, default=None):
        """A setting stored by :meth:`set_setting`, or ``default``."""
        planes = _PLANES_KEY.match(key)
        if planes:
            references = self.reference_planes(int(planes[1]))
            return default if references is None else references.to_dict()
        raw = self._scalar("SELECT value FROM settings WHERE key=?", (key,))
        if raw is None:
            return default
        try:
            return json.loads(raw)
        except ValueError:
            raise damaged(self.path, f"setting {key!r} is not valid JSON") from None

    def settings(self) -> dict[str, object]:
        """Every stored setting, decoded (a value that does not decode is named as damage)."""
        keys = [key for (key,) in self.conn.execute("SELECT key FROM settings ORDER BY key")]
        return {key: self.setting(key) for key in keys}
