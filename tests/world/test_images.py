"""Images coming in: every bad kind gets a clear error or a documented conversion."""

import numpy as np
import pytest
from PIL import Image

from editor.world import images
from editor.world.images import ImageLoadError


def write(path, array, mode=None, **kw):
    Image.fromarray(array, mode=mode).save(path, **kw) if mode else Image.fromarray(array).save(path, **kw)
    return path


def test_rgb_png_loads_as_bgr(tmp_path):
    rgb = np.zeros((32, 64, 3), np.uint8)
    rgb[..., 0] = 200  # red
    out = images.load_panorama(write(tmp_path / "p.png", rgb))
    assert out.shape == (32, 64, 3) and out[0, 0].tolist() == [0, 0, 200]


def test_grayscale_16bit_and_alpha_are_converted(tmp_path):
    gray = np.full((32, 64), 100, np.uint8)
    assert images.load_panorama(write(tmp_path / "g.png", gray)).shape == (32, 64, 3)
    deep = np.full((32, 64), 65535, np.uint16)
    out = images.load_panorama(write(tmp_path / "d.png", deep))
    assert out.dtype == np.uint8 and out.max() == 255
    rgba = np.zeros((32, 64, 4), np.uint8)
    rgba[..., 1] = 50
    out = images.load_panorama(write(tmp_path / "a.png", rgba))
    assert out.shape == (32, 64, 3) and out[0, 0, 1] == 50


def test_nearly_two_to_one_is_resized(tmp_path):
    out = images.load_panorama(write(tmp_path / "n.png", np.zeros((1001, 2000, 3), np.uint8)))
    assert out.shape[1] == 2 * out.shape[0]


@pytest.mark.parametrize("shape", [(64, 64, 3), (100, 300, 3)])
def test_wrong_aspect_is_refused(tmp_path, shape):
    p = write(tmp_path / "w.png", np.zeros(shape, np.uint8))
    with pytest.raises(ImageLoadError, match=r"w\.png: .*twice as wide as high"):
        images.load_panorama(p)


def test_empty_missing_and_not_an_image(tmp_path):
    (tmp_path / "e.jpg").write_bytes(b"")
    with pytest.raises(ImageLoadError, match="e.jpg: the file is empty"):
        images.load_panorama(tmp_path / "e.jpg")
    with pytest.raises(ImageLoadError, match="no such file"):
        images.load_panorama(tmp_path / "missing.jpg")
    (tmp_path / "t.jpg").write_text("not really a jpeg")
    with pytest.raises(ImageLoadError, match="t.jpg: not an image"):
        images.load_panorama(tmp_path / "t.jpg")


def test_truncated_image_is_refused(tmp_path):
    rng = np.random.default_rng(0)
    p = write(tmp_path / "full.jpg", rng.integers(0, 255, (256, 512, 3), dtype=np.uint8))
    data = p.read_bytes()
    (tmp_path / "cut.jpg").write_bytes(data[: len(data) // 2])
    with pytest.raises(ImageLoadError, match="cut.jpg: the image is damaged or truncated"):
        images.load_panorama(tmp_path / "cut.jpg")


def test_oversized_image_is_refused_before_decoding(tmp_path, monkeypatch):
    # A PNG header that claims 40000×20000 pixels; the body is never decoded.
    p = write(tmp_path / "big.png", np.zeros((20, 40, 3), np.uint8))
    with pytest.raises(ImageLoadError, match="above the limit"):
        images.load_panorama(p, max_pixels=500)
    decoded = []
    monkeypatch.setattr(images, "_to_bgr8", lambda im: decoded.append(1))
    with pytest.raises(ImageLoadError):
        images.load_panorama(p, max_pixels=500)
    assert decoded == []


def test_png_header_bomb_is_refused(tmp_path):
    import struct
    import zlib
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    ihdr = struct.pack(">IIBBBBB", 40000, 20000, 8, 2, 0, 0, 0)
    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 100)) \
        + chunk(b"IEND", b"")
    (tmp_path / "bomb.png").write_bytes(png)
    with pytest.raises(ImageLoadError, match="bomb.png: the image is 40000×20000"):
        images.load_panorama(tmp_path / "bomb.png")


def test_from_array_rules():
    assert images.from_array(np.zeros((8, 16), np.float32)).shape == (8, 16, 3)
    assert images.from_array(np.full((8, 16, 4), 65535, np.uint16)).max() == 255
    with pytest.raises(ImageLoadError, match="NaN"):
        images.from_array(np.full((8, 16, 3), np.nan, np.float32))
    with pytest.raises(ImageLoadError):
        images.from_array(np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(ImageLoadError):
        images.from_array(np.zeros((0, 0), np.uint8))


def test_stretch_encoding_round_trip():
    s = np.exp2(np.linspace(-5, 5, 64 * 128)).reshape(64, 128).astype(np.float32)
    back = images.decode_stretch(images.encode_stretch(s))
    assert np.allclose(back, s, rtol=1e-3)
