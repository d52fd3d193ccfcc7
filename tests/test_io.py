"""Tests of allsky_core.io: atomic writers, deterministic bytes, readers' errors."""

import json
import os

import numpy as np
import pytest

from allsky_core.errors import ImageShapeError, InputError
from allsky_core.io import (
    ImageReadError,
    JSONReadError,
    ReadError,
    atomic_directory,
    atomic_write_bytes,
    atomic_write_exr,
    atomic_write_image,
    atomic_write_jpeg,
    atomic_write_json,
    atomic_write_npz,
    atomic_write_png,
    encode_png,
    read_exr,
    read_image,
    read_json,
    read_npz,
)


@pytest.fixture
def image():
    return np.random.default_rng(4).integers(0, 256, (24, 32, 3), dtype=np.uint8)


def _siblings(path):
    return sorted(p.name for p in path.parent.iterdir())


class TestPNG:
    def test_round_trip_exact(self, tmp_path, image):
        p = atomic_write_png(tmp_path / "a.png", image)
        back = read_image(p)
        assert back.dtype == np.uint8 and back.shape == (24, 32, 3)
        assert np.array_equal(back, image)
        assert _siblings(p) == ["a.png"]  # no temporary left over

    def test_identical_bytes(self, tmp_path, image):
        a = atomic_write_png(tmp_path / "a.png", image).read_bytes()
        b = atomic_write_png(tmp_path / "b.png", image.copy()).read_bytes()
        assert a == b
        # only IHDR, IDAT and IEND chunks: no tIME, tEXt or other metadata
        chunks, i = [], 8
        while i < len(a):
            n = int.from_bytes(a[i : i + 4], "big")
            chunks.append(a[i + 4 : i + 8].decode())
            i += 12 + n
        assert set(chunks) == {"IHDR", "IDAT", "IEND"}

    def test_refuses_float(self, tmp_path):
        with pytest.raises(ImageShapeError, match="uint8"):
            atomic_write_png(tmp_path / "a.png", np.zeros((4, 4, 3)))
        assert not (tmp_path / "a.png").exists()

    def test_refuses_bad_shape(self):
        with pytest.raises(ImageShapeError, match=r"\(4, 4, 4\)"):
            encode_png(np.zeros((4, 4, 4), np.uint8))

    def test_overwrite_is_atomic_replace(self, tmp_path, image):
        p = tmp_path / "a.png"
        atomic_write_png(p, image)
        atomic_write_png(p, image[::-1].copy())
        assert np.array_equal(read_image(p), image[::-1])
        assert _siblings(p) == ["a.png"]


class TestJPEG:
    def test_quality_and_determinism(self, tmp_path):
        smooth = np.zeros((64, 64, 3), np.uint8)
        smooth[..., 0] = np.arange(64)[None, :] * 4
        smooth[..., 2] = 200
        hi = atomic_write_jpeg(tmp_path / "hi.jpg", smooth, quality=95)
        lo = atomic_write_jpeg(tmp_path / "lo.jpg", smooth, quality=20)
        assert hi.stat().st_size > lo.stat().st_size
        err_hi = np.abs(read_image(hi).astype(int) - smooth).mean()
        err_lo = np.abs(read_image(lo).astype(int) - smooth).mean()
        assert err_hi < 2.0 and err_hi < err_lo
        again = atomic_write_jpeg(tmp_path / "again.jpg", smooth, quality=95)
        assert again.read_bytes() == hi.read_bytes()

    def test_bad_quality(self, tmp_path, image):
        with pytest.raises(InputError, match="quality"):
            atomic_write_jpeg(tmp_path / "a.jpg", image, quality=0)

    def test_dispatch_by_suffix(self, tmp_path, image):
        assert atomic_write_image(tmp_path / "x.png", image).read_bytes()[:4] == b"\x89PNG"
        assert atomic_write_image(tmp_path / "x.jpeg", image).read_bytes()[:2] == b"\xff\xd8"
        with pytest.raises(InputError, match="tiff"):
            atomic_write_image(tmp_path / "x.tiff", image)


class TestEXR:
    def test_round_trip_float32(self, tmp_path):
        rad = np.random.default_rng(1).lognormal(0, 3, (16, 20, 3)).astype(np.float32)
        rad[0, 0] = [np.nan, np.inf, 0.0]
        p = atomic_write_exr(tmp_path / "r.exr", rad)
        back = read_exr(p)
        assert back.dtype == np.float32 and back.shape == rad.shape
        assert np.array_equal(back, rad, equal_nan=True)
        assert _siblings(p) == ["r.exr"]
        assert atomic_write_exr(tmp_path / "s.exr", rad).read_bytes() == p.read_bytes()

    def test_refuses_uint8(self, tmp_path):
        with pytest.raises(ImageShapeError, match="float"):
            atomic_write_exr(tmp_path / "r.exr", np.zeros((4, 4, 3), np.uint8))

    def test_not_exr(self, tmp_path):
        p = tmp_path / "fake.exr"
        p.write_bytes(b"not an exr file at all")
        with pytest.raises(ImageReadError, match="fake.exr.*not an OpenEXR"):
            read_exr(p)

    def test_missing(self, tmp_path):
        with pytest.raises(ImageReadError, match="nope.exr does not exist"):
            read_exr(tmp_path / "nope.exr")


class TestJSON:
    def test_sorted_indented_nan_null(self, tmp_path):
        obj = {"b": np.float32(1.5), "a": [np.nan, np.inf, np.int64(3)], "c": np.arange(2), "d": (True, None)}
        p = atomic_write_json(tmp_path / "x.json", obj)
        text = p.read_text()
        assert text.endswith("\n") and text.index('"a"') < text.index('"b"') < text.index('"c"')
        assert text.startswith('{\n  "a": [')
        assert json.loads(text) == {"a": [None, None, 3], "b": 1.5, "c": [0, 1], "d": [True, None]}
        assert read_json(p) == json.loads(text)

    def test_datetime_utc_z(self, tmp_path):
        import datetime as dt

        cest = dt.timezone(dt.timedelta(hours=2))
        obj = {"naive": dt.datetime(2026, 6, 21, 10, 30), "aware": dt.datetime(2026, 6, 21, 12, 30, tzinfo=cest)}
        back = read_json(atomic_write_json(tmp_path / "t.json", obj))
        assert back == {"naive": "2026-06-21T10:30:00Z", "aware": "2026-06-21T10:30:00Z"}

    def test_unserialisable(self, tmp_path):
        with pytest.raises(InputError, match="object"):
            atomic_write_json(tmp_path / "x.json", {"x": object()})
        assert not (tmp_path / "x.json").exists()

    def test_malformed(self, tmp_path):
        p = tmp_path / "bad.json"
        p.write_text('{"a": 1,\n "b": }')
        with pytest.raises(JSONReadError, match=r"bad.json is malformed at line 2 column 7"):
            read_json(p)

    def test_missing(self, tmp_path):
        with pytest.raises(JSONReadError, match="none.json does not exist"):
            read_json(tmp_path / "none.json")


class TestNPZ:
    def test_round_trip_and_deterministic(self, tmp_path):
        arrays = {"cloud_id": np.arange(12, dtype=np.int16).reshape(3, 4), "alt": np.full((3, 4), np.nan, np.float32)}
        a = atomic_write_npz(tmp_path / "a.npz", **arrays)
        b = atomic_write_npz(tmp_path / "b.npz", **arrays)
        assert a.read_bytes() == b.read_bytes()
        back = read_npz(a)
        assert set(back) == {"cloud_id", "alt"}
        assert back["cloud_id"].dtype == np.int16 and np.array_equal(back["cloud_id"], arrays["cloud_id"])
        with np.load(a) as z:  # plain numpy can read it
            assert np.isnan(z["alt"]).all()

    def test_corrupt(self, tmp_path):
        p = tmp_path / "c.npz"
        p.write_bytes(b"PK\x03\x04garbage")
        with pytest.raises(ReadError, match="c.npz is corrupt"):
            read_npz(p)

    def test_object_refused(self, tmp_path):
        with pytest.raises(InputError, match="object"):
            atomic_write_npz(tmp_path / "o.npz", x=np.array([{}, 1], dtype=object))


class TestReadImage:
    def test_missing(self, tmp_path):
        with pytest.raises(ImageReadError, match="missing.png does not exist"):
            read_image(tmp_path / "missing.png")

    def test_directory(self, tmp_path):
        with pytest.raises(ImageReadError, match="not a regular file"):
            read_image(tmp_path)

    def test_not_an_image(self, tmp_path):
        p = tmp_path / "notes.png"
        p.write_text("hello")
        with pytest.raises(ImageReadError, match="notes.png is corrupt or not an image"):
            read_image(p)

    def test_truncated(self, tmp_path, image):
        data = encode_png(np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8))
        p = tmp_path / "cut.png"
        p.write_bytes(data[: len(data) // 2])
        with pytest.raises(ImageReadError, match="cut.png"):
            read_image(p)

    def test_grey_refused(self, tmp_path):
        p = atomic_write_png(tmp_path / "grey.png", np.zeros((4, 4), np.uint8))
        with pytest.raises(ImageReadError, match=r"grey.png has mode 'L'.*expected 8-bit RGB"):
            read_image(p)

    def test_rgba_drops_alpha(self, tmp_path, image):
        from PIL import Image

        rgba = np.dstack([image, np.full(image.shape[:2], 255, np.uint8)])
        p = tmp_path / "rgba.png"
        Image.fromarray(rgba).save(p)
        assert np.array_equal(read_image(p), image)


class TestAtomic:
    def test_bytes_missing_directory(self, tmp_path):
        with pytest.raises(InputError, match="does not exist"):
            atomic_write_bytes(tmp_path / "no" / "f.bin", b"x")

    def test_failed_write_leaves_old_file(self, tmp_path, monkeypatch):
        p = tmp_path / "f.bin"
        atomic_write_bytes(p, b"old")

        def boom(*args):
            raise OSError("disk full")

        monkeypatch.setattr(os, "replace", boom)
        with pytest.raises(OSError, match="disk full"):
            atomic_write_bytes(p, b"new")
        monkeypatch.undo()
        assert p.read_bytes() == b"old" and _siblings(p) == ["f.bin"]

    def test_file_mode_follows_umask(self, tmp_path):
        p = atomic_write_bytes(tmp_path / "m.bin", b"x")
        umask = os.umask(0)
        os.umask(umask)
        assert p.stat().st_mode & 0o777 == 0o666 & ~umask


class TestAtomicDirectory:
    def test_creates(self, tmp_path):
        final = tmp_path / "renders" / "scene"
        with atomic_directory(final) as tmp:
            assert tmp.parent == final.parent and tmp != final and not final.exists()
            (tmp / "a.txt").write_text("1")
        assert (final / "a.txt").read_text() == "1"
        assert _siblings(final) == ["scene"]

    def test_replaces_existing(self, tmp_path):
        final = tmp_path / "scene"
        final.mkdir()
        (final / "old.txt").write_text("old")
        with atomic_directory(final) as tmp:
            (tmp / "new.txt").write_text("new")
        assert sorted(p.name for p in final.iterdir()) == ["new.txt"]
        assert _siblings(final) == ["scene"]

    def test_failure_leaves_nothing_and_keeps_old(self, tmp_path):
        final = tmp_path / "scene"
        final.mkdir()
        (final / "old.txt").write_text("old")
        with pytest.raises(RuntimeError, match="render failed"):
            with atomic_directory(final) as tmp:
                (tmp / "half.txt").write_text("partial")
                raise RuntimeError("render failed")
        assert sorted(p.name for p in final.iterdir()) == ["old.txt"]
        assert _siblings(final) == ["scene"]

    def test_failure_without_existing(self, tmp_path):
        final = tmp_path / "scene"
        with pytest.raises(KeyboardInterrupt):
            with atomic_directory(final) as tmp:
                (tmp / "x").write_text("x")
                raise KeyboardInterrupt
        assert list(tmp_path.iterdir()) == []

    def test_refuses_file(self, tmp_path):
        f = tmp_path / "scene"
        f.write_text("i am a file")
        with pytest.raises(InputError, match="not a directory"):
            with atomic_directory(f):
                pass
        assert f.read_text() == "i am a file"

    def test_directory_mode(self, tmp_path):
        with atomic_directory(tmp_path / "d"):
            pass
        umask = os.umask(0)
        os.umask(umask)
        assert (tmp_path / "d").stat().st_mode & 0o777 == 0o777 & ~umask
