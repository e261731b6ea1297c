"""Draw one event as in Figure 1 of the paper, and the grid of its raster channels.

``render_event`` draws from the canonical tables and the events table only (never raw sources), in the
event's raster frame (origin at the target's t0 position; map-aligned by default, like the raster), over a
window of ``extent_m`` (50 m) centred on the target:

* road map on a pale off-road background: drivable area, lane surfaces, intersection polygons, crosswalks,
  lane boundaries (solid, dashed, double, curb; virtual boundaries are not painted), stop lines (dark red)
  and yield lines (gold);
* traffic lights at t0: every lane a signal governs (``rotr_data.viz.lane_signals``: its approach lanes and
  the junction lane connections leaving them) has its centreline drawn in the light's colour (go green,
  yield amber, stop red, unknown grey), and the junction connections are filled in that colour, as the
  raster's light masks;
* entities at t0 as oriented boxes coloured by class (vehicles blue, pedestrians magenta, cyclists orange,
  unknown grey, ego green from the canonical ego table) with their history trail (t0 - 2.5 s … t0) and a
  velocity line from the box centre to where the velocity takes it in 1 s;
* the target in red with its true future in pink (t0 + 1 … t0 + 5 s, dots at the 1 Hz control points);
* optionally a model's predictions (see :func:`read_predictions` for the file format).

Agent counts (title, :class:`RenderInfo` and the CLI agree): ``n_agents`` is the events stage's rule, the
other *tracks* whose centre at t0 (nearest row within ±50 ms) lies in the map-axis-aligned square of the
raster extent around the target; the ego is not a track and is reported apart (``ego_in_window``). The
raster's state channels 7-13 mark ``n_agents`` other entities, plus the ego when it is inside the square and
moving (``include_ego``, the default; the ego table has no acceleration or covariance, so a stopped ego has an
all-zero state and leaves no mark): :attr:`RenderInfo.raster_others`. Entities whose centres share a pixel
add up there and count once. Boxes up to 10 m outside the window are drawn too (they are cut at the edge) but not
counted; under ``align="heading"`` the drawn window is rotated, so a box near a corner may be drawn and not
counted or the reverse.

``render_channel_grid`` draws a (T, 20, H, W) tensor as T rows (frames) x 20 columns (channels), followed by
two composed colour tiles per frame: D (channels 14-16 as one RGB image) and R (17-19).
"""

from __future__ import annotations

import shlex
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless and deterministic; must precede pyplot

import matplotlib.pyplot as plt
import numpy as np
import zstandard
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.lines import Line2D
from matplotlib.patches import Ellipse, Patch

from rotr_data.errors import InputError
from rotr_data.geometry.se2 import box_corners
from rotr_data.manifest import has_manifest, read_manifest
from rotr_data.raster.spec import channel_table, dynamic_lut, road_lut
from rotr_data.shards import Shard, ShardRef
from rotr_data.viz import (
    EGO_LENGTH_M,
    EGO_WIDTH_M,
    NS,
    EventContext,
    agents_in_window,
    check_dataset,
    crop_geometry,
    ego_at,
    find_event,
    lane_lights,
    lane_polylines,
    map_geometry,
    nearest_rows,
    to_frame,
    track_ids,
)
from rotr_data.viz.grid import PNG_METADATA, frame_labels, render_channel_grid  # noqa: F401  (public names)
from rotr_data.viz.predictions import PREDICTION_COLUMNS, read_predictions  # noqa: F401  (public names)

CLASS_COLORS: dict[str, str] = {
    "vehicle": "#1f4fd8",
    "bus_truck": "#1f4fd8",
    "motorcyclist": "#1f4fd8",
    "pedestrian": "#e000e0",
    "cyclist": "#ff8c00",
    "unknown": "#7f7f7f",
}
"""Box colours by canonical class (as the raster's dynamic channels: vehicles blue, pedestrians magenta,
cyclists orange)."""
EGO_COLOR = "#16a34a"
TARGET_COLOR = "#ff0000"
FUTURE_COLOR = "#ff8fc8"
PREDICTION_COLORS = ("#7c3aed", "#0d9488", "#a16207", "#475569", "#be185d", "#15803d")

LIGHT_COLORS: dict[str, str] = {"go": "#1fa83a", "yield": "#f2b200", "stop": "#e0161b", "unknown": "#8a8a8a"}
"""Light-state colours of governed lanes (the raster's go green, yield yellow, stop red; unknown grey)."""
OFFROAD_COLOR = "#eef0e6"
"""Background outside the drivable area: a pale green-grey, so the road greys stand out against it."""

MAP_STYLE: dict[str, dict[str, Any]] = {
    "boundary_solid": {"colors": "#3a3a3a", "linewidths": 1.2, "linestyles": "solid"},
    "boundary_dashed": {"colors": "#ffffff", "linewidths": 1.2, "linestyles": (0, (4, 4))},
    "boundary_double_solid": {"colors": "#b08800", "linewidths": 2.2, "linestyles": "solid"},
    "boundary_solid_dashed": {"colors": "#606060", "linewidths": 1.2, "linestyles": (0, (8, 3))},
    "boundary_dashed_solid": {"colors": "#606060", "linewidths": 1.2, "linestyles": (0, (8, 3))},
    "boundary_curb": {"colors": "#202020", "linewidths": 2.0, "linestyles": "solid"},
    "boundary_unknown": {"colors": "#909090", "linewidths": 0.8, "linestyles": "solid"},
    "stop_line": {"colors": "#8b0000", "linewidths": 3.0, "linestyles": "solid"},
    "yield_line": {"colors": "#e0b000", "linewidths": 3.0, "linestyles": (0, (2, 2))},
}
"""Line styles of map polylines; ``boundary_virtual`` is deliberately absent (no paint on the road)."""


@dataclass
class RenderInfo:
    """What :func:`render_event` drew (for tests and the CLI summary)."""

    path: Path
    size_px: tuple[int, int]
    """(width, height) of the PNG."""
    n_agents: int
    """Other tracks in the raster's map-aligned square at t0 (the events stage's ``n_agents`` rule; no ego)."""
    n_modes: int
    """Prediction modes drawn."""
    n_drawn: int = 0
    """Other tracks drawn (also those up to 10 m outside the window, cut at its edge)."""
    ego_in_window: bool = False
    """Whether the ego's centre lies in the same square (the raster then holds ``n_agents`` + 1 others)."""
    lights: dict[str, int] = field(default_factory=dict)
    """Governed lanes drawn per light state."""
    ego_moving: bool = False
    """Whether the ego's speed at t0 is non-zero (only then does it leave a mark in the state channels)."""

    @property
    def raster_others(self) -> int:
        """Other entities the raster's state channels 7-13 mark at t0 by the documented rule (module docstring)."""
        return self.n_agents + int(self.ego_in_window and self.ego_moving)


# ----------------------------------------------------------------------------------------- geometry
def _frame_yaw(ctx: EventContext, yaw_map: np.ndarray) -> np.ndarray:
    """Map-frame yaw -> raster-frame yaw."""
    return np.asarray(yaw_map) - np.arctan2(-ctx.rot[1, 0], ctx.rot[0, 0])


# ---------------------------------------------------------------------------------------- predictions
def _cov_ellipse(center: np.ndarray, cov: np.ndarray, **kw: Any) -> Ellipse | None:
    """1-sigma ellipse of a 2x2 covariance (m^2) at ``center`` (m)."""
    if not np.isfinite(cov).all():
        return None
    vals, vecs = np.linalg.eigh(cov)
    vals = np.clip(vals, 0.0, None)
    angle = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
    return Ellipse(tuple(center), 2 * np.sqrt(vals[1]), 2 * np.sqrt(vals[0]), angle=angle, **kw)


# ------------------------------------------------------------------------------------------ the scene
def _draw_map(ax: plt.Axes, ctx: EventContext, half: float) -> None:
    geom = crop_geometry(map_geometry(ctx.vmap), ctx.origin, ctx.rot, half * 1.5)
    fills = (
        ("drivable_area", {"facecolors": "#c4c4c4", "edgecolors": "none"}),
        ("lane_surface", {"facecolors": "#a9a9a9", "edgecolors": "none"}),
        ("intersection", {"facecolors": "#e9d9a6", "edgecolors": "#a8894a", "linewidths": 0.9, "alpha": 0.55}),
        ("crosswalk", {"facecolors": "#f4f4f4", "edgecolors": "#6a6a6a", "linewidths": 0.8, "hatch": "////"}),
    )
    for z, (kind, style) in enumerate(fills):
        if geom.get(kind):
            ax.add_collection(PolyCollection(geom[kind], closed=True, zorder=1 + z * 0.1, **style))
    for kind, style in MAP_STYLE.items():
        if geom.get(kind):
            ax.add_collection(LineCollection(geom[kind], zorder=2, capstyle="butt", **style))


def _draw_lights(ax: plt.Axes, ctx: EventContext, half: float) -> dict[str, int]:
    """Colour every lane governed by a light at t0 (see the module docstring); returns lanes per state."""
    lights = lane_lights(ctx.log, ctx.vmap, ctx.t0_ns)
    if not lights:
        return {}
    ids, centre, surface = lane_polylines(ctx.vmap)
    junction = ctx.vmap.lanes.column("is_intersection").to_pylist()
    drawn: dict[str, int] = {}
    for state, color in LIGHT_COLORS.items():
        pick = [i for i, lid in enumerate(ids) if lights.get(lid) == state]
        lines = [to_frame(centre[i], ctx.origin, ctx.rot) for i in pick if len(centre[i]) >= 2]
        lines = [q for q in lines if (np.abs(q) <= half * 1.5).any()]
        polys = [to_frame(surface[i], ctx.origin, ctx.rot) for i in pick if junction[i] and len(surface[i]) >= 3]
        polys = [q for q in polys if (np.abs(q) <= half * 1.5).any()]
        if polys:
            ax.add_collection(PolyCollection(polys, closed=True, facecolors=color, edgecolors="none", alpha=0.22,
                                             zorder=2.5))
        if lines:
            ax.add_collection(LineCollection(lines, colors=color, linewidths=1.6, alpha=0.85, zorder=2.6,
                                             capstyle="round"))
            drawn[state] = len(lines)
    return drawn


def _draw_agent(ax: plt.Axes, xy: np.ndarray, yaw: float, length: float, width: float, vel: np.ndarray,
                trail: np.ndarray, color: str, z: float) -> None:
    """One box (raster frame, m), its history trail and its 1-second velocity line."""
    if len(trail) >= 2:
        ax.plot(trail[:, 0], trail[:, 1], color=color, lw=1.6, alpha=0.55, zorder=z - 0.2, solid_capstyle="round")
    corners = box_corners(xy[0], xy[1], yaw, length, width)[0]
    # The target gets a white halo under a black edge so it stands out from red light lanes and stop lines.
    if color == TARGET_COLOR:
        ax.add_patch(plt.Polygon(corners, closed=True, facecolor="none", edgecolor="white", lw=3.0, zorder=z - 0.01))
    ax.add_patch(plt.Polygon(corners, closed=True, facecolor=color, edgecolor="black",
                             lw=1.1 if color == TARGET_COLOR else 0.6, alpha=0.9 if color != TARGET_COLOR else 1.0,
                             zorder=z))
    # A heading tick from the centre to the front edge keeps the orientation readable for square-ish boxes.
    front = (corners[0] + corners[3]) / 2
    ax.plot([xy[0], front[0]], [xy[1], front[1]], color="white", lw=0.8, zorder=z + 0.05)
    if np.isfinite(vel).all() and np.hypot(*vel) > 0.05:
        ax.plot([xy[0], xy[0] + vel[0]], [xy[1], xy[1] + vel[1]], color="black", lw=1.0, zorder=z + 0.1)


def _scene_axes(ctx: EventContext, half: float, size_px: int, dpi: int, margin: float, thumbnail: bool
                ) -> tuple[Any, plt.Axes]:
    """The figure and the axes of the scene: the raster frame's square of half-size ``half`` (m)."""
    fig = plt.figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
    ax = fig.add_axes((margin, margin, 1 - 2 * margin, 1 - 2 * margin))
    ax.set_xlim(-half, half)
    ax.set_ylim(-half, half)
    ax.set_aspect("equal")
    ax.set_facecolor(OFFROAD_COLOR)
    if thumbnail:
        ax.set_xticks([])
        ax.set_yticks([])
    else:
        ax.tick_params(labelsize=7)
        frame_name = "map-aligned" if ctx.align == "map" else "target heading = +x"
        ax.set_xlabel(f"x (m, raster frame: {frame_name})", fontsize=7, labelpad=1)
        ax.set_ylabel("y (m)", fontsize=7, labelpad=1)
    return fig, ax


def _draw_tracks(ax: plt.Axes, ctx: EventContext, half: float, t_hist: int) -> tuple[int, int]:
    """Every track at t0 within 10 m of the window, with its history trail from ``t_hist``: (n_agents, n_drawn)."""
    tr = ctx.log.tracks
    t0 = ctx.t0_ns
    # History trails come from every row in [t0 - history, t0] (10 Hz logs give smooth trails).
    hist_rows = np.flatnonzero((tr.timestamp_ns >= t_hist) & (tr.timestamp_ns <= t0))
    hist_rows = hist_rows[np.argsort(tr.timestamp_ns[hist_rows], kind="stable")]
    ids = track_ids(tr)
    hist_ids = ids[hist_rows]
    rows0 = nearest_rows(tr.timestamp_ns, tr.track_id, t0)
    n_agents = len(agents_in_window(tr, rows0, ctx.track_id, ctx.origin, half))
    yaw_off = _frame_yaw(ctx, 0.0)
    n_drawn = 0
    for r in rows0:
        tid = ids[r]
        is_target = tid == ctx.track_id
        xy = to_frame(np.array([tr.x_m[r], tr.y_m[r]]), ctx.origin, ctx.rot)
        if not is_target and (np.abs(xy) > half + 10).any():
            continue
        hr = hist_rows[hist_ids == tid]
        trail = to_frame(np.stack([tr.x_m[hr], tr.y_m[hr]], -1), ctx.origin, ctx.rot)
        vel = np.array([tr.vx_mps[r], tr.vy_mps[r]], dtype=np.float64) @ ctx.rot.T
        color = TARGET_COLOR if is_target else CLASS_COLORS.get(str(tr.object_class[r]), CLASS_COLORS["unknown"])
        _draw_agent(ax, xy, float(tr.yaw_rad[r] + yaw_off), float(tr.length_m[r]), float(tr.width_m[r]), vel, trail,
                    color, 6.0 if is_target else 4.0)
        n_drawn += 0 if is_target else 1
    return n_agents, n_drawn


def _draw_ego(ax: plt.Axes, ctx: EventContext, half: float, t_hist: int) -> tuple[bool, bool]:
    """The ego at t0 with its trail: (its centre lies in the window's square, it moves)."""
    eg = ctx.log.ego
    t0 = ctx.t0_ns
    ie = ego_at(eg, t0)
    if ie is None:
        return False, False
    ego_in = bool(abs(eg.x_m[ie] - ctx.origin[0]) <= half and abs(eg.y_m[ie] - ctx.origin[1]) <= half)
    ego_moving = bool(np.hypot(eg.vx_mps[ie], eg.vy_mps[ie]) > 0)
    hr = np.flatnonzero((eg.timestamp_ns >= t_hist) & (eg.timestamp_ns <= t0))
    trail = to_frame(np.stack([eg.x_m[hr], eg.y_m[hr]], -1), ctx.origin, ctx.rot)
    xy = to_frame(np.array([eg.x_m[ie], eg.y_m[ie]]), ctx.origin, ctx.rot)
    vel = np.array([eg.vx_mps[ie], eg.vy_mps[ie]], dtype=np.float64) @ ctx.rot.T
    _draw_agent(ax, xy, float(eg.yaw_rad[ie] + _frame_yaw(ctx, 0.0)), EGO_LENGTH_M, EGO_WIDTH_M, vel, trail,
                EGO_COLOR, 5.0)
    return ego_in, ego_moving


def _draw_future(ax: plt.Axes, ctx: EventContext, future_s: float) -> None:
    """True future: the dense path in pink and the 1 Hz control points t0+1 … t0+future_s as dots."""
    tr = ctx.log.tracks
    t0 = ctx.t0_ns
    rows = ctx.target_rows()
    fut = rows[(tr.timestamp_ns[rows] > t0) & (tr.timestamp_ns[rows] <= t0 + round(future_s * NS) + NS // 20)]
    if not len(fut):
        return
    path = to_frame(np.stack([tr.x_m[np.r_[ctx.target_row, fut]], tr.y_m[np.r_[ctx.target_row, fut]]], -1),
                    ctx.origin, ctx.rot)
    ax.plot(path[:, 0], path[:, 1], color=FUTURE_COLOR, lw=2.5, zorder=5.5, solid_capstyle="round")
    steps = np.arange(1, round(future_s) + 1)
    pts = []
    for k in steps:
        near = rows[np.argmin(np.abs(tr.timestamp_ns[rows].astype(np.int64) - (t0 + k * NS)))]
        if abs(int(tr.timestamp_ns[near]) - (t0 + k * NS)) <= NS // 20:
            pts.append([tr.x_m[near], tr.y_m[near]])
    if pts:
        q = to_frame(np.asarray(pts), ctx.origin, ctx.rot)
        ax.scatter(q[:, 0], q[:, 1], s=22, color=FUTURE_COLOR, edgecolors="#c0307a", linewidths=0.8, zorder=5.6)


def _draw_predictions(ax: plt.Axes, ctx: EventContext, predictions: Path, top_k: int, handles: list[Any]) -> int:
    """The ``top_k`` most probable predicted modes with their 1-sigma ellipses (legend entries appended to
    ``handles``): the number drawn."""
    modes = read_predictions(predictions, ctx.event_id)[:top_k]
    pmax = max(m["prob"] for m in modes) or 1.0
    for i, m in enumerate(modes):
        color = PREDICTION_COLORS[i % len(PREDICTION_COLORS)]
        alpha = 0.3 + 0.7 * m["prob"] / pmax
        xy = to_frame(m["xy"], ctx.origin, ctx.rot)
        line = np.vstack([[0.0, 0.0], xy])
        ax.plot(line[:, 0], line[:, 1], color=color, lw=1.8, alpha=alpha, zorder=7, marker="o", ms=2.5)
        cov = ctx.rot @ m["cov"] @ ctx.rot.T
        for c_xy, c in zip(xy, cov):
            e = _cov_ellipse(c_xy, c, facecolor="none", edgecolor=color, lw=0.9, alpha=alpha, zorder=7)
            if e is not None:
                ax.add_patch(e)
        label = f"mode {m['mode']} p={m['prob']:.2f}"
        handles.append(Line2D([], [], color=color, alpha=alpha, lw=1.8, label=label))
    return len(modes)


def _legend_handles(lights: dict[str, int], future_s: float) -> list[Any]:
    handles = [Patch(color=CLASS_COLORS["vehicle"], label="vehicle"),
               Patch(color=CLASS_COLORS["pedestrian"], label="pedestrian"),
               Patch(color=CLASS_COLORS["cyclist"], label="cyclist"),
               Patch(color=EGO_COLOR, label="ego"), Patch(color=TARGET_COLOR, label="target"),
               Line2D([], [], color=FUTURE_COLOR, lw=2.5, label=f"true future ({future_s:g} s)"),
               Line2D([], [], color="black", lw=1.0, label="velocity (1 s)")]
    return handles + [Line2D([], [], color=LIGHT_COLORS[k], lw=2.2, label=f"lane light: {k}") for k in lights]


def _title(ctx: EventContext, n_agents: int, ego_in: bool, extent_m: float) -> str:
    ev, t0 = ctx.event, ctx.t0_ns
    ego_txt = " + ego" if ego_in else " (ego outside)"
    return (f"event {ctx.event_id}  ·  log {ev['log_id']}  ·  t0 {t0 / NS:.1f} s  ·  {ev.get('split') or '-'}  ·  "
            f"{ev['intersection_id']}\n"
            f"target {ev['object_class']} {ctx.track_id[:8]}  ·  {ev['maneuver']}  ·  "
            f"{float(ev['speed_mps']):.1f} m/s  ·  light {ev.get('tl_state') or 'none'}  ·  "
            f"{n_agents} other agents in the {extent_m:g} m square{ego_txt}")


def render_event(ctx: EventContext, out_path: Path, *, predictions: Path | None = None, top_k: int = 3,
                 extent_m: float = 50.0, size_px: int = 800, history_s: float = 2.5,
                 future_s: float = 5.0, thumbnail: bool = False) -> RenderInfo:
    """Draw the event's scene into ``out_path`` (PNG, ``size_px`` x ``size_px``).

    The view is the raster frame of ``ctx`` (metres, target at (0, 0)), ``extent_m`` wide. The image centre
    is the target's t0 position: the axes are placed with equal margins on every side. ``thumbnail`` draws
    the scene alone (no title, legend or axis labels) for galleries.
    """
    half = extent_m / 2
    dpi = 100
    margin = 0.01 if thumbnail else 0.07
    fig, ax = _scene_axes(ctx, half, size_px, dpi, margin, thumbnail)
    _draw_map(ax, ctx, half)
    lights = _draw_lights(ax, ctx, half)
    t_hist = ctx.t0_ns - round(history_s * NS)
    n_agents, n_drawn = _draw_tracks(ax, ctx, half, t_hist)
    ego_in, ego_moving = _draw_ego(ax, ctx, half, t_hist)
    _draw_future(ax, ctx, future_s)
    handles = _legend_handles(lights, future_s)
    n_modes = 0 if predictions is None else _draw_predictions(ax, ctx, predictions, top_k, handles)
    if not thumbnail:
        ax.legend(handles=handles, loc="lower left", fontsize=6.5, framealpha=0.85, ncol=2)
        fig.text(0.5, 1 - margin / 2, _title(ctx, n_agents, ego_in, extent_m), ha="center", va="center", fontsize=7.5)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=dpi, metadata=PNG_METADATA)
    w, h = fig.canvas.get_width_height()
    plt.close(fig)
    return RenderInfo(out_path, (w, h), n_agents, n_modes, n_drawn, ego_in, lights, ego_moving)


# ------------------------------------------------------------------------------------- channel grid
def manifest_channel_names(dataset_dir: Path | None) -> list[str]:
    """Channel names from the dataset manifest's channel table, else from ``rotr_data.raster.spec``.

    The manifest is searched for a list of 20 objects with ``index`` and ``name`` (wherever the rasterize
    stage records it), so this does not depend on where exactly that table sits.
    """

    def find(obj: Any) -> list[str] | None:
        if isinstance(obj, list) and len(obj) == 20 and all(isinstance(o, dict) and "name" in o for o in obj):
            return [str(o["name"]) for o in sorted(obj, key=lambda o: o.get("index", 0))]
        items = obj.values() if isinstance(obj, dict) else obj if isinstance(obj, list) else []
        for v in items:
            got = find(v)
            if got:
                return got
        return None

    if dataset_dir is not None and has_manifest(dataset_dir):
        got = find(read_manifest(dataset_dir).stages.to_json())
        if got:
            return got
    return [c.name for c in channel_table()]


def decode_event_tensor(layers: np.ndarray, target_state: np.ndarray, target_pix: np.ndarray,
                        others_index: np.ndarray, others_state: np.ndarray) -> np.ndarray:
    """Dense ``(T, 20, H, W)`` float32 tensor from the compact shard columns (``rotr_data.shards`` format).

    Values are physical (unscaled: m/s, m/s^2, Frobenius norms), which is what a person checks against the
    scene; the loaders divide channels 0-13 by the dataset's scales for training. Channels 14-19 are the
    dynamic (D) and road (R) RGB images in [0, 1], composed with the spec's lookup tables.
    """

    t_n, h, w = layers.shape[0] - 1, layers.shape[1], layers.shape[2]
    out = np.zeros((t_n, 20, h, w), dtype=np.float32)
    tp = np.asarray(target_pix).reshape(t_n)
    ok = tp >= 0
    fr = np.flatnonzero(ok)
    out[fr[:, None], np.arange(7)[None, :], (tp[ok] // w)[:, None], (tp[ok] % w)[:, None]] = \
        np.asarray(target_state).reshape(t_n, 7)[ok]
    idx = np.asarray(others_index, dtype=np.int64)
    st = np.asarray(others_state, dtype=np.float32).reshape(-1, 7)
    ft, rem = idx // (h * w), idx % (h * w)
    out[ft[:, None], 7 + np.arange(7)[None, :], (rem // w)[:, None], (rem % w)[:, None]] = st
    out[:, 14:17] = dynamic_lut()[layers[1:]].transpose(0, 3, 1, 2) / 255.0
    out[:, 17:20] = (road_lut()[layers[0]].transpose(2, 0, 1) / 255.0)[None]
    return out


def load_event_tensor(dataset_dir: Path, event_id: str) -> np.ndarray:
    """The event's input tensor ``(T, 20, H, W)`` float32 (physical values), decoded from its shard.

    The shards listed in ``manifest.json`` (``stages.rasterize.shards``) of the event's split are searched
    for ``event_id`` with :class:`rotr_data.shards.Shard` and the row is densified with
    :func:`decode_event_tensor`. Raises :class:`InputError` when the dataset was not rasterized or the
    event is in no shard.
    """
    d = check_dataset(dataset_dir)
    ras = read_manifest(d).stages.entry_json("rasterize") if has_manifest(d) else None
    if not ras or not ras.get("shards"):
        raise InputError(f"{d}: no shards (the rasterize stage was not run; "
                         f"`rotr-data rasterize {shlex.quote(str(d))}`)")
    row = find_event(d, event_id)
    splits = [row["split"]] if row and row.get("split") in ras["shards"] else sorted(ras["shards"])
    for split in splits:
        for x in ras["shards"][split]:
            ref = ShardRef(d / x["path"], x["sha256"], int(x["rows"]), x.get("first_event_id", ""),
                           x.get("last_event_id", ""))
            shard = Shard(ref, verify=False)  # verifying hashes costs a full read; show is a viewer
            for b in range(len(shard.batches)):
                v = shard.views(b)
                hit = np.flatnonzero(v["event_id"] == event_id)
                if len(hit):
                    return _decode_row(shard, v, int(hit[0]))
    raise InputError(f"event {event_id!r} is in no shard of {d} (shards: {', '.join(sorted(ras['shards']))})")


def _decode_row(shard: Any, v: dict[str, Any], i: int) -> np.ndarray:

    cols = shard.columns

    def get(name: str) -> np.ndarray:
        col, val = cols[name], v[name]
        if isinstance(val, tuple):  # variable-length / zstd binary: (offsets, data)
            off, data = val
            raw = data[off[i]:off[i + 1]].tobytes()
            if col["encoding"] == "zstd":
                raw = zstandard.ZstdDecompressor().decompress(raw, max_output_size=int(np.prod(col["shape"])))
            shape = [s if s != -1 else -1 for s in col["shape"]]
            return np.frombuffer(raw, np.dtype(col["dtype"])).reshape(shape)
        return np.asarray(val[i])

    return decode_event_tensor(get("layers"), get("target_state"), get("target_pix"), get("others_index"),
                               get("others_state"))


def raster_others(tensor: np.ndarray) -> int:
    """Pixels holding another entity at the last frame (t0): non-zero in any of channels 7-13.

    Equals :attr:`RenderInfo.raster_others` (``n_agents``, plus the ego when inside and moving) when every
    entity has a distinct centre pixel; entities whose centres share a pixel add up there and count once."""
    x = np.nan_to_num(np.asarray(tensor)[-1, 7:14])
    return int((np.abs(x) > 0).any(axis=0).sum())
