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


def test_exif_orientation_is_applied_before_sending(tmp_path: Path) -> None:
    # A phone's portrait photo: stored as 40×20 landscape pixels (left half red,
    # right half blue) with EXIF orientation 6, "turn 90° clockwise to view".
    stored = Image.new("RGB", (40, 20), (255, 0, 0))
    stored.paste((0, 0, 255), (20, 0, 40, 20))
    exif = Image.Exif()
    exif[0x0112] = 6
    path = tmp_path / "portrait.jpg"
    stored.save(path, format="JPEG", exif=exif.tobytes(), quality=95)
    encoded = encode_image(path)
    head, data = decoded(encoded.url)
    sent = Image.open(io.BytesIO(data))
    assert encoded.rotated and encoded.reencoded and head == "data:image/jpeg;base64"
    # Upright: 20 wide, 40 tall; turned clockwise, the left (red) half is now on top.
    assert encoded.size == (20, 40) and sent.size == (20, 40)
    red, blue = sent.convert("RGB").getpixel((10, 8)), sent.convert("RGB").getpixel((10, 32))
    assert isinstance(red, tuple) and isinstance(blue, tuple)
    assert red[0] > 200 and red[2] < 60 and blue[2] > 200 and blue[0] < 60
    assert sent.getexif().get(0x0112, 1) == 1  # the tag is gone: nobody turns it twice
    # An upright photo with orientation 1 is still sent byte for byte.
    exif[0x0112] = 1
    upright = tmp_path / "upright.jpg"
    stored.save(upright, format="JPEG", exif=exif.tobytes())
    plain = encode_image(upright)
    assert not plain.rotated and decoded(plain.url)[1] == upright.read_bytes()


def test_the_server_is_sent_the_turned_image(tmp_path: Path) -> None:
    from biteask.backends.cache import ResponseCache
    from openai_testkit import backend, stub

    exif = Image.Exif()
    exif[0x0112] = 3  # upside down
    path = tmp_path / "flipped.jpg"
    Image.new("RGB", (30, 20), (10, 200, 10)).save(path, format="JPEG", exif=exif.tobytes())
    cache = ResponseCache(tmp_path / "c.sqlite")
    with stub() as server:
        b = backend(server, cache)
        b.detect(b.image(path), ["simulation/0"])
        sent = server.state.requests[0]["messages"][-1]["content"][1]["image_url"]["url"]
    # What went out is the turned image (no tag left), not the file's bytes.
    assert decoded(sent)[1] != path.read_bytes()
    assert Image.open(io.BytesIO(decoded(sent)[1])).getexif().get(0x0112, 1) == 1
    assert len(cache) == 1 and not b.meter.skipped
