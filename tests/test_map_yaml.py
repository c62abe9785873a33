"""ROS map_server maps in and out (hand-worked 4x4-cell maps at 0.05 m per pixel)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from PIL import Image

from explore_viz.cli import main
from explore_viz.env import Arena, load_arena, save_arena

# The drawn map, TOP row first ('#' occupied); every cell is 10 x 10 pixels at 0.05 m.
DRAWN = ["#...",
         "#.#.",
         "....",
         "..##"]
EXPECTED = np.flipud(np.array([[c == "#" for c in r] for r in DRAWN], dtype=np.uint8))  # row 0 at the bottom


def write_map(folder: Path, pixels: np.ndarray, name: str = "map", image: str | None = None, **keys) -> Path:
    """A map_server pair: ``pixels`` (row 0 = top) as PGM beside ``name``.yaml with ``keys``."""
    img = image or f"{name}.pgm"
    Image.fromarray(pixels.astype(np.uint8)).save(folder / img)
    d = {"image": img, "resolution": 0.05, "origin": [-1.0, -2.0, 0.0], "negate": 0,
         "occupied_thresh": 0.65, "free_thresh": 0.196, **keys}
    p = folder / f"{name}.yaml"
    p.write_text(yaml.safe_dump(d))
    return p


def drawn_pixels(free: int = 254, occupied: int = 0) -> np.ndarray:
    """DRAWN at 10 px per cell, with mixed cells that the majority rule must still read as drawn."""
    px = np.kron(np.array([[c == "#" for c in r] for r in DRAWN]), np.ones((10, 10), dtype=bool))
    out = np.where(px, occupied, free).astype(np.uint8)
    out[0:4, 0:10] = free  # top-left '#': 40 of 100 pixels free -> still occupied
    out[0:10, 10:14] = occupied  # its free neighbour: 40 of 100 occupied -> still free
    return out


@pytest.mark.parametrize("negate", [0, 1])
@pytest.mark.parametrize("mode", ["trinary", "scale"])
def test_four_by_four_map_loads_to_the_drawn_grid(tmp_path: Path, negate: int, mode: str) -> None:
    px = drawn_pixels()
    if negate:
        px = 255 - px  # p = x / 255: the same occupancy
    a = load_arena(write_map(tmp_path, px, negate=negate, mode=mode))
    assert a.grid.shape == (4, 4)
    np.testing.assert_array_equal(a.grid, EXPECTED)
    assert a.cell_size == 0.5 and a.starts is None and a.name == "map"


def test_unknown_counts_as_occupied_in_trinary_but_scale_reads_light_grey_as_free(tmp_path: Path) -> None:
    px = drawn_pixels()
    px[30:40, 0:10] = 180  # bottom-left cell, free in DRAWN: p = 75/255 = 0.294, between the thresholds
    px[20:30, 0:10] = 205  # the cell above it: map_saver's unknown, p = 0.196 (just above free_thresh)
    tri = load_arena(write_map(tmp_path, px, name="tri", mode="trinary"))
    sca = load_arena(write_map(tmp_path, px, name="sca", mode="scale"))
    want_tri = EXPECTED.copy()
    want_tri[0, 0] = want_tri[1, 0] = 1  # both unknown -> occupied
    np.testing.assert_array_equal(tri.grid, want_tri)
    want_sca = EXPECTED.copy()  # scale: 99*(0.294-0.196)/(0.65-0.196) = 21 < 50 -> free; 205: 0 -> free
    np.testing.assert_array_equal(sca.grid, want_sca)


def test_half_unknown_cell_is_occupied_and_colour_is_averaged(tmp_path: Path) -> None:
    px = drawn_pixels()
    px[30:40, 0:5] = 205  # bottom-left cell: exactly half unknown -> occupied (at least half)
    rgb = np.stack([px, px, px], axis=-1)
    rgb[30:40, 10:20] = (254, 0, 254)  # mean 169.3: p = 0.336, unknown in trinary -> occupied
    a = load_arena(write_map(tmp_path, rgb, name="c", image="c.png"))
    want = EXPECTED.copy()
    want[0, 0] = want[0, 1] = 1
    np.testing.assert_array_equal(a.grid, want)


def test_non_square_map_is_padded_with_occupied_cells_on_top(tmp_path: Path) -> None:
    px = np.full((20, 40), 254, dtype=np.uint8)  # 2 cells tall, 4 wide, all free
    px[:, 30:40] = 0  # the right column occupied
    a = load_arena(write_map(tmp_path, px))
    want = np.ones((4, 4), dtype=np.uint8)
    want[0:2, 0:3] = 0  # the map's two rows at the bottom, its right column occupied
    np.testing.assert_array_equal(a.grid, want)


def test_width_not_a_whole_number_of_cells_is_extended_with_unknown(tmp_path: Path) -> None:
    px = np.full((40, 45), 254, dtype=np.uint8)  # 2.25 m wide: a 5th cell half mapped -> occupied
    a = load_arena(write_map(tmp_path, px))
    want = np.ones((5, 5), dtype=np.uint8)
    want[0:4, 0:4] = 0
    np.testing.assert_array_equal(a.grid, want)


def test_pockets_cut_off_from_the_largest_free_region_are_filled(tmp_path: Path) -> None:
    rows = ["....", "####", "#.##", "####"]  # a one-cell pocket below a wall
    px = np.kron(np.array([[c == "#" for c in r] for r in rows]), np.ones((10, 10))) * -254 + 254
    a = load_arena(write_map(tmp_path, px))
    want = np.ones((4, 4), dtype=np.uint8)
    want[3] = 0  # only the top row (row 3 from the bottom) stays free
    np.testing.assert_array_equal(a.grid, want)


def test_starts_key_and_coarse_cells(tmp_path: Path) -> None:
    a = load_arena(write_map(tmp_path, drawn_pixels(), starts=[[0, 0], [2, 3]]))
    assert a.starts == [(0, 0), (2, 3)]
    b = load_arena(write_map(tmp_path, drawn_pixels(), name="coarse"), cell_size=1.0)
    # 2 x 2 cells of 20 x 20 px: blocked pixels bottom-left 0/400, bottom-right 200, top-left 60+40+100 = 200,
    # top-right 100 -> [[0, 1], [1, 0]]; the two free cells touch only diagonally: the second is filled.
    np.testing.assert_array_equal(b.grid, [[0, 1], [1, 1]])
    with pytest.raises(ValueError, match=r"agent_1 \(2, 3\) is outside the 2x2 arena"):
        load_arena(tmp_path / "map.yaml", cell_size=1.0)  # starts are cells at the env's cell size


def test_save_arena_writes_a_map_server_pair_that_reads_back_exactly(tmp_path: Path) -> None:
    grid = EXPECTED.copy()
    arena = Arena(name="lab", grid=grid, cell_size=0.5, starts=[(0, 0), (1, 1)])
    save_arena(arena, tmp_path / "lab.yaml")
    d = yaml.safe_load((tmp_path / "lab.yaml").read_text())
    assert d["image"] == "lab.pgm" and d["mode"] == "trinary" and d["resolution"] == 0.5
    assert d["origin"] == [0.0, 0.0, 0.0] and d["negate"] == 0 and d["starts"] == [[0, 0], [1, 1]]
    with Image.open(tmp_path / d["image"]) as im:
        assert im.format == "PPM" and im.mode == "L"
        px = np.asarray(im)
    assert set(np.unique(px).tolist()) == {0, 254}
    p = (255.0 - px) / 255.0  # the standard rule
    read = np.where(p > d["occupied_thresh"], 1, np.where(p < d["free_thresh"], 0, -1))
    np.testing.assert_array_equal(np.flipud(read), grid)  # image row 0 = the top
    back = load_arena(tmp_path / "lab.yaml")
    np.testing.assert_array_equal(back.grid, grid)
    assert back.starts == [(0, 0), (1, 1)] and back.name == "lab"
    assert sorted(f.name for f in tmp_path.iterdir()) == ["lab.pgm", "lab.yaml"]  # no temp files left


def _bad(tmp_path: Path, text: str, image: bytes | None = None) -> Path:
    if image is not None:
        (tmp_path / "m.pgm").write_bytes(image)
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    return p


GOOD_PGM = b"P5\n10 10\n255\n" + bytes([254] * 100)  # one free cell


@pytest.mark.parametrize("text,image,message", [
    ("resolution: 0.05\norigin: [0, 0, 0]\n", None, "lacks 'image'"),
    ("image: missing.pgm\nresolution: 0.05\n", None, "does not exist"),
    ("image: m.pgm\nresolution: 0.05\n", b"this is not an image\n", "not an image"),
    ("image: m.pgm\nresolution: 0.05\n", b"P5\n100000 100000\n255\n", "px a side"),
    ("image: m.pgm\nresolution: -0.05\n", GOOD_PGM, "'resolution' must be positive"),
    ("image: m.pgm\nresolution: 0.05\nmode: raw\n", GOOD_PGM, "mode 'raw' is not supported"),
    ("image: m.pgm\nresolution: 0.05\nnegate: 2\n", GOOD_PGM, "'negate' must be 0 or 1"),
    ("image: m.pgm\nresolution: 0.05\nstarts: [[5, 5]]\n", GOOD_PGM, "outside"),
])
def test_bad_maps_fail_in_one_line_and_write_nothing(tmp_path: Path, capsys, text: str, image: bytes | None,
                                                     message: str) -> None:
    p = _bad(tmp_path, text, image)
    with pytest.raises(ValueError, match=message) as err:
        load_arena(p)
    assert "\n" not in str(err.value) and str(p) in str(err.value)
    out = tmp_path / "out"
    assert main(["evaluate", "--arenas", str(p), "--episodes", "1", "--out", str(out)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and message.split()[0].strip("'") in lines[0]
    assert not out.exists()


def test_python_tag_is_refused_and_runs_nothing(tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    p = _bad(tmp_path, f"image: !!python/object/apply:os.system ['touch {marker}']\nresolution: 0.05\n")
    with pytest.raises(ValueError, match="not a map YAML") as err:
        load_arena(p)
    assert "\n" not in str(err.value) and "python/object/apply" in str(err.value)
    assert not marker.exists()
