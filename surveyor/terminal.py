"""Text from a survey (labels, names, notes) made safe to print on a terminal.

A label typed in the GUI or imported from a CSV may hold terminal escape sequences (``ESC[2J``
clears the screen, ``ESC]0;…BEL`` sets the window title, some terminals answer queries by typing
into the shell). :func:`for_terminal` shows every control character as a visible escape instead.
Pure Python, no Qt.
"""

from __future__ import annotations

_BIDI = frozenset("\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069\u200e\u200f\u061c")


def _is_control(char: str) -> bool:
    code = ord(char)
    # C0, DEL and C1 (0x9b is a one-byte CSI on some terminals), bidi overrides that reorder the line,
    # and lone surrogates (undecodable bytes from surrogateescape, which would fail to print).
    return code < 32 or 127 <= code < 160 or char in _BIDI or 0xD800 <= code <= 0xDFFF


def for_terminal(text: object) -> str:
    """``str(text)`` with every control character replaced by its visible escape (``\\x1b``, ``\\n``).

    Printable text, including non-ASCII letters, is unchanged; the result never contains a
    character a terminal interprets.
    """
    text = str(text)
    if not any(_is_control(c) for c in text):
        return text
    return "".join(c.encode("unicode_escape", "backslashreplace").decode("ascii") if _is_control(c) else c
                   for c in text)
