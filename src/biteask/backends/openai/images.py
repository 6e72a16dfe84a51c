"""Plate images as the API takes them: base64 data URLs, upright, within the size caps."""

from __future__ import annotations

import base64
import hashlib
import io
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from biteask.errors import BiteaskInputError

if TYPE_CHECKING:
    from PIL.Image import Image as PILImage

#: Longest image side sent to the API, in pixels (OpenAI scales larger images down anyway).
MAX_IMAGE_SIDE = 2048
#: Largest encoded image sent, in bytes (OpenAI's limit per image is 20 MB).
MAX_IMAGE_BYTES = 20 * 1024 * 1024
#: The EXIF tag that says how a camera held the picture (1: upright).
EXIF_ORIENTATION = 0x0112


@dataclass(frozen=True, slots=True)
class EncodedImage:
    """An image ready to send: data URL, digest of the file bytes, and what was done to it.

    ``size`` is the size sent; ``reencoded`` is False when the file's own bytes
    are sent; ``rotated`` is True when the pixels were turned upright by the
    file's EXIF orientation.
    """

    url: str
    sha256: str
    size: tuple[int, int]
    reencoded: bool
    rotated: bool = False


def encode_image(
    path: Path, max_side: int = MAX_IMAGE_SIDE, max_bytes: int = MAX_IMAGE_BYTES
) -> EncodedImage:
    """Read, check and encode an image as a data URL.

    PNG and JPEG files within the caps are sent byte for byte. Anything else
    (other formats, a longest side over ``max_side``, a file over
    ``max_bytes``, a photo whose EXIF orientation says it is stored sideways
    or upside down) is decoded, turned upright, scaled down to fit
    ``max_side``, and re-encoded as PNG (images with transparency) or JPEG
    (quality 90, lowered until it fits ``max_bytes``). Unreadable, truncated
    or non-image files raise :class:`~biteask.errors.BiteaskInputError`
    naming the file.
    """
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise BiteaskInputError(str(path), f"cannot read the image ({exc.strerror})") from None
    digest = hashlib.sha256(data).hexdigest()
    fmt, image, rotated = _decode(path, data)
    width, height = image.size
    if (
        fmt in ("PNG", "JPEG")
        and not rotated
        and max(width, height) <= max_side
        and len(data) <= max_bytes
    ):
        mime = "image/png" if fmt == "PNG" else "image/jpeg"
        return EncodedImage(_data_url(mime, data), digest, (width, height), False)
    mime, encoded, size = _reencode(path, image, max_side, max_bytes)
    return EncodedImage(_data_url(mime, encoded), digest, size, True, rotated)


def _decode(path: Path, data: bytes) -> tuple[str | None, PILImage, bool]:
    """The file's format, its pixels turned upright, and whether they were turned."""
    try:
        from PIL import Image, ImageOps, UnidentifiedImageError
    except ImportError:
        raise BiteaskInputError(
            str(path), "Pillow is needed to send images; run: pip install 'biteask[openai]'"
        ) from None
    try:
        with Image.open(io.BytesIO(data)) as probe:
            fmt = probe.format
            probe.load()  # decodes every pixel: catches truncated files
            orientation = probe.getexif().get(EXIF_ORIENTATION, 1)
            # A phone stores a portrait photo as landscape pixels plus an EXIF
            # tag; a server that ignores the tag would show the model a plate
            # on its side. Turn the pixels upright (and drop the tag) first.
            rotated = orientation not in (1, None)
            image = ImageOps.exif_transpose(probe) if rotated else probe.copy()
    except UnidentifiedImageError:
        raise BiteaskInputError(str(path), "is not an image Pillow can read") from None
    except (OSError, SyntaxError, ValueError) as exc:
        raise BiteaskInputError(str(path), f"is a damaged or truncated image ({exc})") from None
    return fmt, image, rotated


def _reencode(
    path: Path, image: PILImage, max_side: int, max_bytes: int
) -> tuple[str, bytes, tuple[int, int]]:
    """Scale ``image`` to fit ``max_side`` and encode it within ``max_bytes``."""
    from PIL import Image

    width, height = image.size
    scale = min(1.0, max_side / max(width, height))
    if scale < 1.0:
        size = (max(1, round(width * scale)), max(1, round(height * scale)))
        image = image.resize(size, Image.Resampling.LANCZOS)
    has_alpha = image.mode in ("RGBA", "LA") or "transparency" in image.info
    for quality in (90, 80, 70, 55, 40):
        out = io.BytesIO()
        if has_alpha and quality == 90:
            image.save(out, format="PNG", optimize=True)
            mime = "image/png"
        else:
            image.convert("RGB").save(out, format="JPEG", quality=quality)
            mime = "image/jpeg"
        if out.tell() <= max_bytes:
            return mime, out.getvalue(), image.size
    raise BiteaskInputError(str(path), f"does not fit {max_bytes} bytes even as a small JPEG")


def _data_url(mime: str, data: bytes) -> str:
    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"
