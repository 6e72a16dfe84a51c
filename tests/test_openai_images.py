"""Images for the API: sent as is, resized to the cap, or rejected with the file named."""

from __future__ import annotations

import base64
import io
from pathlib import Path

import pytest
from PIL import Image

from biteask.backends.openai import MAX_IMAGE_SIDE, encode_image
from biteask.errors import BiteaskInputError
from openai_testkit import FLAIR, FLAIR_MISSING, make_png


def decoded(url: str) -> tuple[str, bytes]:
    head, data = url.split(",", 1)
    return head, base64.b64decode(data)


def test_a_small_png_is_sent_byte_for_byte(tmp_path: Path) -> None:
    path = make_png(tmp_path / "a.png", (40, 30))
    encoded = encode_image(path)
    head, data = decoded(encoded.url)
    assert head == "data:image/png;base64"
    assert data == path.read_bytes() and not encoded.reencoded and encoded.size == (40, 30)


def test_a_huge_image_is_resized_to_the_stated_cap(tmp_path: Path) -> None:
    path = make_png(tmp_path / "big.jpg", (4096, 1024), fmt="JPEG")
    encoded = encode_image(path)
    head, data = decoded(encoded.url)
    assert MAX_IMAGE_SIDE == 2048
    assert encoded.reencoded and encoded.size == (2048, 512)
    assert head == "data:image/jpeg;base64"
    assert Image.open(io.BytesIO(data)).size == (2048, 512)
    # The cache key uses the file's digest, not the re-encoded bytes.
    import hashlib

    assert encoded.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()


def test_transparency_stays_png_and_other_formats_are_reencoded(tmp_path: Path) -> None:
    rgba = encode_image(make_png(tmp_path / "t.png", (3000, 100), mode="RGBA"), max_side=300)
    assert decoded(rgba.url)[0] == "data:image/png;base64" and rgba.size == (300, 10)
    bmp = encode_image(make_png(tmp_path / "p.bmp", (20, 20), fmt="BMP"))
    assert bmp.reencoded and decoded(bmp.url)[0] == "data:image/jpeg;base64"


def test_a_byte_cap_lowers_jpeg_quality_or_fails(tmp_path: Path) -> None:
    noisy = Image.effect_noise((600, 600), 80).convert("RGB")
    path = tmp_path / "noise.png"
    noisy.save(path)
    size = path.stat().st_size
    encoded = encode_image(path, max_bytes=size // 2)
    assert encoded.reencoded and len(decoded(encoded.url)[1]) <= size // 2
    with pytest.raises(BiteaskInputError) as info:
        encode_image(path, max_bytes=100)
    assert str(path) in str(info.value) and "does not fit 100 bytes" in str(info.value)


def test_truncated_non_image_and_missing_files_name_the_file(tmp_path: Path) -> None:
    good = make_png(tmp_path / "whole.png", (300, 300)).read_bytes()
    cut = tmp_path / "cut.png"
    cut.write_bytes(good[: len(good) // 2])
    text = tmp_path / "notes.png"
    text.write_text("this is not an image")
    cases = [
        (cut, "damaged or truncated"),
        (text, "is not an image"),
        (tmp_path / "gone.png", "cannot read the image"),
    ]
    for path, problem in cases:
        with pytest.raises(BiteaskInputError) as info:
            encode_image(path)
        assert info.value.where == str(path) and problem in info.value.problem


@pytest.mark.skipif(not FLAIR.is_dir(), reason=FLAIR_MISSING)
def test_flair_images_are_sent_unchanged() -> None:
    for path in sorted((FLAIR / "images").glob("*/*"))[:10]:
        encoded = encode_image(path)
        assert not encoded.reencoded and decoded(encoded.url)[1] == path.read_bytes()
