"""Every decode path refuses what it cannot decode with one DataError: no cv2.error, no
allocation for a header's claimed size, no silent acceptance of ill-sized data."""
import struct
import zlib

import cv2
import numpy as np
import pytest

from sginit_ros.data.frame import DataError
from sginit_ros.data.image_codec import (MAX_IMAGE_PIXELS, decode_compressed, decode_image, encoded_size,
                                         read_image_file)


def _png_header(width: int, height: int) -> bytes:
    """A PNG signature and IHDR chunk only: what a 60-byte 'huge' PNG holds."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    idat = b"IDAT" + zlib.compress(b"\x00" * 8)
    return (b"\x89PNG\r\n\x1a\n" + struct.pack(">I", len(ihdr)) + chunk + struct.pack(">I", zlib.crc32(chunk))
            + struct.pack(">I", len(idat) - 4) + idat + struct.pack(">I", zlib.crc32(idat)))


def _encoded(ext: str, image) -> bytes:
    ok, buf = cv2.imencode(ext, image)
    assert ok
    return buf.tobytes()


@pytest.fixture(scope="module")
def colour():
    v, u = np.mgrid[0:30, 0:40]  # smooth: JPEG keeps it close
    return np.stack([4 * u, 6 * v, 3 * (u + v)], -1).astype(np.uint8)


def test_headers_give_the_size_without_decoding(colour):
    assert encoded_size(np.frombuffer(_encoded(".png", colour), np.uint8)) == (30, 40)
    assert encoded_size(np.frombuffer(_encoded(".jpg", colour), np.uint8)) == (30, 40)
    assert encoded_size(np.frombuffer(_png_header(100000, 100000), np.uint8)) == (100000, 100000)
    assert encoded_size(np.frombuffer(b"GIF89a" + bytes(20), np.uint8)) is None


def test_compressed_images_decode_as_rgb(colour):
    for ext in (".png", ".jpg"):
        img = decode_compressed("rgb8; " + ext[1:] + " compressed bgr8", _encoded(ext, colour[..., ::-1]))
        assert img.shape == colour.shape and img.dtype == np.uint8
        assert np.abs(img.astype(int) - colour).mean() < (0.5 if ext == ".png" else 8)


@pytest.mark.parametrize("name, data, reason", [
    ("empty", b"", "empty"),
    ("truncated jpeg", None, "could not be decoded"),
    ("garbage", bytes(range(256)) * 3, "could not be decoded"),
    ("huge png header", _png_header(100000, 100000), "over the limit"),
    ("zero-size png header", _png_header(0, 10), "zero size"),
])
def test_bad_compressed_images_are_one_data_error(name, data, reason, colour, capfd):
    if data is None:
        full = _encoded(".jpg", colour)
        data = full[:len(full) // 3]
    with pytest.raises(DataError, match=reason):
        decode_compressed("jpeg", data)
    assert "WARN" not in capfd.readouterr().err  # OpenCV's own lines stay out of the caller's stderr


def test_raw_images_refuse_oversized_and_ill_sized_data():
    with pytest.raises(DataError, match="over the limit"):
        decode_image(100000, 100000, "mono8", 0, 100000, b"\x00" * 16)
    good = np.zeros(6 * 8, np.uint8).tobytes()
    assert decode_image(6, 8, "mono8", 0, 8, good).shape == (6, 8)
    with pytest.raises(DataError, match="expected step x height"):
        decode_image(6, 8, "mono8", 0, 8, good + b"\x00")  # trailing bytes: the fields do not describe the data
    with pytest.raises(DataError, match="expected step x height"):
        decode_image(6, 8, "mono8", 0, 8, good[:-1])
    assert MAX_IMAGE_PIXELS >= 7680 * 4320  # an 8K frame passes


def test_image_files_are_read_through_the_same_checks(tmp_path, colour):
    path = tmp_path / "a.png"
    path.write_bytes(_encoded(".png", colour))
    assert read_image_file(path).shape == colour.shape
    for name, data, reason in (("empty.png", b"", "empty"), ("huge.png", _png_header(100000, 100000), "over the limit"),
                               ("text.jpg", b"not an image", "could not be decoded")):
        (tmp_path / name).write_bytes(data)
        with pytest.raises(DataError, match=reason) as err:
            read_image_file(tmp_path / name)
        assert name in str(err.value)
    with pytest.raises(DataError, match="cannot read image"):
        read_image_file(tmp_path / "missing.png")
