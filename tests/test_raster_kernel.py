"""The raster kernel's fast paths give exactly what the straightforward code gives.

* string ids encoded through object identity (:func:`rotr_data.raster.encode._encode`) equal pyarrow's
  dictionary encoding (codes in first-appearance order), whether or not equal strings share one object;
* an unrotated crop (a slice of the tile) equals the nearest-neighbour warp, offsets of about half a pixel
  included;
* the light states of a signal grid (every tick the same signals in one order: one search over the ticks) equal
  the general nearest-observation lookup's, and a table that is no grid takes the general lookup;
* the current kernel's rasters equal, byte for byte, those of the previous kernel (bench/baseline_render.py, the
  code before the chunked render), on every event of the tiny world, map- and heading-aligned, and do not depend
  on how events are grouped into chunks.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pytest
from test_shards import tiny_raster

from rotr_data.canonical.containers import TrafficLightStates
from rotr_data.raster import encode, lights, render
from rotr_data.raster.encode import _encode, _group_pointers
from rotr_data.raster.maptiles import MapTiles
from rotr_data.raster.spec import LIGHT_CODES, RasterConfig

BENCH = Path(__file__).resolve().parents[1] / "bench"


def _pyarrow_encoding(values: np.ndarray) -> tuple[list[int], list[str], list[int]]:
    enc = pa.array(values, pa.string()).dictionary_encode()
    codes = enc.indices.to_numpy(zero_copy_only=False).tolist()
    names = enc.dictionary.to_pylist()
    return codes, names, [codes.index(c) for c in range(len(names))]


@pytest.mark.parametrize("shared", [True, False], ids=["one object per string", "an object per row"])
@pytest.mark.parametrize("distinct", [1, 7, 300, 6000])
def test_encode_equals_pyarrow(shared: bool, distinct: int) -> None:
    rng = np.random.default_rng(distinct)
    pool = [f"track-{k}" for k in range(distinct)]
    picks = rng.integers(0, distinct, size=20_000).tolist()
    # Unshared: every row its own str object (built at run time, so never interned).
    values = np.array([pool[p] if shared else "".join(["track-", str(p)]) for p in picks], dtype=object)
    enc = _encode(values)
    codes, names, first = _pyarrow_encoding(values)
    assert enc.codes.tolist() == codes
    assert enc.names == names
    assert enc.first.tolist() == first


def test_encode_none_and_empty() -> None:
    enc = _encode(np.array(["a", None, "b", None, "a"], dtype=object))
    assert enc.names == ["a", None, "b"] and enc.codes.tolist() == [0, 1, 2, 1, 0] and enc.has_null
    assert len(_encode(np.zeros(0, dtype=object)).codes) == 0


def _slot(ptr: np.ndarray, bits: int = 12) -> np.ndarray:
    return ((ptr >> np.uintp(4)).astype(np.uint64) * encode._FIB) >> np.uint64(64 - bits)


def test_group_pointers_with_colliding_slots() -> None:
    """Pointers that share a hash slot are still told apart (and many of them switch to the larger table)."""
    rng = np.random.default_rng(0)
    cand = np.unique(rng.integers(1, 1 << 40, size=200_000).astype(np.uintp) * np.uintp(16))
    slots = _slot(cand)
    colliders = cand[slots == slots[0]][:6]  # six addresses of one slot of the 2^12 table
    assert len(colliders) == 6
    for n_distinct in (2, 50, 3000):
        base = np.unique(np.concatenate([cand[1:n_distinct], colliders]))
        ptr = base[rng.integers(0, len(base), size=10_000)]
        code, first = _group_pointers(ptr)
        _, ref_first = np.unique(ptr, return_index=True)
        assert sorted(first.tolist()) == sorted(ref_first.tolist())
        assert (ptr[first][code] == ptr).all()  # the same partition of the rows
        assert len(first) == len(ref_first)


def test_unrotated_crop_equals_the_warp() -> None:
    cfg = RasterConfig()
    tiles = MapTiles.__new__(MapTiles)
    tiles.cfg, tiles.res = cfg, cfg.resolution_m
    rng = np.random.default_rng(1)
    img = rng.integers(0, 255, size=(700, 700), dtype=np.uint8)
    tx0, ty1 = -35.0, 235.0
    tiles.tiles = {(0, 0): (img, tx0, ty1)}
    n, res = cfg.size_px, cfg.resolution_m
    centres = [rng.uniform(30.0, 170.0, 2) for _ in range(400)]
    # Offsets of exactly half a pixel and just around it (the warp's own rounding decides there).
    for k in range(200):
        half_px = np.floor(rng.uniform(70.0, 400.0, 2)) + 0.5 + (k % 5 - 2) * np.array([1e-3, 7e-4])
        centres.append(np.array([tx0 + (half_px[0] + n / 2) * res, ty1 - (half_px[1] + n / 2) * res]))
    for x0, y0 in centres:
        m = np.array([[1.0, 0.0, (x0 - tx0) / res - 0.5 + (0.5 - n / 2)],
                      [0.0, 1.0, (ty1 - y0) / res - 0.5 + (0.5 - n / 2)]])
        warp = cv2.warpAffine(img, m, (n, n), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        np.testing.assert_array_equal(tiles.crop(float(x0), float(y0), 0.0), warp)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_raster(tmp_path_factory)


def _rasters(kernel: type, tiny: Path, cfg: RasterConfig) -> list:
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    from rotr_data.canonical.io import read_json
    from rotr_data.canonical.store import read_log, read_map
    from rotr_data.mining.config import EventsConfig

    ecfg = EventsConfig.from_dict(read_json(tiny / "manifest.json")["stages"]["events"]["config"])
    ev = pq.read_table(tiny / "events.parquet")
    out = []
    for lid in sorted(set(ev.column("log_id").to_pylist())):
        lg = read_log(tiny / "canonical" / "logs" / lid)
        vmap = read_map(tiny / "canonical" / "maps" / lg.meta.map_id)
        r = kernel(lg, vmap, ev.filter(pc.equal(ev.column("log_id"), lid)), ecfg, cfg)
        out += [r.render(i) for i in range(len(r))]
    return out


def _assert_same(a: list, b: list) -> None:
    assert len(a) == len(b) > 0
    for x, y in zip(a, b):
        for name, v in vars(x).items():
            w = getattr(y, name)
            assert v.dtype == w.dtype and v.shape == w.shape and v.tobytes() == w.tobytes(), name


@pytest.mark.parametrize("cfg", [RasterConfig(), RasterConfig(align="heading", grid_forward_offset_m=5.0),
                                 RasterConfig(light_mask="lane", light_order="restrictive_on_top"),
                                 RasterConfig(light_order="entry_on_top")],
                         ids=["map", "heading", "lane-restrictive", "entry-on-top"])
def test_kernel_equals_previous_kernel(tiny: Path, cfg: RasterConfig, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(BENCH))
    sys.modules.pop("baseline_render", None)
    from baseline_render import LogRasterizer as PreviousLogRasterizer

    new = _rasters(render.LogRasterizer, tiny, cfg)
    _assert_same(new, _rasters(PreviousLogRasterizer, tiny, cfg))
    monkeypatch.setattr(render, "_CHUNK_EVENTS", 3)  # chunks end inside logs and windows
    _assert_same(new, _rasters(render.LogRasterizer, tiny, cfg))


def _light_table(n_ticks: int, names: list[str], rng: np.random.Generator) -> TrafficLightStates:
    p = len(names)
    ticks = np.cumsum(rng.integers(50, 150, n_ticks) * 1_000_000).astype(np.int64)  # 0.05-0.15 s apart
    sig = np.array(names, dtype=object)  # one object per name, as a decoded column has them
    n = n_ticks * p
    return TrafficLightStates(
        log_id=np.full(n, "log", dtype=object), timestamp_ns=np.repeat(ticks, p), signal_id=np.tile(sig, n_ticks),
        lane_ids=np.empty(n, dtype=object), state=rng.choice(np.array(list(LIGHT_CODES), dtype=object), n),
        source_state=np.full(n, "", dtype=object))


@pytest.mark.parametrize("tolerance_s", [0.02, 0.06, 0.5])
def test_light_states_of_a_signal_grid_equal_the_general_lookup(tolerance_s: float) -> None:
    """A table in which every tick lists the same signals in one order takes the one-search path
    (``_grid_light_states``); its light codes equal the general nearest-observation lookup's, ties between two
    equally near ticks, frames before the first and after the last tick, and signals without geometry
    included."""
    rng = np.random.default_rng(7)
    tl = _light_table(400, ["s3", "s1", "s7", "s2"], rng)
    cfg = RasterConfig(light_tolerance_s=tolerance_s)
    t = tl.timestamp_ns
    # Frame times: on ticks, halfway between two (ties), off the ends, and at random.
    u_t0 = np.r_[t[::37], (t[0:-4:4][:50] + t[4::4][:50]) // 2, t[0] - 10**8, t[-1] + 3 * 10**7,
                 rng.integers(t[0] - 10**9, t[-1] + 10**9, 60)].astype(np.int64)
    hist = np.arange(-5, 1, dtype=np.int64) * 500_000_000
    sig_ids = ["s1", "s2", "s9", "s3"]  # s7 has no geometry, s9 no observations
    enc = _encode(tl.signal_id)
    assert enc.period == 4
    grid = lights._grid_light_states(tl, enc, sig_ids, u_t0, hist, round(tolerance_s * 1e9))
    assert grid is not None
    general = lights.light_states(tl, sig_ids, u_t0, hist, cfg)  # no encoding given: the general path
    np.testing.assert_array_equal(grid, general)
    np.testing.assert_array_equal(lights.light_states(tl, sig_ids, u_t0, hist, cfg, sig_enc=enc), general)
    assert (general > 0).any() and (general == 0).any()


def test_a_signal_table_that_is_no_grid_takes_the_general_lookup() -> None:
    rng = np.random.default_rng(3)
    tl = _light_table(50, ["a", "b", "c"], rng)
    hist = np.arange(-5, 1, dtype=np.int64) * 500_000_000
    u_t0 = tl.timestamp_ns[::7].copy()
    tol = 60_000_000
    gap = type(tl)(**{k: np.delete(getattr(tl, k), 4) for k in ("log_id", "timestamp_ns", "signal_id", "lane_ids",
                                                                 "state", "source_state")})  # one row missing
    assert lights._grid_light_states(gap, _encode(gap.signal_id), ["a", "b"], u_t0, hist, tol) is None
    same_time = type(tl)(**{**{k: getattr(tl, k) for k in ("log_id", "signal_id", "lane_ids", "state",
                                                            "source_state")},
                            "timestamp_ns": tl.timestamp_ns + np.tile([0, 0, 1], 50)})  # one tick, two times
    assert lights._grid_light_states(same_time, _encode(same_time.signal_id), ["a"], u_t0, hist, tol) is None
