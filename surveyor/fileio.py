"""Files: atomic writes (a reader sees the old file or the new one, never half of one), names that
become paths only through :func:`safe_path_component`, and reading an image file with one clear
error for a person.

The pattern is the usual one (labelme, DESIGN.md "user data written atomically"): write a
temporary file in the destination's folder (same file system, so the rename is atomic), then
:func:`os.replace` it onto the destination; on any error the temporary file is removed and the
destination is left untouched. Pure Python, no Qt.
"""

from __future__ import annotations

import math
import os
import secrets
import threading
from collections.abc import Callable, Iterator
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


def safe_relative_path(name: str, what: str = "capture name") -> Path:
    """``name`` as a relative path of ``/``-separated components, each one passing
    :func:`safe_path_component` (COLMAP image names may sit in sub-folders: ``"cam1/0001.jpg"``)."""
    if not isinstance(name, str) or not name:
        raise UserInputError(f"{what} {name!r}: empty; refused (it must be a plain file name)")
    if name.startswith("/"):
        raise UserInputError(f"{what} {name!r}: an absolute path; refused (it must be a relative name)")
    return Path(*(safe_path_component(part, what) for part in name.split("/")))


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


def check_output_file(path: str | os.PathLike[str] | None) -> Path | None:
    """Refuse an output-file option before any work is done (so a run is never lost to a bad
    ``--json``/``--plot`` path): a folder, a missing folder, or no permission to write there.

    Returns the path (``None`` stays ``None``).
    """
    if path is None:
        return None
    path = Path(path)
    if path.is_dir():
        raise UserInputError(f"{path}: is a folder; give a file name")
    if not path.parent.is_dir():
        raise UserInputError(f"{path.parent}: no such folder")
    if (path.exists() and not os.access(path, os.W_OK)) or not os.access(path.parent, os.W_OK | os.X_OK):
        raise UserInputError(f"{path}: cannot be written (no permission)")
    return path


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


#: Default cap on the decoded size of an image (megapixels); ``SURVEYOR_MAX_IMAGE_MP`` overrides it.
#: 120 MP is a 12,000 × 10,000 floor plan (360 MB decoded as BGR); a header claiming more is refused
#: before a byte is decoded, so a small hostile file cannot make the decoder allocate gigabytes.
DEFAULT_MAX_IMAGE_MP = 120.0


def max_image_megapixels() -> float:
    """The decoded-size cap in megapixels: ``SURVEYOR_MAX_IMAGE_MP`` if set to a positive number."""
    try:
        value = float(os.environ.get("SURVEYOR_MAX_IMAGE_MP", DEFAULT_MAX_IMAGE_MP))
    except ValueError:
        return DEFAULT_MAX_IMAGE_MP
    return value if math.isfinite(value) and value > 0 else DEFAULT_MAX_IMAGE_MP


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    i = 2
    while i + 9 < len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        length = int.from_bytes(data[i + 2:i + 4], "big")
        # Start-of-frame markers (baseline, progressive, lossless…) carry height then width.
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            return int.from_bytes(data[i + 7:i + 9], "big"), int.from_bytes(data[i + 5:i + 7], "big")
        i += 2 + length
    return None


def image_header_size(data: bytes) -> tuple[int, int] | None:
    """``(width, height)`` an image's header claims (PNG, JPEG, BMP, WebP), read
    without decoding; ``None`` for other formats or a header too short to say."""
    if data.startswith(b"\x89PNG\r\n\x1a\n") and len(data) >= 24:
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if data.startswith(b"\xff\xd8"):
        return _jpeg_size(data)
    if data.startswith(b"BM") and len(data) >= 26:
        return abs(int.from_bytes(data[18:22], "little", signed=True)), abs(
            int.from_bytes(data[22:26], "little", signed=True))
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP" and len(data) >= 30:
        if data[12:16] == b"VP8X":
            return 1 + int.from_bytes(data[24:27], "little"), 1 + int.from_bytes(data[27:30], "little")
        if data[12:16] == b"VP8 ":
            width, height = (int.from_bytes(data[k:k + 2], "little") & 0x3FFF for k in (26, 28))
            return width, height
        if data[12:16] == b"VP8L":
            bits = int.from_bytes(data[21:25], "little")
            return (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
    return None


_STDERR_LOCK = threading.Lock()


@contextmanager
def quiet_native_stderr() -> Iterator[None]:
    """Silence what native libraries (libpng, libjpeg, libtiff, OpenCV) print on file descriptor 2
    while decoding (``libpng warning: iCCP…``), so a command's one-line error stands alone."""
    with _STDERR_LOCK:
        set_level: Callable[[int], object] = getattr(cv2, "setLogLevel", lambda level: None)
        previous_level: int | None = getattr(cv2, "getLogLevel", lambda: None)()
        if previous_level is not None:
            set_level(0)  # LOG_LEVEL_SILENT
        try:
            saved = os.dup(2)
        except OSError:
            saved = None
        try:
            if saved is not None:
                with open(os.devnull, "wb") as devnull:
                    os.dup2(devnull.fileno(), 2)
            yield
        finally:
            if saved is not None:
                os.dup2(saved, 2)
                os.close(saved)
            if previous_level is not None:
                set_level(previous_level)


def decode_image(data: bytes | np.ndarray, name: str, flags: int = cv2.IMREAD_COLOR) -> np.ndarray:
    """Decode encoded image bytes with one clear error: the decoded size is checked against
    :func:`max_image_megapixels` from the header first, and library warnings are silenced.

    Raises
    ------
    UserInputError
        ``"<name>: not a readable image (it does not decode)"`` or ``"<name>: image of W × H pixels
        (N MP) is larger than the M MP limit …"``.
    """
    raw = data.tobytes() if isinstance(data, np.ndarray) else bytes(data)
    size = image_header_size(raw[:65536])
    limit = max_image_megapixels()
    if size is not None and size[0] * size[1] > limit * 1e6:
        raise UserInputError(
            f"{name}: image of {size[0]} × {size[1]} pixels ({size[0] * size[1] / 1e6:.0f} MP) is larger "
            f"than the {limit:g} MP limit (SURVEYOR_MAX_IMAGE_MP raises it); not decoded")
    if size is not None and 0 in size:
        raise UserInputError(f"{name}: not a readable image (its header says {size[0]} × {size[1]} pixels)")
    array = np.frombuffer(raw, dtype=np.uint8)
    image = None
    if array.size:
        with quiet_native_stderr():
            try:
                image = cv2.imdecode(array, flags)
            except cv2.error:
                image = None
    if image is None or image.size == 0 or image.shape[0] * image.shape[1] > limit * 1e6:
        raise UserInputError(f"{name}: not a readable image (it does not decode)")
    return image


def read_image(path: str | os.PathLike[str], name: str | None = None, *, gray: bool = False) -> np.ndarray:
    """Decode an image file: BGR ``(H, W, 3)`` uint8, or ``(H, W)`` grey with ``gray=True``.

    Raises
    ------
    UserInputError
        ``"<name>: no such image file"``, ``"<name>: cannot read (…)"``, ``"<name>: not a readable
        image (it does not decode)"`` or the size cap of :func:`decode_image`; ``name`` defaults
        to the path.
    """
    name = name or str(path)
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except FileNotFoundError:
        raise UserInputError(f"{name}: no such image file") from None
    except IsADirectoryError:
        raise UserInputError(f"{name}: is a folder, not an image file") from None
    except OSError as error:
        raise UserInputError(f"{name}: cannot read ({error.strerror or type(error).__name__})") from None
    return decode_image(data, name, cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_COLOR)


def encode_jpeg(image: np.ndarray, quality: int = 95) -> bytes:
    """JPEG bytes of a BGR or grey uint8 image (``quality`` 0…100; 95 is what captures store)."""
    ok, buffer = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise UserInputError("the image could not be encoded as JPEG")
    return buffer.tobytes()
