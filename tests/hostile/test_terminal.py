"""surveyor.terminal: survey text printed on a terminal cannot drive the terminal (issue 13 item 12)."""

from __future__ import annotations

import unicodedata

import pytest
from hypothesis import given
from hypothesis import strategies as st

from surveyor.terminal import for_terminal

HOSTILE = ["\x1b[2J", "\x1b]0;owned\x07", "\x9b31m", "\r\x1b[K", "a\u202eb", "\x00"]


@pytest.mark.parametrize("hostile", HOSTILE)
def test_escape_sequences_become_visible_text(hostile):
    shown = for_terminal(f"P{hostile}1")
    assert shown.isprintable() and shown.startswith("P") and shown.endswith("1")


def test_printable_text_is_unchanged():
    assert for_terminal("Corridor ü 3 — ✓") == "Corridor ü 3 — ✓"
    assert for_terminal(42) == "42"


@given(st.text())
def test_no_control_character_survives(text):
    shown = for_terminal(text)
    assert not any(unicodedata.category(c) in ("Cc", "Cs") for c in shown)
    assert all(c not in shown for c in "\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069")
    if all(unicodedata.category(c) not in ("Cc", "Cs") for c in text) and text.isprintable():
        assert shown == text
