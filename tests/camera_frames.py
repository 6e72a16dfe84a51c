"""Camera frames for the loopback rosbridge server: a distinct small JPEG per index."""

from __future__ import annotations

import io

from PIL import Image

#: The camera topic of the shipped mapping (the feeding web app's CAMERA_FEED_TOPIC).
TOPIC = "/local/camera/color/image_raw/compressed"


def jpeg_frame(index: int) -> bytes:
    """A 32x24 JPEG whose colour (so whose bytes) depends on ``index``."""
    color = (index * 37 % 256, index * 91 % 256, 200)
    out = io.BytesIO()
    Image.new("RGB", (32, 24), color).save(out, format="JPEG")
    return out.getvalue()
