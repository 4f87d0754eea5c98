"""Image bytes: JPEG, PNG or WebP for HxWx3 uint8 RGB, 16-bit PNG for HxW uint16 depth (millimetres).

Encoding is deterministic: the same array and settings always give the same bytes, so shards hash stably.
"""
from __future__ import annotations

import cv2
import numpy as np

CODECS = ("jpeg", "png", "webp")
PNG_COMPRESSION = 3  # zlib level; on rendered faces ~2x faster than 6 and ~30x than 9, files ~20 % larger
_EXTENSIONS = {"jpeg": ".jpg", "png": ".png", "webp": ".webp"}
_QUALITY_FLAGS = {"jpeg": cv2.IMWRITE_JPEG_QUALITY, "webp": cv2.IMWRITE_WEBP_QUALITY}


def encode_image(image: np.ndarray, codec: str, quality: int | None = None) -> bytes:
    """(H, W, 3) uint8 RGB -> bytes in ``codec``; (H, W) uint16 (depth in mm) -> 16-bit greyscale PNG.

    ``quality`` 1-100 is needed by "jpeg" and "webp" (a recipe's ``images.quality``); PNG is lossless and takes
    none.
    """
    if codec not in CODECS:
        raise ValueError(f"codec must be one of {CODECS}, got {codec!r}")
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8:
        pixels = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    elif image.ndim == 2 and image.dtype == np.uint16:
        if codec != "png":
            raise ValueError(f"uint16 images need codec 'png' ({codec} has no 16-bit mode)")
        pixels = np.ascontiguousarray(image)
    else:
        raise ValueError(f"expected (H, W, 3) uint8 RGB or (H, W) uint16, got {image.shape} {image.dtype}")
    ok, buffer = cv2.imencode(_EXTENSIONS[codec], pixels, _params(codec, quality))
    if not ok:
        raise ValueError(f"OpenCV could not encode a {image.shape} image as {codec}")
    return buffer.tobytes()


def decode_image(data: bytes) -> np.ndarray:
    """Image bytes -> (H, W, 3) uint8 RGB, or (H, W) uint16 for a 16-bit greyscale PNG."""
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ValueError("bytes are not an image OpenCV can decode")
    if image.ndim == 2 and image.dtype == np.uint16:
        return image
    if image.dtype != np.uint8:
        raise ValueError(f"expected an 8-bit image or a 16-bit greyscale PNG, got {image.dtype}")
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    return cv2.cvtColor(image, cv2.COLOR_BGRA2RGB if image.shape[2] == 4 else cv2.COLOR_BGR2RGB)


# PNG row filters cost 2/3 of the encode time of our smooth colormapped depth for ~15% smaller files;
# the option exists from OpenCV 4.10 on.
_PNG_NO_FILTER = [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE] if hasattr(cv2, "IMWRITE_PNG_FILTER") else []


def _params(codec: str, quality: int | None) -> list[int]:
    if codec == "png":
        if quality is not None:
            raise ValueError("png is lossless and takes no quality")
        return [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION, *_PNG_NO_FILTER]
    if isinstance(quality, bool) or not isinstance(quality, (int, np.integer)) or not 1 <= quality <= 100:
        raise ValueError(f"{codec} quality must be an integer 1-100, got {quality!r}")
    return [_QUALITY_FLAGS[codec], int(quality)]
