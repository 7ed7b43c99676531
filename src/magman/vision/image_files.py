"""Reading image files so that a truncated or corrupt one is refused, not analysed.

OpenCV's decoders are forgiving: a JPEG cut short decodes with its missing rows filled grey (and a
warning on stderr), so a detector would happily report a ball position, or none, from half a
picture. :func:`read_image` therefore checks the file's own structure before decoding it:

* PNG: the signature, then every chunk's length and CRC-32 up to the closing ``IEND`` chunk
  (a cut file misses ``IEND`` or ends inside a chunk; a flipped byte fails a chunk's CRC);
* JPEG: the start-of-image marker, and the end-of-image marker ``FF D9`` as the last bytes
  (trailing zero padding allowed);
* BMP: the ``BM`` header's file size and the pixel data it announces lie within the file;
* TIFF and others: whatever OpenCV's decoder accepts (it refuses cut TIFF strips).

Then the image must decode to a non-empty 8-bit picture. Every refusal is one
:class:`~magman.errors.MagmanError` line naming the file and what is wrong.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from magman.errors import MagmanError

MAX_IMAGE_BYTES = 256 * 1024 * 1024
"""Largest image file read (a 4k camera frame as PNG is about 25 MB)."""

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _png_problem(data: bytes) -> str | None:
    offset = len(PNG_SIGNATURE)
    while True:
        if offset + 8 > len(data):
            return "truncated PNG (ends before its IEND chunk)"
        length, kind = struct.unpack_from(">I4s", data, offset)
        end = offset + 8 + length + 4
        if end > len(data):
            return f"truncated PNG (the {kind.decode('latin-1')!r} chunk is cut short)"
        (crc,) = struct.unpack_from(">I", data, end - 4)
        if zlib.crc32(data[offset + 4: end - 4]) != crc:
            return f"corrupt PNG (CRC of the {kind.decode('latin-1')!r} chunk at byte {offset} does not match)"
        if kind == b"IEND":
            return None
        offset = end


def _bmp_problem(data: bytes) -> str | None:
    if len(data) < 54:
        return "truncated BMP (no complete header)"
    size, = struct.unpack_from("<I", data, 2)
    pixels, = struct.unpack_from("<I", data, 10)
    width, height, _, bits = struct.unpack_from("<iiHH", data, 18)
    row = ((abs(width) * bits + 31) // 32) * 4
    if size > len(data) or pixels + row * abs(height) > len(data):
        return f"truncated BMP ({len(data)} bytes, its header announces {max(size, pixels + row * abs(height))})"
    return None


def image_problem(data: bytes) -> str | None:
    """Why these bytes are not a complete image file (None if the structure checks pass)."""
    if not data:
        return "empty file"
    if data.startswith(PNG_SIGNATURE):
        return _png_problem(data)
    if data.startswith(b"\xff\xd8"):
        if not data.rstrip(b"\x00").endswith(b"\xff\xd9"):
            return "truncated JPEG (no end-of-image marker)"
        return None
    if data.startswith(b"BM"):
        return _bmp_problem(data)
    return None


def decode_image(data: bytes, source: str) -> NDArray[np.uint8]:
    """A BGR uint8 image from the bytes of an image file, refused (MagmanError) if truncated or corrupt."""
    import cv2

    problem = image_problem(data)
    if problem is not None:
        raise MagmanError(f"{source}: {problem}; not analysed")
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if image is None or image.size == 0:
        raise MagmanError(f"{source}: not a readable image (corrupt or an unknown format)")
    return image


def read_image(path: str | Path) -> NDArray[np.uint8]:
    """Read an image file (BGR uint8), refusing a missing, oversized, truncated or corrupt one."""
    path = Path(path)
    if not path.is_file():
        raise MagmanError(f"{path}: no such image")
    size = path.stat().st_size
    if size > MAX_IMAGE_BYTES:
        raise MagmanError(f"{path}: {size} bytes, larger than {MAX_IMAGE_BYTES} for an image")
    try:
        data = path.read_bytes()
    except OSError as error:
        raise MagmanError(f"{path}: cannot be read ({error.strerror or error})") from None
    return decode_image(data, str(path))
