"""Files: atomic writes (a reader sees the old file or the new one, never half of one), names that
become paths only through :func:`safe_path_component`, and reading an image file with one clear
error for a person.

The pattern is the usual one (labelme, DESIGN.md "user data written atomically"): write a
temporary file in the destination's folder (same file system, so the rename is atomic), then
:func:`os.replace` it onto the destination; on any error the temporary file is removed and the
destination is left untouched. Pure Python, no Qt.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np

from surveyor.errors import UserInputError

#: Longest file name most file systems accept (ext4, APFS, NTFS: 255 bytes/units).
MAX_NAME_BYTES = 255

_BIDI_CONTROLS = frozenset("\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069")


def safe_path_component(name: str, what: str = "capture name") -> str:
    """Return ``name`` if it is safe as ONE file name inside a chosen folder; refuse it otherwise.

    Every name taken from a survey or an imported file (capture names, image columns) becomes a
    path only through this check, so a hostile name cannot write outside the target folder.

    Raises
    ------
    UserInputError
        ``name`` is empty, ``.``/``..``, absolute, contains a path separator (``/`` or ``\\``), a
        drive colon, a control character (NUL, ESC, newline, C1), a bidirectional override, bytes
        that are not UTF-8, or is longer than :data:`MAX_NAME_BYTES`. The message names it (escaped).
    """
    reason = _unsafe_reason(name)
    if reason:
        raise UserInputError(f"{what} {name!r}: {reason}; refused (it must be a plain file name)")
    return name


def _unsafe_reason(name: str) -> str | None:
    if not isinstance(name, str) or not name.strip():
        return "empty"
    if name in (".", "..") or set(name) == {"."}:
        return "a folder reference"
    if "/" in name or "\\" in name:
        return "contains a path separator"
    if ":" in name:
        return "contains a colon (a drive or stream on Windows)"
    if any(ord(c) < 32 or 127 <= ord(c) < 160 for c in name):
        return "contains a control character"
    if any(c in _BIDI_CONTROLS for c in name):
        return "contains a bidirectional text override"
    try:
        encoded = name.encode("utf-8")
    except UnicodeEncodeError:
        return "is not valid UTF-8"
    if len(encoded) > MAX_NAME_BYTES:
        return f"longer than {MAX_NAME_BYTES} bytes"
    return None


def _create_temporary(path: Path, suffix: str) -> Path:
    # os.open with mode 0o666 lets the kernel apply the umask, so the result has the permissions
    # of a normally created user file (mkstemp would make it private to the owner).
    for _ in range(100):
        tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}{suffix}")
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        return tmp
    raise FileExistsError(f"no free temporary name beside {path}")


@contextmanager
def replacing(path: str | os.PathLike[str], suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a new empty temporary file beside ``path``; it replaces ``path`` when the block succeeds.

    For writers that need a file name (``cv2.FileStorage``, ``cv2.imwrite``, SQLite): write the
    yielded path inside the ``with`` block. If the block raises, the temporary file is deleted
    and ``path`` is unchanged.

    Parameters
    ----------
    path:
        The destination; its folder must exist (``FileNotFoundError`` otherwise).
    suffix:
        End of the temporary name, e.g. ``".yaml"`` for writers that choose the format by it.
    """
    path = Path(path)
    tmp = _create_temporary(path, suffix)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; return ``path`` as a :class:`Path`."""
    with replacing(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text_atomic(path: str | os.PathLike[str], text: str, encoding: str = "utf-8",
                      newline: str | None = None) -> Path:
    """Write ``text`` to ``path`` atomically; ``newline`` as in :func:`open` (``""``: no translation)."""
    with replacing(path) as tmp, open(tmp, "w", encoding=encoding, newline=newline) as handle:
        handle.write(text)
    return Path(path)


def read_image(path: str | os.PathLike[str], name: str | None = None, *, gray: bool = False) -> np.ndarray:
    """Decode an image file: BGR ``(H, W, 3)`` uint8, or ``(H, W)`` grey with ``gray=True``.

    Raises
    ------
    UserInputError
        ``"<name>: no such image file"``, ``"<name>: cannot read (…)"`` or
        ``"<name>: not a readable image (it does not decode)"``; ``name`` defaults to the path.
    """
    name = name or str(path)
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except FileNotFoundError:
        raise UserInputError(f"{name}: no such image file") from None
    except OSError as error:
        raise UserInputError(f"{name}: cannot read ({error.strerror or error})") from None
    flags = cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_COLOR
    image = cv2.imdecode(data, flags) if data.size else None
    if image is None:
        raise UserInputError(f"{name}: not a readable image (it does not decode)")
    return image
