"""Image codecs: RGB order, lossless PNG, 16-bit depth PNG, deterministic bytes, argument checks."""
import io

import numpy as np
import pytest
from PIL import Image

from dataforge.images import decode_image, encode_image


def smooth_rgb(height=48, width=64):
    y, x = np.mgrid[0:height, 0:width]
    return np.stack([x * 255 // (width - 1), y * 255 // (height - 1), 255 - x * 255 // (width - 1)],
                    axis=-1).astype(np.uint8)


def test_png_is_lossless_and_keeps_rgb_order():
    rgb = np.random.default_rng(0).integers(0, 256, (30, 40, 3), dtype=np.uint8)
    data = encode_image(rgb, "png")
    np.testing.assert_array_equal(decode_image(data), rgb)
    np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(data))), rgb)  # what `datasets` shows


@pytest.mark.parametrize("codec, quality, tolerance", [("jpeg", 95, 4.0), ("webp", 90, 4.0), ("jpeg", 30, 8.0)])
def test_lossy_codecs_decode_close_to_the_input(codec, quality, tolerance):
    rgb = smooth_rgb()
    rgb[10:20, 10:20] = (255, 0, 0)  # red stays red: channels are not swapped
    decoded = decode_image(encode_image(rgb, codec, quality))
    assert decoded.shape == rgb.shape and decoded.dtype == np.uint8
    assert np.abs(decoded.astype(int) - rgb).mean() < tolerance
    assert decoded[15, 15, 0] > 200 and decoded[15, 15, 2] < 60


def test_quality_changes_the_jpeg_size():
    rgb = np.random.default_rng(1).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    assert len(encode_image(rgb, "jpeg", 30)) < len(encode_image(rgb, "jpeg", 95))


def test_sixteen_bit_png_round_trips_depth_millimetres():
    mm = np.random.default_rng(2).integers(0, 65536, (20, 30), dtype=np.uint16)
    data = encode_image(mm, "png")
    decoded = decode_image(data)
    assert decoded.dtype == np.uint16
    np.testing.assert_array_equal(decoded, mm)
    np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(data))), mm)


@pytest.mark.parametrize("codec, quality", [("jpeg", 90), ("png", None), ("webp", 90)])
def test_same_input_gives_the_same_bytes(codec, quality):
    rgb = smooth_rgb()
    assert encode_image(rgb, codec, quality) == encode_image(rgb.copy(), codec, quality)


def test_decode_accepts_grey_and_rgba_files():
    buffer = io.BytesIO()
    Image.fromarray(np.full((4, 5, 4), (10, 20, 30, 128), np.uint8)).save(buffer, "PNG")
    np.testing.assert_array_equal(decode_image(buffer.getvalue()), np.full((4, 5, 3), (10, 20, 30)))
    buffer = io.BytesIO()
    Image.fromarray(np.full((4, 5), 77, np.uint8)).save(buffer, "PNG")
    np.testing.assert_array_equal(decode_image(buffer.getvalue()), np.full((4, 5, 3), 77))


@pytest.mark.parametrize("image, codec, quality, message", [
    (smooth_rgb(), "bmp", None, "codec"),
    (smooth_rgb(), "jpeg", 0, "quality"),
    (smooth_rgb(), "jpeg", None, "quality"),
    (smooth_rgb(), "webp", 101, "quality"),
    (smooth_rgb(), "jpeg", 90.5, "quality"),
    (smooth_rgb(), "jpeg", True, "quality"),
    (smooth_rgb(), "png", 90, "lossless"),
    (np.zeros((8, 8), np.uint16), "jpeg", None, "png"),
    (np.zeros((8, 8, 3), np.float32), "png", None, "uint8"),
    (np.zeros((8, 8, 4), np.uint8), "png", None, "uint8"),
])
def test_bad_arguments_raise_value_error(image, codec, quality, message):
    with pytest.raises(ValueError, match=message):
        encode_image(image, codec, quality)


def test_decoding_garbage_raises_value_error():
    with pytest.raises(ValueError, match="not an image"):
        decode_image(b"definitely not a PNG")
