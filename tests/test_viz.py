"""rotr-data show: the scene PNG, predictions overlay, the channel grid and one-line errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

matplotlib = pytest.importorskip("matplotlib")
import matplotlib.image as mpimg  # noqa: E402


def tiny_dataset_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The 2-minute sample-world dataset, built once per session (shared by the viz test modules)."""
    from rotr_data.build import BuildOptions, build
    from rotr_data.config import load_recipe

    out = tmp_path_factory.getbasetemp() / "viz_tiny_dataset"
    if not (out / "events.parquet").exists():
        build(BuildOptions([], out, load_recipe("sample_world_tiny"), workers=1, quiet=True))
    _ensure_shards(out)
    return out


def _ensure_shards(out: Path) -> None:
    """Rasterize ``out`` when its manifest has no shards, so that no test here skips for want of them."""
    from rotr_data.canonical.io import read_json

    if "rasterize" in read_json(out / "manifest.json").get("stages", {}):
        return
    from rotr_data.executor import LocalProcessExecutor
    from rotr_data.raster.spec import RasterConfig
    from rotr_data.stages.normalize import run_normalize
    from rotr_data.stages.rasterize import run_rasterize

    ex = LocalProcessExecutor(1, quiet=True)
    run_normalize(out, RasterConfig(), ex)
    run_rasterize(out, RasterConfig(), ex, quiet=True)


@pytest.fixture(scope="session")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_dataset_dir(tmp_path_factory)


@pytest.fixture(scope="session")
def moving_event(tiny: Path) -> str:
    """An event whose target moves (so its future and velocity line are visible)."""
    ev = pq.read_table(tiny / "events.parquet").to_pydict()
    for eid, man, v in zip(ev["event_id"], ev["maneuver"], ev["speed_mps"]):
        if man != "stationary" and v > 1.0:
            return eid
    return ev["event_id"][0]


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "rotr_data.cli", *args], capture_output=True, text=True, timeout=120)


def _rgb(path: Path) -> np.ndarray:
    img = mpimg.imread(path)
    return (img[..., :3] * 255).round().astype(np.int16)


def test_show_writes_scene(tiny: Path, moving_event: str, tmp_path: Path) -> None:
    out = tmp_path / "event.png"
    res = run_cli("show", str(tiny), moving_event, "-o", str(out), "--no-grid")
    assert res.returncode == 0, res.stderr
    img = _rgb(out)
    assert img.shape == (800, 800, 3)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    red = (r > 230) & (g < 40) & (b < 40)  # the target box, pure red
    blue = (b > 170) & (r < 60) & (g > 50) & (g < 110)  # vehicle boxes (#1f4fd8)
    c = 400
    assert red[c - 40:c + 40, c - 40:c + 40].sum() > 50, "no red target pixels near the image centre"
    assert blue.sum() > 200, "no blue vehicle pixels"
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50  # map, boxes, trails: not a blank canvas


def test_show_is_deterministic(tiny: Path, moving_event: str, tmp_path: Path) -> None:
    from rotr_data.viz import load_event
    from rotr_data.viz.show import render_event

    ctx = load_event(tiny, moving_event)
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    render_event(ctx, a)
    render_event(ctx, b)
    assert a.read_bytes() == b.read_bytes()
    assert b"Software" not in a.read_bytes()[:4096]


def test_show_heading_align_and_predictions(tiny: Path, moving_event: str, tmp_path: Path) -> None:
    from rotr_data.viz import load_event
    from rotr_data.viz.show import read_predictions, render_event

    ctx = load_event(tiny, moving_event, align="heading")
    rows = ctx.target_rows()
    tr = ctx.log.tracks
    rows_data: dict[str, list] = {c: [] for c in ("event_id", "mode", "prob", "step", "x_map", "y_map",
                                                   "sigma_x_map", "sigma_y_map", "rho")}
    for mode, (prob, lat) in enumerate([(0.6, 0.0), (0.3, 3.0), (0.1, -3.0)]):
        for step in range(1, 6):
            r = rows[np.argmin(np.abs(tr.timestamp_ns[rows] - (ctx.t0_ns + step * 1_000_000_000)))]
            rows_data["event_id"].append(ctx.event_id)
            rows_data["mode"].append(mode)
            rows_data["prob"].append(prob)
            rows_data["step"].append(step)
            rows_data["x_map"].append(float(tr.x_m[r]) + lat * step / 5)
            rows_data["y_map"].append(float(tr.y_m[r]))
            rows_data["sigma_x_map"].append(0.3 * step)
            rows_data["sigma_y_map"].append(0.2 * step)
            rows_data["rho"].append(0.3)
    pfile = tmp_path / "preds.parquet"
    pq.write_table(pa.table(rows_data), pfile)
    modes = read_predictions(pfile, ctx.event_id)
    assert [m["mode"] for m in modes] == [0, 1, 2] and modes[0]["xy"].shape == (5, 2)
    info = render_event(ctx, tmp_path / "p.png", predictions=pfile, top_k=2)
    assert info.n_modes == 2 and info.size_px == (800, 800)
    res = run_cli("show", str(tiny), ctx.event_id, "-o", str(tmp_path / "q.png"), "--no-grid",
                  "--predictions", str(tmp_path / "missing.parquet"))
    assert res.returncode == 2 and res.stderr.count("\n") == 1 and "predictions file not found" in res.stderr


def test_channel_grid_tiles(tmp_path: Path) -> None:
    from rotr_data.raster.spec import channel_table
    from rotr_data.viz.show import frame_labels, render_channel_grid

    rng = np.random.default_rng(0)
    tensor = np.zeros((6, 20, 128, 128), dtype=np.float32)
    tensor[:, :14, 64, 64] = rng.normal(size=(6, 14))
    tensor[:, 14:, 30:90, 40:60] = 1.0
    names = [c.name for c in channel_table()]
    out = tmp_path / "grid.png"
    titles = render_channel_grid(tensor, out, channel_names=names, frame_labels=frame_labels(6))
    assert len(titles) == 6 and all(len(row) == 20 for row in titles)
    assert titles[0][17] == "17 road_R" and titles[5][0] == "0 target_vx"
    img = mpimg.imread(out)
    assert img.shape[1] > 22 * 128 and img.shape[0] > 6 * 128  # every tile (20 + D, R) at least raster size
    assert frame_labels(6) == ["t0-2.5 s", "t0-2.0 s", "t0-1.5 s", "t0-1.0 s", "t0-0.5 s", "t0"]
    with pytest.raises(ValueError, match=r"\(T, 20, H, W\)"):
        render_channel_grid(np.zeros((6, 19, 8, 8)), out)


def test_channel_names_fall_back_to_spec(tiny: Path) -> None:
    from rotr_data.viz.show import manifest_channel_names

    names = manifest_channel_names(tiny)
    assert len(names) == 20 and names[0] == "target_vx" and names[19] == "road_B"


def test_show_grid_from_shards(tiny: Path, moving_event: str, tmp_path: Path) -> None:
    """With shards, the default run writes <stem>_channels.png; without them it warns and still succeeds.

    The shards are built here when the dataset lacks them, so this test never skips."""
    from rotr_data.canonical.io import read_json
    from rotr_data.viz.show import load_event_tensor

    _ensure_shards(tiny)
    out = tmp_path / "e.png"
    res = run_cli("show", str(tiny), moving_event, "-o", str(out))
    assert res.returncode == 0, res.stderr
    assert "channel grid skipped" not in res.stderr
    tensor = load_event_tensor(tiny, moving_event)
    assert tensor.ndim == 4 and tensor.shape[1] == 20 and tensor.dtype == np.float32
    assert (tmp_path / "e_channels.png").exists()
    # Without shards the scene is still drawn, with a warning instead of the grid.
    bare = tmp_path / "bare"
    bare.mkdir()
    import shutil

    for name in ("events.parquet", "canonical"):
        (shutil.copytree if (tiny / name).is_dir() else shutil.copy)(tiny / name, bare / name)
    manifest = read_json(tiny / "manifest.json")
    manifest["stages"].pop("rasterize")
    (bare / "manifest.json").write_text(__import__("json").dumps(manifest))
    res = run_cli("show", str(bare), moving_event, "-o", str(tmp_path / "b.png"))
    assert res.returncode == 0, res.stderr
    assert "channel grid skipped" in res.stderr and not (tmp_path / "b_channels.png").exists()


@pytest.mark.parametrize("args, needle", [
    (("show", "{ds}", "not-an-event"), "no event 'not-an-event' in"),
    (("show", "{missing}", "abc"), "no such dataset folder"),
    (("export-mcap", "{ds}", "nope", "-o", "{tmp}/x.mcap"), "no event or log 'nope' in"),
    (("export-mcap", "{missing}", "nope", "-o", "{tmp}/x.mcap"), "no such dataset folder"),
])
def test_bad_ids_are_one_line_errors(tiny: Path, tmp_path: Path, args: tuple[str, ...], needle: str) -> None:
    subst = {"ds": str(tiny), "missing": str(tmp_path / "no_such_dataset"), "tmp": str(tmp_path)}
    res = run_cli(*(a.format(**subst) for a in args))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], res.stderr
    if "no event" in needle:
        assert "events.parquet" in lines[0]


def test_help_has_examples() -> None:
    for cmd in ("show", "export-mcap"):
        res = run_cli(cmd, "--help")
        assert res.returncode == 0 and "Examples:" in res.stdout


def test_agent_counts_agree_with_events_and_raster(tiny: Path, tmp_path: Path) -> None:
    """The drawing's count is the events table's n_agents, and the raster marks what the documented rule says."""
    from rotr_data.viz import event_context, load_log
    from rotr_data.viz.show import load_event_tensor, raster_others, render_event

    rows = pq.read_table(tiny / "events.parquet").to_pylist()[:12]
    log, vmap = load_log(tiny, rows[0]["log_id"])
    checked = 0
    for r in rows:
        if r["log_id"] != rows[0]["log_id"]:
            continue
        info = render_event(event_context(tiny, r, log, vmap), tmp_path / "count.png", size_px=200,
                            thumbnail=True)
        assert info.n_agents == r["n_agents"]
        assert info.n_drawn >= info.n_agents  # boxes just outside the window are drawn, not counted
        tensor = load_event_tensor(tiny, r["event_id"])  # the fixture built the shards
        assert raster_others(tensor) <= info.raster_others  # shared centre pixels can only merge marks
        checked += raster_others(tensor) == info.raster_others
    assert checked >= 5


def test_show_colours_lanes_by_light_state(tiny: Path, tmp_path: Path) -> None:
    from rotr_data.viz import lane_lights, load_event
    from rotr_data.viz.show import LIGHT_COLORS, render_event

    ev = pq.read_table(tiny / "events.parquet").to_pydict()
    eid = next(e for e, s in zip(ev["event_id"], ev["tl_state"]) if s)
    ctx = load_event(tiny, eid)
    out = tmp_path / "lights.png"
    info = render_event(ctx, out)
    truth = lane_lights(ctx.log, ctx.vmap, ctx.t0_ns)
    assert info.lights and set(info.lights) <= set(truth.values())
    img = _rgb(out)
    for state in info.lights:
        rgb = np.array([int(LIGHT_COLORS[state][i:i + 2], 16) for i in (1, 3, 5)])
        near = (np.abs(img - rgb).max(axis=-1) < 40).sum()
        assert near > 100, f"no {state} lane pixels"


def test_channel_grid_composes_d_and_r(tmp_path: Path) -> None:
    from rotr_data.viz.show import render_channel_grid

    tensor = np.zeros((2, 20, 64, 64), dtype=np.float32)
    tensor[:, 14, :32] = 1.0  # D red on the top half
    tensor[:, 19, :, 32:] = 1.0  # R blue on the right half
    out = tmp_path / "g.png"
    render_channel_grid(tensor, out, tile_px=100)
    img = _rgb(out)
    red = (img[..., 0] > 200) & (img[..., 1] < 40) & (img[..., 2] < 40)
    blue = (img[..., 2] > 200) & (img[..., 0] < 40) & (img[..., 1] < 40)
    # Only the composed tiles are coloured (the channel tiles are grey), in the last two columns.
    w = img.shape[1]
    assert red.sum() > 1000 and blue.sum() > 1000
    assert np.flatnonzero(red.any(axis=0)).min() > w * 0.8 and np.flatnonzero(blue.any(axis=0)).min() > w * 0.85
