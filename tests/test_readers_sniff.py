"""Content sniffing and the one-call reader: every real file is recognised by exactly one rule,
whatever its name; foreign, truncated and missing files are refused naming the file; the
memory-mapped access and the copy-free line count agree with the bytes they replace."""

import contextlib
import mmap
import shutil
import zipfile

import numpy as np
import pytest

from studyutils.io import readers
from studyutils.io.readers import detect
from studyutils.io.readers.common import _count_nonblank_lines, _mapped
from studyutils.study import paths

needs_data = pytest.mark.skipif(
    paths.data_mirror() is None, reason="STUDYUTILS_DATA_MIRROR not set (make test sets it)"
)

SONAR = {"r2sonic_xtf": "xtf", "noaa_em302_gsf": "gsf", "belgica_em2040_all": "all"}


def _fetch(name):
    from studyutils.io.registry import fetch

    return fetch(name)


# ------------------------------------------------------------------------------------------
# real sonar files


@needs_data
@pytest.mark.parametrize("name", sorted(SONAR))
def test_each_real_sonar_file_matches_exactly_one_rule(name):
    kinds, _, _ = detect._matching_kinds(_fetch(name))
    assert kinds == [SONAR[name]]  # e.g. the GSF does not also pass for .all, nor the .all for XTF
    assert readers.sniff(_fetch(name)) == SONAR[name]


@needs_data
def test_other_real_files_are_refused_naming_the_file():
    root = paths.data_mirror()
    others = [p for p in sorted(root.rglob("*")) if p.is_file() and p.suffix not in (".xtf", ".all", ".mb121")]
    assert any(p.suffix == ".bag" for p in others) and any(p.suffix == ".nc" for p in others)  # HDF5 too
    for p in others:
        with pytest.raises(ValueError, match="not a recognised file") as err:
            readers.sniff(p)
        assert str(p) in str(err.value) and "xtf" in str(err.value) and "npz" in str(err.value)


@needs_data
@pytest.mark.parametrize("name", sorted(SONAR))
def test_renamed_sonar_file_is_sniffed_and_read_by_content(tmp_path, name):
    wrong = {"xtf": "a.gsf", "gsf": "a.all", "all": "a.ply"}[SONAR[name]]
    renamed = tmp_path / wrong
    shutil.copy(_fetch(name), renamed)
    assert readers.sniff(renamed) == SONAR[name]
    swath = readers.read(renamed)
    assert isinstance(swath, readers.Swath)
    ref = {"xtf": (923, 256), "gsf": (50, 432), "all": (5, 512)}[SONAR[name]]
    assert (swath.n_pings, swath.n_beams) == ref


@needs_data
def test_read_passes_reader_options_and_matches_the_reader():
    src = _fetch("belgica_em2040_all")
    assert readers.read(src, combine_heads=False).n_pings == 9
    a, b = readers.read(_fetch("r2sonic_xtf"), gate_sd=None), readers.read_r2sonic_xtf(_fetch("r2sonic_xtf"),
                                                                                         gate_sd=None)
    np.testing.assert_array_equal(a.points, b.points)


@needs_data
def test_truncated_sonar_file_sniffs_but_its_reader_refuses_it(tmp_path):
    src = _fetch("r2sonic_xtf")
    half = tmp_path / "half.bin"
    half.write_bytes(src.read_bytes()[: src.stat().st_size // 2])
    assert readers.sniff(half) == "xtf"  # the start is intact
    with pytest.raises(ValueError, match="truncated at byte"):
        readers.read(half)
    stub = tmp_path / "stub.xtf"
    stub.write_bytes(src.read_bytes()[:600])  # shorter than the XTF file header
    with pytest.raises(ValueError, match="not a recognised file") as err:
        readers.sniff(stub)
    assert "stub.xtf" in str(err.value)
    all_stub = tmp_path / "stub.all"
    all_stub.write_bytes(_fetch("belgica_em2040_all").read_bytes()[:6])  # length, STX, type only
    with pytest.raises(ValueError, match="not a recognised file"):
        readers.sniff(all_stub)


# ------------------------------------------------------------------------------------------
# clouds, npz, foreign and missing files (no data needed)


@pytest.mark.parametrize("ext", ["ply", "pcd"])
def test_cloud_is_sniffed_and_read_whatever_its_suffix(tmp_path, ext):
    pts = np.random.default_rng(3).normal(size=(200, 3)) * 10.0
    src = readers.write_point_cloud(tmp_path / f"cloud.{ext}", pts)
    renamed = tmp_path / "cloud.xtf"
    shutil.copy(src, renamed)
    assert readers.sniff(src) == readers.sniff(renamed) == ext
    np.testing.assert_array_equal(readers.read(renamed), pts)
    with pytest.raises(ValueError, match="unsupported"):
        readers.read_point_cloud(renamed)  # by itself it still goes by the suffix


def test_npz_is_sniffed_but_left_to_numpy(tmp_path):
    path = tmp_path / "frames.dat"
    with open(path, "wb") as f:
        np.savez(f, points=np.zeros((4, 3)))
    assert readers.sniff(path) == "npz"
    with pytest.raises(ValueError, match="load it with numpy"):
        readers.read(path)
    other_zip = tmp_path / "docs.npz"
    with zipfile.ZipFile(other_zip, "w") as z:
        z.writestr("readme.txt", "not an array")
    with pytest.raises(ValueError, match="not a recognised file"):
        readers.sniff(other_zip)
    cut = tmp_path / "cut.npz"
    cut.write_bytes(path.read_bytes()[:40])  # zip magic, no central directory
    with pytest.raises(ValueError, match="cannot be read") as err:
        readers.sniff(cut)
    assert "cut.npz" in str(err.value)


def test_foreign_look_alikes_are_refused(tmp_path):
    json_file = tmp_path / "a.xtf"  # '{' is the XTF magic byte; no 0xFACE packet follows
    json_file.write_text('{"key": "' + "x" * 3000 + '"}')
    empty = tmp_path / "empty.gsf"
    empty.write_bytes(b"")
    stx = tmp_path / "b.all"  # STX and a known type byte, but no ETX where the length says
    stx.write_bytes(b"\x40\x00\x00\x00\x02X" + bytes(200))
    gsf_like = tmp_path / "c.gsf"  # 'GSF-v' text without the header record id
    gsf_like.write_bytes(b"\x00\x00\x00\x0c\x00\x00\x00\x07GSF-v03.07" + bytes(50))
    for p in (json_file, empty, stx, gsf_like):
        with pytest.raises(ValueError, match="not a recognised file") as err:
            readers.sniff(p)
        assert str(p) in str(err.value)
    with pytest.raises(ValueError, match="an empty file"):
        readers.read(empty)


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.xtf"):
        readers.sniff(tmp_path / "nope.xtf")
    with pytest.raises(FileNotFoundError, match="nope.gsf"):
        readers.read(tmp_path / "nope.gsf")
    with pytest.raises(IsADirectoryError):
        readers.sniff(tmp_path)


# ------------------------------------------------------------------------------------------
# memory-mapped access


def test_mapped_gives_a_read_only_map_closed_after_use(tmp_path):
    p = tmp_path / "x.bin"
    p.write_bytes(bytes(range(256)) * 4)
    with _mapped(p) as (path, buf):
        assert isinstance(buf, mmap.mmap) and path == p
        assert buf[3] == 3 and buf[:4] == bytes([0, 1, 2, 3])
        with pytest.raises(TypeError):
            buf[0] = 1
    assert buf.closed
    empty = tmp_path / "e.bin"
    empty.write_bytes(b"")
    with _mapped(empty) as (_, buf):
        assert buf == b""
    with pytest.raises(ValueError, match="no such file"):
        with _mapped(tmp_path / "missing.bin"):
            pass


@pytest.mark.parametrize("chunk", [1, 2, 3, 7, 1 << 22])
def test_nonblank_line_count_matches_bytes_splitlines(chunk):
    rng = np.random.default_rng(chunk)
    alphabet = np.frombuffer(b"ab \t\n\r\r\n\x0b1", np.uint8)
    for n in (0, 1, 5, 200):
        data = rng.choice(alphabet, n).tobytes()
        for start in (0, min(3, n)):
            expect = sum(1 for ln in data[start:].splitlines() if ln.strip())
            assert _count_nonblank_lines(data, start, chunk) == expect, (data, start)


@pytest.mark.parametrize("ext", ["ply", "pcd"])
def test_ascii_cloud_truncation_is_found_through_the_map(tmp_path, ext):
    pts = np.arange(30.0).reshape(10, 3)
    rows = "".join(f"{x} {y} {z}\r\n" for x, y, z in pts)
    if ext == "ply":
        head = "ply\nformat ascii 1.0\nelement vertex 10\nproperty double x\nproperty double y\n" \
               "property double z\nend_header\n"
    else:
        head = "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 8 8 8\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 10\n" \
               "HEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 10\nDATA ascii\n"
    full = tmp_path / f"full.{ext}"
    full.write_text(head + rows, newline="")
    np.testing.assert_array_equal(readers.read_point_cloud(full), pts)
    cut = tmp_path / f"cut.{ext}"
    cut.write_text(head + rows[: len(rows) // 2], newline="")
    with pytest.raises(ValueError, match="truncated"):
        readers.read_point_cloud(cut)


@pytest.mark.parametrize("kind", ["xtf", "all", "ply"])
def test_readers_read_through_a_map_and_leave_no_view_on_it(tmp_path, monkeypatch, kind):
    from studyutils.io.readers import common, kongsberg, ply, xtf

    if kind != "ply" and paths.data_mirror() is None:
        pytest.skip("STUDYUTILS_DATA_MIRROR not set")
    module = {"xtf": xtf, "all": kongsberg, "ply": ply}[kind]
    seen, original = [], common._mapped

    @contextlib.contextmanager
    def spy(path):
        with original(path) as (p, buf):
            seen.append(buf)
            yield p, buf

    monkeypatch.setattr(module, "_mapped", spy)
    if kind == "ply":
        readers.read(readers.write_point_cloud(tmp_path / "c.ply", np.ones((5, 3))))
    else:
        readers.read(_fetch({"xtf": "r2sonic_xtf", "all": "belgica_em2040_all"}[kind]))
    assert len(seen) == 1 and isinstance(seen[0], mmap.mmap)
    assert seen[0].closed  # closing fails while a numpy view of the map is alive
