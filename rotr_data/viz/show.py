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
import pyarrow.parquet as pq
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.lines import Line2D
from matplotlib.patches import Ellipse, Patch

from rotr_data.errors import InputError
from rotr_data.manifest import has_manifest, read_manifest
from rotr_data.viz import (
    EGO_LENGTH_M,
    EGO_WIDTH_M,
    NS,
    EventContext,
    agents_in_window,
    crop_geometry,
    ego_at,
    lane_lights,
    lane_polylines,
    map_geometry,
    nearest_rows,
    to_frame,
    track_ids,
)

PNG_METADATA = {"Software": None}
"""No matplotlib version in the PNG, so the same inputs give the same bytes across installs."""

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
def box_corners(cx: np.ndarray, cy: np.ndarray, yaw: np.ndarray, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Corners (N, 4, 2) of oriented boxes, counter-clockwise from front-left; same frame as the inputs."""
    cx, cy, yaw = np.atleast_1d(cx), np.atleast_1d(cy), np.atleast_1d(yaw)
    hl, hw = np.atleast_1d(length) / 2, np.atleast_1d(width) / 2
    local = np.stack([np.stack([hl, hw], -1), np.stack([-hl, hw], -1), np.stack([-hl, -hw], -1),
                      np.stack([hl, -hw], -1)], 1)  # (N, 4, 2)
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x = local[..., 0] * c - local[..., 1] * s + cx[:, None]
    y = local[..., 0] * s + local[..., 1] * c + cy[:, None]
    return np.stack([x, y], -1)


def _frame_yaw(ctx: EventContext, yaw_map: np.ndarray) -> np.ndarray:
    """Map-frame yaw -> raster-frame yaw."""
    return np.asarray(yaw_map) - np.arctan2(-ctx.rot[1, 0], ctx.rot[0, 0])


# ---------------------------------------------------------------------------------------- predictions
PREDICTION_COLUMNS = ("event_id", "mode", "prob", "step", "x_map", "y_map", "sigma_x_map", "sigma_y_map", "rho")


def read_predictions(path: Path, event_id: str) -> list[dict[str, Any]]:
    """Read the predicted modes of ``event_id`` from a Parquet file written by the model package.

    Expected columns, one row per (event, mode, future step)::

        event_id     string   the event (DIR/events.parquet)
        mode         int      mode index within the event
        prob         float    mode probability (the same on every row of a mode); modes sum to ~1
        step         int      future step; only its order matters (rows are sorted by it)
        x_map        float    predicted position x, map frame (m)
        y_map        float    predicted position y, map frame (m)
        sigma_x_map  float    1-sigma std of x (m), map frame
        sigma_y_map  float    1-sigma std of y (m), map frame
        rho          float    correlation of x and y, in (-1, 1)

    Returns a list of modes sorted by descending probability, each
    ``{"mode", "prob", "xy" (S, 2) map m, "cov" (S, 2, 2) map m^2}``.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: predictions file not found")
    try:
        schema = pq.read_schema(p)
    except Exception as exc:  # pyarrow raises several types for non-Parquet input
        raise InputError(f"{p}: not a Parquet file ({exc})") from None
    missing = [c for c in PREDICTION_COLUMNS if c not in schema.names]
    if missing:
        raise InputError(f"{p}: predictions lack column(s) {missing}; expected {list(PREDICTION_COLUMNS)}")
    table = pq.read_table(p, columns=list(PREDICTION_COLUMNS), filters=[("event_id", "=", str(event_id))])
    if table.num_rows == 0:
        raise InputError(f"{p}: no predictions for event {event_id!r}")
    cols = {c: table.column(c).to_numpy(zero_copy_only=False) for c in PREDICTION_COLUMNS[1:]}
    modes = []
    for m in np.unique(cols["mode"]):
        rows = np.flatnonzero(cols["mode"] == m)
        rows = rows[np.argsort(cols["step"][rows], kind="stable")]
        sx, sy, rho = (cols[k][rows].astype(np.float64) for k in ("sigma_x_map", "sigma_y_map", "rho"))
        cov = np.stack([np.stack([sx * sx, rho * sx * sy], -1), np.stack([rho * sx * sy, sy * sy], -1)], -2)
        xy = np.stack([cols["x_map"][rows], cols["y_map"][rows]], -1).astype(np.float64)
        modes.append({"mode": int(m), "prob": float(cols["prob"][rows].max()), "xy": xy, "cov": cov})
    modes.sort(key=lambda d: (-d["prob"], d["mode"]))
    return modes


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


def render_event(ctx: EventContext, out_path: Path, *, predictions: Path | None = None, top_k: int = 3,
                 extent_m: float = 50.0, size_px: int = 800, history_s: float = 2.5,
                 future_s: float = 5.0, thumbnail: bool = False) -> RenderInfo:
    """Draw the event's scene into ``out_path`` (PNG, ``size_px`` x ``size_px``).

    The view is the raster frame of ``ctx`` (metres, target at (0, 0)), ``extent_m`` wide. The image centre
    is the target's t0 position: the axes are placed with equal margins on every side. ``thumbnail`` draws
    the scene alone (no title, legend or axis labels) for galleries.
    """
    tr = ctx.log.tracks
    half = extent_m / 2
    t0 = ctx.t0_ns
    dpi = 100
    fig = plt.figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
    margin = 0.01 if thumbnail else 0.07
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
    _draw_map(ax, ctx, half)
    lights = _draw_lights(ax, ctx, half)

    # History trails come from every row in [t0 - history, t0] (10 Hz logs give smooth trails).
    t_hist = t0 - round(history_s * NS)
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

    eg = ctx.log.ego
    ie = ego_at(eg, t0)
    ego_in = ego_moving = False
    if ie is not None:
        ego_in = bool(abs(eg.x_m[ie] - ctx.origin[0]) <= half and abs(eg.y_m[ie] - ctx.origin[1]) <= half)
        ego_moving = bool(np.hypot(eg.vx_mps[ie], eg.vy_mps[ie]) > 0)
        hr = np.flatnonzero((eg.timestamp_ns >= t_hist) & (eg.timestamp_ns <= t0))
        trail = to_frame(np.stack([eg.x_m[hr], eg.y_m[hr]], -1), ctx.origin, ctx.rot)
        xy = to_frame(np.array([eg.x_m[ie], eg.y_m[ie]]), ctx.origin, ctx.rot)
        vel = np.array([eg.vx_mps[ie], eg.vy_mps[ie]], dtype=np.float64) @ ctx.rot.T
        _draw_agent(ax, xy, float(eg.yaw_rad[ie] + yaw_off), EGO_LENGTH_M, EGO_WIDTH_M, vel, trail, EGO_COLOR, 5.0)

    # True future: the dense path in pink and the 1 Hz control points t0+1 … t0+future_s as dots.
    rows = ctx.target_rows()
    fut = rows[(tr.timestamp_ns[rows] > t0) & (tr.timestamp_ns[rows] <= t0 + round(future_s * NS) + NS // 20)]
    if len(fut):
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

    n_modes = 0
    handles = [Patch(color=CLASS_COLORS["vehicle"], label="vehicle"),
               Patch(color=CLASS_COLORS["pedestrian"], label="pedestrian"),
               Patch(color=CLASS_COLORS["cyclist"], label="cyclist"),
               Patch(color=EGO_COLOR, label="ego"), Patch(color=TARGET_COLOR, label="target"),
               Line2D([], [], color=FUTURE_COLOR, lw=2.5, label=f"true future ({future_s:g} s)"),
               Line2D([], [], color="black", lw=1.0, label="velocity (1 s)")]
    handles += [Line2D([], [], color=LIGHT_COLORS[k], lw=2.2, label=f"lane light: {k}") for k in lights]
    if predictions is not None:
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
        n_modes = len(modes)
    if not thumbnail:
        ax.legend(handles=handles, loc="lower left", fontsize=6.5, framealpha=0.85, ncol=2)
        ev = ctx.event
        ego_txt = " + ego" if ego_in else " (ego outside)"
        title = (f"event {ctx.event_id}  ·  log {ev['log_id']}  ·  t0 {t0 / NS:.1f} s  ·  {ev.get('split') or '-'}  ·  "
                 f"{ev['intersection_id']}\n"
                 f"target {ev['object_class']} {ctx.track_id[:8]}  ·  {ev['maneuver']}  ·  "
                 f"{float(ev['speed_mps']):.1f} m/s  ·  light {ev.get('tl_state') or 'none'}  ·  "
                 f"{n_agents} other agents in the {extent_m:g} m square{ego_txt}")
        fig.text(0.5, 1 - margin / 2, title, ha="center", va="center", fontsize=7.5)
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
    from rotr_data.raster.spec import channel_table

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


def render_channel_grid(tensor: np.ndarray, out_path: Path, *, channel_names: list[str] | None = None,
                        frame_labels: list[str] | None = None, title: str = "", tile_px: int = 140) -> list[list[str]]:
    """Draw a ``(T, 20, H, W)`` tensor as T rows (frames, oldest first) x 20 columns (channels) of tiles.

    Row 0 of each tile is the top of the raster (+y up, as in ``rotr_data.raster.spec``), so tiles overlay the
    scene drawn by :func:`render_event` with ``align`` unchanged. State channels (0-13) use a diverging map
    symmetric about 0 with one scale per channel across frames; the RGB channels (14-19) use grey on [0, 1].
    Each tile's title is ``"<index> <name>"`` and its value range. Two more tiles per row compose channels
    14-16 (D) and 17-19 (R) as RGB images, as the paper shows them. Returns the channel tile titles, shape (T, 20).
    """
    x = np.asarray(tensor, dtype=np.float32)
    if x.ndim != 4 or x.shape[1] != 20:
        raise ValueError(f"expected a (T, 20, H, W) tensor, got shape {x.shape}")
    t_n = x.shape[0]
    names = channel_names or manifest_channel_names(None)
    if len(names) != 20:
        raise ValueError(f"expected 20 channel names, got {len(names)}")
    labels = frame_labels or [f"frame {i}" for i in range(t_n)]
    dpi = 100
    tile_in = tile_px / dpi
    n_cols = 20 + 2  # the 20 channels, then D and R composed as RGB
    fig = plt.figure(figsize=(n_cols * tile_in + 0.9, t_n * (tile_in + 0.32) + 0.8), dpi=dpi)
    gs = fig.add_gridspec(t_n, n_cols, left=0.6 / fig.get_figwidth(), right=0.995, bottom=0.01,
                          top=1 - 0.75 / fig.get_figheight(), wspace=0.04, hspace=0.32,
                          width_ratios=[1.0] * 20 + [1.0, 1.0])
    titles: list[list[str]] = []
    for t in range(t_n):
        row_titles = []
        for c in range(20):
            ax = fig.add_subplot(gs[t, c])
            img = x[t, c]
            finite = np.isfinite(x[:, c])
            if c < 14:
                vmax = float(np.abs(x[:, c][finite]).max()) if finite.any() else 0.0
                vmax = vmax or 1.0
                ax.imshow(img, cmap="RdBu_r", vmin=-vmax, vmax=vmax, interpolation="nearest")
                # State values sit on single centre pixels: ring the non-zero ones so they can be found at
                # a glance (the pixels themselves are drawn unchanged).
                rr, cc = np.nonzero(np.nan_to_num(img))
                if 0 < len(rr) <= 200:
                    ax.scatter(cc, rr, s=40, facecolors="none", edgecolors="#222222", linewidths=0.6)
                    ax.set_xlim(-0.5, img.shape[1] - 0.5)
                    ax.set_ylim(img.shape[0] - 0.5, -0.5)
                rng = f"±{vmax:.3g}  nz {len(rr)}"
            else:
                ax.imshow(img, cmap="gray", vmin=0.0, vmax=1.0, interpolation="nearest")
                rng = f"max {float(np.nanmax(img)) if np.isfinite(img).any() else 0:.2f}"
            name = f"{c} {names[c]}"
            ax.set_title(f"{name}\n{rng}", fontsize=5.5, pad=1.5)
            ax.set_xticks([])
            ax.set_yticks([])
            if c == 0:
                ax.set_ylabel(labels[t], fontsize=6.5)
            row_titles.append(name)
        for k, (lo, label) in enumerate(((14, "D = 14-16 as RGB"), (17, "R = 17-19 as RGB"))):
            ax = fig.add_subplot(gs[t, 20 + k])
            rgb = np.clip(np.nan_to_num(x[t, lo:lo + 3]).transpose(1, 2, 0), 0.0, 1.0)
            ax.imshow(rgb, interpolation="nearest")
            ax.set_title(label, fontsize=5.5, pad=1.5, fontweight="bold")
            ax.set_xticks([])
            ax.set_yticks([])
            for sp in ax.spines.values():
                sp.set_edgecolor("#444444")
                sp.set_linewidth(1.2)
        titles.append(row_titles)
    if title:
        fig.suptitle(title, fontsize=10, y=1 - 0.2 / fig.get_figheight())
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=dpi, metadata=PNG_METADATA)
    plt.close(fig)
    return titles


def frame_labels(n_frames: int, history_s: float = 2.5) -> list[str]:
    """Row labels of the channel grid: frame offsets from t0 (s), oldest first."""
    if n_frames == 1:
        return ["t0"]
    step = history_s / (n_frames - 1)
    return [f"t0{-(n_frames - 1 - i) * step:+.1f} s" if i < n_frames - 1 else "t0" for i in range(n_frames)]


def decode_event_tensor(layers: np.ndarray, target_state: np.ndarray, target_pix: np.ndarray,
                        others_index: np.ndarray, others_state: np.ndarray) -> np.ndarray:
    """Dense ``(T, 20, H, W)`` float32 tensor from the compact shard columns (``rotr_data.shards`` format).

    Values are physical (unscaled: m/s, m/s^2, Frobenius norms), which is what a person checks against the
    scene; the loaders divide channels 0-13 by the dataset's scales for training. Channels 14-19 are the
    dynamic (D) and road (R) RGB images in [0, 1], composed with the spec's lookup tables.
    """
    from rotr_data.raster.spec import dynamic_lut, road_lut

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
    from rotr_data.viz import check_dataset, find_event

    d = check_dataset(dataset_dir)
    try:
        from rotr_data.shards import Shard, ShardRef
    except ImportError:
        raise InputError(f"{d}: this rotr has no shard reader (rotr_data.shards)") from None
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
    import zstandard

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
