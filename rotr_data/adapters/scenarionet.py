"""ScenarioNet scenario pickles (nuScenes, Waymo, nuPlan, Argoverse, MetaDrive in one schema) -> canonical.

Input: one scenario file (``sd_<dataset>_<version>_<scenario>.pkl``), or a ScenarioNet dataset folder
holding ``dataset_summary.pkl`` (scenario file name -> summary) and ``dataset_mapping.pkl`` (scenario file
name -> sub-folder relative to the dataset folder; ``""`` = beside the summary); see
:func:`scenario_files`. Every pickle is loaded with :mod:`rotr_data.formats.safe_pickle`, which allows
numpy's array-reconstruction globals only and refuses anything else with a named error. Each scenario
becomes one log and one map, both named ``<dataset>_<scenario id>`` (e.g. ``nuscenes_scene-0553``).

Frame and time
    Positions are in the source dataset's global frame of that map (nuScenes: the map location's frame),
    named ``scenarionet/<dataset>/<map>`` (``scenarionet/nuscenes/boston-seaport``), so scenes of one
    location share a frame and their intersections are one place for the split. Times are
    ``metadata.ts`` (s, relative to the scenario start; else ``index * sample_rate``), ``round(t * 1e9)`` ns.

Tracks: measured vs derived
    * Position x, y, z, yaw (``heading``, wrapped to (-pi, pi]) and extent (``length, width, height``)
      come from the file (measured). For ``dataset == "nuscenes"`` ScenarioNet interpolated the 2 Hz
      keyframes linearly to 10 Hz, so 4 of 5 rows are interpolations (noted in ``log.json``).
    * Velocity: measured for every dataset except nuScenes, where ScenarioNet computed it by finite
      differences; there it is flagged in ``derived_mask`` instead.
    * Derived: acceleration (+ covariance) by the local quadratic fit of
      :func:`rotr_data.adapters.kinematics.smoothed_derivatives` (k = 3), ``existence_prob`` = 1.0.
    * Unknown (NaN): position and velocity covariance.
    * Steps with ``valid == 0`` (filled with zeros) never become rows. Every state array must have the
      scenario's length along axis 0; otherwise the file is refused naming the track and the array.
    * The ``metadata.sdc_id`` track becomes ``ego.parquet`` (not in ``tracks``).

Classes (``source_label`` = ``<ScenarioNet type>:<original category>``, e.g. ``VEHICLE:vehicle.bus.rigid``)
    By type: VEHICLE -> vehicle; PEDESTRIAN -> pedestrian; CYCLIST -> cyclist; TRAFFIC_BARRIER,
    TRAFFIC_CONE, TRAFFIC_OBJECT, OTHER, UNSET -> unknown; any other type -> quarantined. Refined by the
    original category (``track.metadata.type``) when it is a nuScenes one: ``vehicle.bus.*``,
    ``vehicle.truck``, ``vehicle.trailer``, ``vehicle.construction`` -> bus_truck; ``vehicle.motorcycle``
    -> motorcyclist; ``vehicle.bicycle`` -> cyclist.

Map features (by ``type``)
    * ``LANE_*`` -> lanes (LANE_BIKE_LANE -> bike, others -> vehicle). **Trap 1:** the third polyline
      column is *heading* (rad), not z, for nuScenes (ScenarioNet's nuScenes converter); for other
      datasets it is taken as heading when it matches the segment directions (median |diff| < 0.05 rad),
      else as z. As heading it is dropped (z = NaN).
    * **Trap 2: lane connectors are the intersection lanes.** A lane without ``polygon`` whose
      ``speed_limit_kmh`` is 100 (the converter's placeholder) is a nuScenes lane connector:
      ``is_intersection``; connectors whose footprints lie within 0.5 m form one intersection
      (``derivation = lane_flag``, control unknown; polygon = closed union, id = smallest lane id after
      sorting). A map without connectors falls back to crossing centrelines (``junction_lanes``, as for
      WOMD). The 100 km/h placeholder is not used as a speed limit; ``speed_limit_mph``/``_kmh`` elsewhere are.
    * Lane boundaries are **derived**: centreline offset by a per-point, per-side half width = the length
      of the 3 m normal ray from the point that lies inside the lane's ``polygon`` (clipped to
      [0.75, 3.0] m); connectors (no polygon) take the map's median half width.
      Topology (``entry_lanes``/``exit_lanes``/``left_neighbor``/``right_neighbor``) is used when present
      (nuScenes has none).
    * Markings: the nearest road line / road edge within 1 m of most of a boundary's points.
      ROAD_LINE_BROKEN_* -> dashed; ROAD_LINE_SOLID_SINGLE_* -> solid; ROAD_LINE_SOLID_DOUBLE_* ->
      double_solid; ROAD_LINE_PASSING_DOUBLE_YELLOW -> solid_dashed; ROAD_LINE_UNKNOWN -> unknown;
      ROAD_EDGE_* and the nuScenes ``boundary_<n>`` outlines -> curb; none -> virtual.
    * ``boundary_<n>`` rings (closed outlines of the merged road area) -> drivable areas: rings not
      inside another ring; rings inside one are holes, which the canonical polygons cannot hold
      (dropped and counted).
    * CROSSWALK -> crosswalks; SPEED_BUMP -> road_lines ``speed_bump``; STOP_SIGN -> stop lines across
      its lanes at their nearest point; DRIVEWAY counted.
    * ``dynamic_map_states[id]`` = {``lane``, ``state.object_state`` (one state name per step),
      ``stop_point``}: one signal per entry (WOMD state names, mapped as in
      :data:`rotr_data.adapters.womd_names.WOMD_LIGHT_MAP`; also TRAFFIC_LIGHT_GREEN -> go,
      TRAFFIC_LIGHT_YELLOW -> yield, TRAFFIC_LIGHT_RED -> stop, TRAFFIC_LIGHT_UNKNOWN -> unknown).

Provenance
    ``<recipe provenance>; dataset=<dataset> <version>; map=<map>; scenario=<id>; scenario_token=<token>``;
    per-track source tokens (``metadata.original_id``, e.g. the nuScenes instance token) are kept as the
    canonical ``track_id``.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon

from rotr_data.adapters.derived_map import DEFAULT_HALF_WIDTH_M, cluster_intersections, crossing_lanes
from rotr_data.adapters.kinematics import smoothed_derivatives
from rotr_data.adapters.protocol import Adapter, Ingested, IngestRequest
from rotr_data.adapters.womd_names import WOMD_LIGHT_MAP
from rotr_data.canonical.builder import MapBuilder
from rotr_data.canonical.containers import EgoPoses, Tracks, TrafficLightStates, wrap_angle
from rotr_data.canonical.enums import FieldFlag, IntersectionControl, IntersectionDerivation, MarkingType
from rotr_data.canonical.io import sha256_file
from rotr_data.canonical.quality import Rejects, quarantine_tracks
from rotr_data.canonical.store import LogData, LogMeta, MapMeta, Projection, SourceFile, VectorMap, safe_id
from rotr_data.errors import InputError
from rotr_data.formats.safe_pickle import load_pickle
from rotr_data.geometry.distance import packed_ray_exit_distances, point_segment_distance
from rotr_data.geometry.polygon import exterior_ccw, largest_polygon, linestrings
from rotr_data.geometry.polyline import cross_line, nearest_index, packed_turn_directions, packed_unit_normals
from rotr_data.geometry.ragged import expand_ranges

SOURCE_TYPE = "scenarionet"
SUMMARY_FILE = "dataset_summary.pkl"
MAPPING_FILE = "dataset_mapping.pkl"
HALF_WIDTH_CLIP_M = (0.75, 3.0)
CONNECTOR_SPEED_KMH = 100
DERIVED_VELOCITY_DATASETS = frozenset({"nuscenes"})
LICENCES = {
    "nuscenes": "nuScenes Terms of Use (CC BY-NC-SA 4.0, non-commercial)",
    "waymo": "Waymo Open Dataset License for Non-Commercial Use",
    "nuplan": "nuPlan Dataset License (non-commercial)",
    "av2": "CC BY-NC-SA 4.0 (Argoverse 2 terms of use)",
    "argoverse2": "CC BY-NC-SA 4.0 (Argoverse 2 terms of use)",
}
"""Licence of the original dataset, by ScenarioNet ``metadata.dataset``; others keep the recipe's tag."""

SN_CLASS_MAP: dict[str, str] = {
    "VEHICLE": "vehicle", "PEDESTRIAN": "pedestrian", "CYCLIST": "cyclist",
    "TRAFFIC_BARRIER": "unknown", "TRAFFIC_CONE": "unknown", "TRAFFIC_OBJECT": "unknown",
    "OTHER": "unknown", "UNSET": "unknown",
}
"""ScenarioNet track type -> canonical class (others: "" = quarantined)."""

NUSCENES_REFINE: tuple[tuple[str, str], ...] = (
    ("vehicle.bus.", "bus_truck"), ("vehicle.truck", "bus_truck"), ("vehicle.trailer", "bus_truck"),
    ("vehicle.construction", "bus_truck"), ("vehicle.motorcycle", "motorcyclist"), ("vehicle.bicycle", "cyclist"),
)
"""Original nuScenes category prefix -> canonical class, applied after :data:`SN_CLASS_MAP`."""

SN_MARKING: dict[str, str] = {
    "ROAD_LINE_BROKEN_SINGLE_WHITE": "dashed", "ROAD_LINE_BROKEN_SINGLE_YELLOW": "dashed",
    "ROAD_LINE_BROKEN_DOUBLE_YELLOW": "dashed",
    "ROAD_LINE_SOLID_SINGLE_WHITE": "solid", "ROAD_LINE_SOLID_SINGLE_YELLOW": "solid",
    "ROAD_LINE_SOLID_DOUBLE_WHITE": "double_solid", "ROAD_LINE_SOLID_DOUBLE_YELLOW": "double_solid",
    "ROAD_LINE_PASSING_DOUBLE_YELLOW": "solid_dashed", "ROAD_LINE_UNKNOWN": "unknown",
}
"""ScenarioNet road line type -> MarkingType value (ROAD_EDGE_* and ``boundary_<n>``: curb)."""

SN_LIGHT_MAP: dict[str, str] = {
    **WOMD_LIGHT_MAP, "TRAFFIC_LIGHT_GREEN": "go", "TRAFFIC_LIGHT_YELLOW": "yield", "TRAFFIC_LIGHT_RED": "stop",
    "TRAFFIC_LIGHT_UNKNOWN": "unknown",
}

_STATE_KEYS = ("position", "heading", "velocity", "valid", "length", "width", "height")


# --------------------------------------------------------------------------------- discovery
def is_dataset_folder(path: Path) -> bool:
    return Path(path).is_dir() and (Path(path) / SUMMARY_FILE).is_file()


def is_scenario_file(path: Path) -> bool:
    """A ScenarioNet scenario file by name: ``sd_*.pkl`` (the converters' naming)."""
    p = Path(path)
    return p.is_file() and p.suffix == ".pkl" and p.name.startswith("sd_")


def scenario_files(folder: Path) -> list[Path]:
    """Scenario files of a ScenarioNet dataset folder, from ``dataset_summary.pkl`` and
    ``dataset_mapping.pkl`` (without a mapping file, scenarios lie beside the summary).

    Raises:
        InputError: a listed scenario file is missing, or the summary / mapping is not a dict.
    """
    folder = Path(folder)
    summary = load_pickle(folder / SUMMARY_FILE)
    if not isinstance(summary, dict):
        raise InputError(f"{folder / SUMMARY_FILE}: expected a dict of scenario file -> summary, "
                         f"got {type(summary).__name__}")
    mapping: dict[str, str] = {}
    if (folder / MAPPING_FILE).is_file():
        mapping = load_pickle(folder / MAPPING_FILE)
        if not isinstance(mapping, dict):
            raise InputError(f"{folder / MAPPING_FILE}: expected a dict of scenario file -> folder, "
                             f"got {type(mapping).__name__}")
    out = []
    for name in sorted(summary):
        sub = mapping.get(name, "")
        p = folder / str(sub) / str(name)
        if not p.is_file():
            raise InputError(f"{folder / SUMMARY_FILE}: scenario {name} listed but {p} does not exist")
        out.append(p)
    return out


# ------------------------------------------------------------------------------------ tracks
def _state_array(state: dict, key: str, n: int, where: str) -> np.ndarray:
    if key not in state:
        raise InputError(f"{where}: state has no '{key}' array")
    a = np.asarray(state[key], dtype=np.float64)
    if a.ndim == 0 or a.shape[0] != n:
        raise InputError(f"{where}: state['{key}'] has length {a.shape[0] if a.ndim else 0} along axis 0, but the "
                         f"scenario has {n} steps (arrays disagree in length)")
    return a


def _class_of(sn_type: str, category: str) -> str:
    cls = SN_CLASS_MAP.get(sn_type, "")
    if cls:
        for prefix, refined in NUSCENES_REFINE:
            if category.startswith(prefix):
                return refined
    return cls


def _tracks_and_ego(
    scn: dict, log_id: str, t_ns: np.ndarray, dataset: str, src: str
) -> tuple[Tracks, np.ndarray, EgoPoses, int]:
    n_t = len(t_ns)
    sdc = str(scn.get("metadata", {}).get("sdc_id", ""))
    tracks_in = scn.get("tracks")
    if not isinstance(tracks_in, dict):
        raise InputError(f"{src}: 'tracks' is not a dict")
    keys = sorted(tracks_in, key=str)
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("x", "y", "z", "yaw", "vx", "vy", "l", "w", "h", "valid")}
    labels, classes, ids = [], [], []
    for key in keys:
        tr = tracks_in[key]
        where = f"{src}: track {key}"
        if not isinstance(tr, dict) or not isinstance(tr.get("state"), dict):
            raise InputError(f"{where}: expected {{type, state, metadata}}")
        st = tr["state"]
        pos = _state_array(st, "position", n_t, where)
        vel = _state_array(st, "velocity", n_t, where)
        cols["x"].append(pos[:, 0])
        cols["y"].append(pos[:, 1])
        cols["z"].append(pos[:, 2] if pos.ndim == 2 and pos.shape[1] > 2 else np.full(n_t, np.nan))
        cols["yaw"].append(_state_array(st, "heading", n_t, where).reshape(n_t))
        cols["vx"].append(vel[:, 0])
        cols["vy"].append(vel[:, 1])
        for short, k in (("l", "length"), ("w", "width"), ("h", "height")):
            cols[short].append(_state_array(st, k, n_t, where).reshape(n_t, -1)[:, 0])
        cols["valid"].append(_state_array(st, "valid", n_t, where).reshape(n_t))
        md = tr.get("metadata") or {}
        sn_type, cat = str(tr.get("type", "")), str(md.get("type", ""))
        labels.append(f"{sn_type}:{cat}" if cat and cat != sn_type else sn_type)
        classes.append(_class_of(sn_type, cat))
        ids.append(str(md.get("original_id") or md.get("object_id") or key))
    flat = {k: np.concatenate(v) if v else np.zeros(0) for k, v in cols.items()}
    ti = np.repeat(np.arange(len(keys)), n_t)
    step = np.tile(np.arange(n_t), len(keys))
    valid = flat["valid"] > 0.5
    n_invalid = int((~valid).sum())
    key_arr = np.array([str(k) for k in keys] + [""], dtype=object)[:-1]
    is_sdc = key_arr[ti] == sdc if len(ti) else np.zeros(0, dtype=bool)

    e = np.flatnonzero(valid & is_sdc)
    yaw_e = wrap_angle(flat["yaw"][e])
    z_e = flat["z"][e]
    z_e = np.where(z_e == 0.0, np.nan, z_e)  # ScenarioNet stores the ego z as 0: unknown, not sea level
    ego = EgoPoses(
        log_id=np.full(len(e), log_id, dtype=object), timestamp_ns=t_ns[step[e]], x_m=flat["x"][e], y_m=flat["y"][e],
        z_m=z_e, qw=np.cos(yaw_e / 2), qx=np.zeros(len(e)), qy=np.zeros(len(e)), qz=np.sin(yaw_e / 2),
        yaw_rad=yaw_e, vx_mps=flat["vx"][e].astype(np.float32), vy_mps=flat["vy"][e].astype(np.float32),
    )
    rows = np.flatnonzero(valid & ~is_sdc)
    tr_i, st_i = ti[rows], step[rows]
    ts = t_ns[st_i]
    x, y = flat["x"][rows], flat["y"][rows]
    d = smoothed_derivatives(ts, np.stack([x, y], axis=1), tr_i, k=3)
    n = len(rows)
    f32 = np.float32
    vel_flag = int(FieldFlag.VELOCITY)
    vel_derived = dataset in DERIVED_VELOCITY_DATASETS
    measured = int(FieldFlag.POSITION | FieldFlag.YAW | FieldFlag.EXTENT) | (0 if vel_derived else vel_flag)
    z = flat["z"][rows]
    meas = np.full(n, measured, dtype=np.int64) | np.where(np.isfinite(z), int(FieldFlag.Z), 0)
    der = np.full(n, int(FieldFlag.EXISTENCE) | (vel_flag if vel_derived else 0), dtype=np.int64)
    der |= np.where(np.isfinite(d["ax"]), int(FieldFlag.ACCELERATION), 0)
    der |= np.where(np.isfinite(d["acc_xx"]), int(FieldFlag.ACCELERATION_COV), 0)
    nan = np.full(n, np.nan, f32)
    lab = np.array(labels, dtype=object)
    cls = np.array(classes, dtype=object)
    tid = np.array(ids, dtype=object)
    tracks = Tracks(
        log_id=np.full(n, log_id, dtype=object), timestamp_ns=ts, track_id=tid[tr_i], object_class=cls[tr_i],
        source_label=lab[tr_i], existence_prob=np.ones(n, dtype=f32), x_m=x, y_m=y, z_m=z,
        yaw_rad=wrap_angle(flat["yaw"][rows]), vx_mps=flat["vx"][rows].astype(f32), vy_mps=flat["vy"][rows].astype(f32),
        ax_mps2=d["ax"].astype(f32), ay_mps2=d["ay"].astype(f32),
        length_m=flat["l"][rows].astype(f32), width_m=flat["w"][rows].astype(f32), height_m=flat["h"][rows].astype(f32),
        pos_cov_xx=nan, pos_cov_xy=nan.copy(), pos_cov_yy=nan.copy(),
        vel_cov_xx=nan.copy(), vel_cov_xy=nan.copy(), vel_cov_yy=nan.copy(),
        acc_cov_xx=d["acc_xx"].astype(f32), acc_cov_xy=d["acc_xy"].astype(f32), acc_cov_yy=d["acc_yy"].astype(f32),
        measured_mask=meas.astype(np.uint16), derived_mask=der.astype(np.uint16),
    )
    # Order by (timestamp, track id): the ids' dense rank among the tracks (equal ids, equal rank; numpy's own
    # string order) gives the same stable lexsort as the id strings of every row, without sorting strings.
    _uniq, id_rank = np.unique(tid.astype(str), return_inverse=True)
    final = np.lexsort((id_rank.reshape(-1)[tr_i], ts))
    # The locators in the final order, "track {key} step {step}": one string per track and per step, then one
    # np.char.add over the rows (instead of three chained passes that also format every row's key and step).
    prefix = np.array([f"track {k} step " for k in key_arr.tolist()], dtype=str)
    record = np.char.add(prefix[tr_i[final]], np.arange(n_t).astype(str)[st_i[final]])
    return tracks.take(final), record, ego, n_invalid


def _traffic_lights(scn: dict, log_id: str, t_ns: np.ndarray, src: str) -> tuple[TrafficLightStates, dict]:
    dms = scn.get("dynamic_map_states") or {}
    if not isinstance(dms, dict):
        raise InputError(f"{src}: 'dynamic_map_states' is not a dict")
    sig, lanes, states, steps = [], [], [], []
    stop_points: dict[str, np.ndarray] = {}
    for key in sorted(dms, key=str):
        obj = dms[key]
        where = f"{src}: dynamic_map_states[{key}]"
        try:
            seq = list(obj["state"]["object_state"])
        except (KeyError, TypeError):
            raise InputError(f"{where}: expected state.object_state (one state per step)") from None
        if len(seq) > len(t_ns):
            raise InputError(f"{where}: {len(seq)} states but the scenario has {len(t_ns)} steps "
                             "(arrays disagree in length)")
        lane = str(obj.get("lane", key))
        sp = obj.get("stop_point")
        if sp is not None and len(np.asarray(sp).ravel()) >= 2:
            stop_points[lane] = np.asarray(sp, dtype=np.float64).ravel()[:3]
        for k, s in enumerate(seq):
            if s is None:
                continue
            sig.append(f"signal_{key}")
            lanes.append(lane)
            states.append(str(s))
            steps.append(k)
    n = len(sig)
    tl = TrafficLightStates(
        log_id=np.full(n, log_id, dtype=object), timestamp_ns=t_ns[np.asarray(steps, dtype=np.int64)],
        signal_id=np.array(sig, dtype=object), lane_ids=np.array([[x] for x in lanes] + [None], dtype=object)[:-1],
        state=np.array([SN_LIGHT_MAP.get(s, "unknown") for s in states], dtype=object),
        source_state=np.array(states, dtype=object),
    )
    return tl, stop_points


# --------------------------------------------------------------------------------------- map
def _third_is_heading(poly: np.ndarray) -> bool:
    if poly.shape[1] < 3 or len(poly) < 3:
        return False
    d = np.diff(poly[:, :2], axis=0)
    seg = np.arctan2(d[:, 1], d[:, 0])
    return bool(np.median(np.abs(wrap_angle(poly[:-1, 2] - seg))) < 0.05)


def scenarionet_map(
    scn: dict, map_id: str, frame: str, dataset: str, stop_points: dict[str, np.ndarray], *, licence: str,
    provenance: str, sources: list[SourceFile], src: str,
) -> VectorMap:
    """The scenario's map features -> a canonical map (see the module docstring for every rule).

    Columnar over all lanes (one map per scenario, so this runs for every scenario): the centrelines are
    packed once; normals, the ray half widths (every centreline point against its own lane polygon), the
    boundaries and the marking votes are computed for all points at once; lanes go to the builder as one block.
    """
    feats = scn.get("map_features")
    if not isinstance(feats, dict) or not feats:
        raise InputError(f"{src}: no map_features")
    lane_keys, lane_feats, cls, polys = [], [], [], []
    markings: list[tuple[str, np.ndarray, str]] = []  # (marking, polyline, source name)
    rings: list[tuple[str, np.ndarray]] = []
    crosswalks, bumps, stop_signs = [], [], []
    n_driveway, n_heading_col, n_other = 0, 0, Counter()
    short_lanes: list[str] = []
    for key in sorted(feats, key=str):
        f = feats[key]
        t = str(f.get("type", ""))
        where = f"{src}: map_features[{key}]"
        if t.startswith("LANE_"):
            pl = np.asarray(f.get("polyline", []), dtype=np.float64)
            if pl.ndim != 2 or pl.shape[1] < 2:
                raise InputError(f"{where}: lane polyline must be (N >= 2, 2 or 3), got shape {pl.shape}")
            if len(pl) < 2:  # a one-point lane (WOMD has them): no direction, no centreline; counted, not kept
                short_lanes.append(str(key))
                continue
            cl = np.full((len(pl), 3), np.nan)
            cl[:, :2] = pl[:, :2]
            if pl.shape[1] >= 3:
                if dataset == "nuscenes" or _third_is_heading(pl):
                    n_heading_col += 1
                else:
                    cl[:, 2] = pl[:, 2]
            lane_keys.append(str(key))
            lane_feats.append(f)
            cls.append(cl)
            pg = f.get("polygon")
            polys.append(np.asarray(pg, dtype=np.float64)[:, :2] if pg is not None and len(pg) >= 3 else None)
        elif t.startswith("ROAD_LINE_") or t.startswith("ROAD_EDGE_"):
            pl = np.asarray(f.get("polyline", []), dtype=np.float64)
            if pl.ndim != 2 or len(pl) < 2 or pl.shape[1] < 2:
                n_other[f"{t} (fewer than 2 points)"] += 1
                continue
            is_edge = t.startswith("ROAD_EDGE_") or str(key).startswith("boundary_")
            markings.append(("curb" if is_edge else SN_MARKING.get(t, "unknown"), pl[:, :2], t))
            if str(key).startswith("boundary_") and len(pl) >= 4 and np.allclose(pl[0, :2], pl[-1, :2]):
                rings.append((str(key), pl[:, :2]))
        elif t == "CROSSWALK":
            crosswalks.append((str(key), np.asarray(f.get("polygon", []), dtype=np.float64)))
        elif t == "SPEED_BUMP":
            bumps.append((str(key), np.asarray(f.get("polygon", []), dtype=np.float64)))
        elif t == "STOP_SIGN":
            stop_signs.append((str(key), [str(x) for x in np.ravel(f.get("lane", []))],
                               np.asarray(f.get("position", [np.nan, np.nan]), dtype=np.float64).ravel()))
        elif t == "DRIVEWAY":
            n_driveway += 1
        else:
            n_other[t] += 1
    if not lane_keys:
        raise InputError(f"{src}: the map has no LANE_* features")
    warnings: list[str] = []
    if short_lanes:
        warnings.append(f"{len(short_lanes)} lane polylines of fewer than 2 points skipped (map_features "
                        f"{', '.join(short_lanes[:5])}{' …' if len(short_lanes) > 5 else ''}); links to them dropped")
    if n_heading_col:
        warnings.append(f"{n_heading_col} lane polylines carry heading (rad) as their third column: dropped, z unknown")

    # All centrelines packed (lane k owns cl_xyz[cl_off[k]:cl_off[k + 1]]): the derivations below run over
    # every centreline point at once (one map per scenario, converted for every scenario).
    n_lanes = len(cls)
    n_pts = np.array([len(c) for c in cls], dtype=np.int64)
    cl_off = np.r_[0, np.cumsum(n_pts)]
    cl_xyz = np.concatenate(cls)
    n_cl = len(cl_xyz)
    pt_lane = np.repeat(np.arange(n_lanes), n_pts)
    normals = packed_unit_normals(cl_xyz, cl_off)  # = unit_normals per lane, bit for bit

    # Derived half widths: per centreline point and side, the distance along the normal to the lane polygon
    # outline (at most 3 m). (The plain distance to the outline would be ~0 at both ends, which lie on the
    # polygon's end edges.)
    reach = HALF_WIDTH_CLIP_M[1]
    has_poly = np.array([pg is not None for pg in polys], dtype=bool)
    poly_lanes = np.flatnonzero(has_poly)
    ring_slot = np.full(n_lanes, -1, dtype=np.int64)
    ring_slot[poly_lanes] = np.arange(len(poly_lanes))
    ring_xy = np.concatenate([polys[k] for k in poly_lanes.tolist()]) if len(poly_lanes) else np.zeros((0, 2))
    ring_off = np.r_[0, np.cumsum([len(polys[k]) for k in poly_lanes.tolist()])].astype(np.int64)
    on_poly = np.flatnonzero(has_poly[pt_lane])
    exit_l, exit_r = np.zeros(n_cl), np.zeros(n_cl)
    if len(on_poly):
        ring_of = ring_slot[pt_lane[on_poly]]
        exit_l[on_poly], exit_r[on_poly] = packed_ray_exit_distances(cl_xyz[on_poly], normals[on_poly], ring_of,
                                                                     ring_xy, ring_off, reach_m=reach)
    known = np.concatenate([exit_l[on_poly], exit_r[on_poly]])
    known = known[known > 0]
    default = float(np.median(np.clip(known, *HALF_WIDTH_CLIP_M))) if len(known) else DEFAULT_HALF_WIDTH_M
    n_default = int((~has_poly).sum())
    pt_poly = has_poly[pt_lane]
    half_l = np.clip(np.where(pt_poly & (exit_l > 0), exit_l, default), *HALF_WIDTH_CLIP_M)
    half_r = np.clip(np.where(pt_poly & (exit_r > 0), exit_r, default), *HALF_WIDTH_CLIP_M)
    halves = 0.5 * (half_l + half_r)
    # offset_boundaries for every lane at once (same arithmetic).
    left, right = cl_xyz.copy(), cl_xyz.copy()
    left[:, :2] += normals * half_l[:, None]
    right[:, :2] -= normals * half_r[:, None]
    warnings.append(f"lane boundaries derived from centrelines and lane polygons ({n_default} of {n_lanes} lanes "
                    f"without a polygon use the median half width {default:.2f} m)")

    # Markings: nearest line within 1 m of most boundary points.
    mark_of = np.full((2, n_lanes), -1, dtype=np.int64)  # per side and lane: index into markings, -1 none
    if markings:
        # Query 2-point segments, not whole lines: the road outline is one line of ~1,500 vertices whose
        # bounding box covers everything, which makes a nearest query over whole lines very slow.
        seg_owner = np.concatenate([np.full(len(m[1]) - 1, i) for i, m in enumerate(markings)])
        a = np.concatenate([m[1][:-1] for m in markings])
        b = np.concatenate([m[1][1:] for m in markings])
        index = _SegmentIndex(a, b, seg_owner, 1.0)
        # Every 2nd point of each boundary (~2 m apart) is enough for the vote and halves the queries.
        sub = np.flatnonzero((np.arange(n_cl) - cl_off[pt_lane]) % 2 == 0)
        sub_lane = pt_lane[sub]
        n_sub = np.bincount(sub_lane, minlength=n_lanes)
        # Both sides in one query: left points first, then right ones.
        q, m = index.nearest_owner(np.concatenate([left[sub, :2], right[sub, :2]]))
        right_side = q >= len(sub)
        for side, pick in ((0, ~right_side), (1, right_side)):
            mark_of[side] = _majority(sub_lane[q[pick] - side * len(sub)], m[pick], n_sub, len(markings))

    # Connectors and intersections.
    is_conn = np.array([pg is None and _num(f.get("speed_limit_kmh")) == CONNECTOR_SPEED_KMH
                        for f, pg in zip(lane_feats, polys)], dtype=bool)
    bldr = MapBuilder(map_id)
    conn = np.flatnonzero(is_conn).tolist()
    derivation = IntersectionDerivation.LANE_FLAG.value
    if not conn:
        conn = np.flatnonzero(crossing_lanes(cls)).tolist()
        derivation = IntersectionDerivation.JUNCTION_LANES.value
        warnings.append(f"no lane connectors: intersections from {len(conn)} lanes with crossing centrelines")
    clusters = cluster_intersections([lane_keys[k] for k in conn], [left[cl_off[k]:cl_off[k + 1]] for k in conn],
                                     [right[cl_off[k]:cl_off[k + 1]] for k in conn])
    inter_of: dict[str, str] = {}
    for iid, _poly, members in clusters:
        for lid in members:
            inter_of[lid] = iid
    bldr.add_intersections([c[0] for c in clusters], [c[1] for c in clusters], [c[2] for c in clusters],
                           control=[IntersectionControl.UNKNOWN.value] * len(clusters),
                           derivation=[derivation] * len(clusters))
    if derivation == IntersectionDerivation.LANE_FLAG.value:
        warnings.append(f"intersections: {len(conn)} lane connectors (speed_limit_kmh == {CONNECTOR_SPEED_KMH}, "
                        f"no polygon) in {len(clusters)} clusters")

    # Lanes, as one columnar block (the same rows as one add_lane per lane).
    index = {lid: k for k, lid in enumerate(lane_keys)}
    names = np.empty((len(markings) + 1, 2), dtype=object)  # row -1 (no marking): virtual
    names[:-1] = [(m[0], m[2]) for m in markings] if markings else np.zeros((0, 2), dtype=object)
    names[-1] = (MarkingType.VIRTUAL.value, "")
    left_names, right_names = names[mark_of[0]], names[mark_of[1]]
    nan = float("nan")
    kmh = np.array([nan if (v := _num(f.get("speed_limit_kmh"))) is None else v for f in lane_feats])
    mph = np.array([nan if (v := _num(f.get("speed_limit_mph"))) is None else v for f in lane_feats])
    with np.errstate(invalid="ignore"):
        speed = np.where(is_conn, nan, np.where(kmh > 0, kmh / 3.6, np.where(mph > 0, mph * 0.44704, nan)))
    is_inter = np.array([lid in inter_of for lid in lane_keys], dtype=bool)
    skipped = set(short_lanes)
    bldr.add_lanes(
        lane_keys, centerline=(cl_xyz, cl_off), left_boundary=(left, cl_off), right_boundary=(right, cl_off),
        lane_type=["bike" if str(f.get("type")) == "LANE_BIKE_LANE" else "vehicle" for f in lane_feats],
        left_marking=left_names[:, 0], right_marking=right_names[:, 0],
        left_marking_source=left_names[:, 1], right_marking_source=right_names[:, 1],
        successors=[[x for x in _ids(f.get("exit_lanes")) if x not in skipped] for f in lane_feats],
        predecessors=[[x for x in _ids(f.get("entry_lanes")) if x not in skipped] for f in lane_feats],
        left_neighbors=[_ids(f.get("left_neighbor")) for f in lane_feats],
        right_neighbors=[_ids(f.get("right_neighbor")) for f in lane_feats],
        turn_direction=np.where(is_inter, packed_turn_directions(cl_xyz, cl_off), "none"),
        is_intersection=is_inter, intersection_id=[inter_of.get(lid) for lid in lane_keys], speed_limit_mps=speed,
    )
    # Drivable areas: outer rings only.
    ring_polys = [Polygon(r) for _k, r in rings]
    ring_polys = [p if p.is_valid else largest_polygon(shapely.make_valid(p)) for p in ring_polys]
    n_holes = 0
    area_ids, area_polys = [], []
    for i, (rid, _r) in enumerate(rings):
        p = ring_polys[i]
        if p.is_empty:
            continue
        if any(j != i and not ring_polys[j].is_empty and ring_polys[j].area > p.area and ring_polys[j].contains(p)
               for j in range(len(rings))):
            n_holes += 1
            continue
        area_ids.append(rid)
        area_polys.append(exterior_ccw(p))
    bldr.add_drivable_areas(area_ids, area_polys)
    if n_holes:
        warnings.append(f"{n_holes} boundary rings lie inside another (holes of the drivable area; dropped)")

    for cid, pg in crosswalks:
        if pg.ndim != 2 or len(pg) < 3:
            warnings.append(f"crosswalk {cid}: fewer than 3 points (skipped)")
            continue
        p = Polygon(pg[:, :2])
        p = p if p.is_valid else largest_polygon(shapely.make_valid(p))
        if not p.is_empty:
            bldr.add_crosswalk(cid, exterior_ccw(p))
    cl_lines = linestrings(cls) if bumps else np.zeros(0, dtype=object)  # only speed bumps need them
    for bid, pg in bumps:
        if pg.ndim != 2 or len(pg) < 3:
            continue
        hit = shapely.intersects(cl_lines, Polygon(pg[:, :2]).buffer(0))
        bldr.add_road_line(f"speed_bump_{bid}", "speed_bump", np.vstack([pg[:, :2], pg[:1, :2]]),
                           [lane_keys[k] for k in np.flatnonzero(hit)])
    dangling = 0
    for sid, lane_list, pos in stop_signs:
        for lid in lane_list:
            if lid not in index or not np.all(np.isfinite(pos[:2])):
                dangling += 1
                continue
            k = index[lid]
            j, _d = nearest_index(cls[k], pos)
            h = halves[cl_off[k] + j]
            bldr.add_road_line(f"stopsign_{sid}_{lid}", "stop", cross_line(cls[k], j, h, h), [lid],
                               regulatory_id=f"stopsign_{sid}")
    for lane, sp in sorted(stop_points.items()):
        if lane not in index:
            dangling += 1
            continue
        k = index[lane]
        j, _d = nearest_index(cls[k], sp)
        h = halves[cl_off[k] + j]
        bldr.add_road_line(f"signal_{lane}", "stop", cross_line(cls[k], j, h, h), [lane],
                           regulatory_id=f"signal_{lane}")
    if dangling:
        warnings.append(f"{dangling} stop-sign / signal lane ids point outside the map (no stop line)")
    if n_driveway:
        warnings.append(f"{n_driveway} driveways not converted (no canonical table)")
    for t, c in sorted(n_other.items()):
        warnings.append(f"{c} map features of type {t!r} not converted")
    meta = MapMeta(map_id=map_id, frame=frame, source_type="scenarionet_map", licence=licence, provenance=provenance,
                   projection=Projection(kind="none"), sources=sources, warnings=warnings)
    return bldr.build(meta)


class _SegmentIndex:
    """2-point segments ``a[i] -> b[i]`` for nearest-within-distance queries from many points (see
    :meth:`nearest_owner`). The tree holds the segments' bounding boxes grown by the query distance (plus a
    micrometre against rounding), so a point query finds every segment that can lie within the distance."""

    def __init__(self, a: np.ndarray, b: np.ndarray, owner: np.ndarray, max_distance_m: float) -> None:
        self.a, self.b, self.owner, self.r = a, b, owner, max_distance_m
        g = max_distance_m + 1e-6
        self.lo, self.hi = np.minimum(a, b) - g, np.maximum(a, b) + g
        self._lines: shapely.STRtree | None = None

    def _tree_candidates(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The pairs of :meth:`_candidates` by an STRtree box query (the general fallback)."""
        lo, hi = self.lo, self.hi
        tree = shapely.STRtree(shapely.box(lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1]))
        q, g = tree.query(shapely.points(xy))
        order = np.argsort(q, kind="stable")
        return q[order], g[order]

    def _candidates(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(point, segment) pairs, ascending by point: those whose grown segment box holds the point (bounds
        included), as an STRtree box query of the points gives. A uniform grid in numpy instead of that query:
        it needs one shapely Point per query point, whose creation alone costs more than this whole join."""
        lo, hi = self.lo, self.hi
        if not len(lo):
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        if not (np.isfinite(lo).all() and np.isfinite(hi).all()):  # no grid over non-finite boxes
            return self._tree_candidates(xy)
        origin = lo.min(axis=0)
        # Cell side: about a grown segment box, so a box covers few cells and a cell holds few boxes.
        cell = max(float(np.median(np.max(hi - lo, axis=1))), 1e-3)
        c_lo = np.floor((lo - origin) / cell).astype(np.int64)
        c_hi = np.floor((hi - origin) / cell).astype(np.int64)
        n_y = int(c_hi[:, 1].max()) + 2
        span = c_hi - c_lo + 1
        n_cells = span[:, 0] * span[:, 1]
        if int(n_cells.sum()) > 64 * len(lo) + 100_000:  # a few huge segments: the tree bounds the work
            return self._tree_candidates(xy)
        seg, k = expand_ranges(np.zeros(len(lo), dtype=np.int64), n_cells)
        cx = c_lo[seg, 0] + k // span[seg, 1]
        cy = c_lo[seg, 1] + k % span[seg, 1]
        key = cx * n_y + cy
        by_key = np.argsort(key, kind="stable")
        key, seg = key[by_key], seg[by_key]
        pc = np.floor((xy - origin) / cell)
        inside = (pc[:, 0] >= 0) & (pc[:, 1] >= 0) & (pc[:, 1] < n_y) & (pc[:, 0] <= c_hi[:, 0].max())
        pk = np.where(inside, pc[:, 0] * n_y + pc[:, 1], -1).astype(np.int64)
        first = np.searchsorted(key, pk, side="left")
        count = np.searchsorted(key, pk, side="right") - first
        q, at = expand_ranges(first, count)
        g = seg[at]
        # The box test itself (bounds included, as the tree's): the same pairs as the STRtree query.
        px, py = xy[q, 0], xy[q, 1]
        hit = (px >= lo[g, 0]) & (px <= hi[g, 0]) & (py >= lo[g, 1]) & (py <= hi[g, 1])
        return q[hit], g[hit]

    def nearest_owner(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For each point of ``xy`` with a segment within the distance: (point index, ``owner`` of its nearest
        segment), ascending by point, as ``STRtree(segments).query_nearest(max_distance, all_matches=False)``
        gives.

        GEOS's point-segment distance on the candidate pairs only
        (:func:`rotr_data.geometry.distance.point_segment_distance`, the distance ``query_nearest``
        compares, to the bit); a point whose minimal distance is shared by segments of different owners takes
        ``query_nearest``'s own pick (its choice among equals is the tree's traversal order), so the owners are
        exactly those of the tree query.
        """
        if not len(xy):
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        q, g = self._candidates(xy)
        a, b = self.a, self.b
        d = point_segment_distance(xy[q, 0], xy[q, 1], a[g, 0], a[g, 1], b[g, 0], b[g, 1])
        near = d <= self.r
        q, g, d = q[near], g[near], d[near]
        if not len(q):
            return q.astype(np.int64), q.astype(np.int64)
        start = np.flatnonzero(np.r_[True, q[1:] != q[:-1]])
        count = np.diff(np.r_[start, len(q)])
        at_min = d == np.repeat(np.minimum.reduceat(d, start), count)
        o = self.owner[g]
        lo = np.minimum.reduceat(np.where(at_min, o, np.iinfo(np.int64).max), start)
        hi = np.maximum.reduceat(np.where(at_min, o, -1), start)
        qs = q[start]
        tie = np.flatnonzero(lo != hi)
        if len(tie):
            if self._lines is None:
                self._lines = shapely.STRtree(shapely.linestrings(np.stack([a, b], axis=1)))
            ti, tg = self._lines.query_nearest(shapely.points(xy[qs[tie]]), max_distance=self.r, all_matches=False)
            lo[tie[ti]] = self.owner[tg]
        return qs.astype(np.int64), lo.astype(np.int64)


def _majority(lane: np.ndarray, mark: np.ndarray, n_points: np.ndarray, n_marks: int) -> np.ndarray:
    """Per lane, the mark met most often among its points' (``lane``, ``mark``) pairs (in point order), the one
    met first on a tie (as ``Counter.most_common``), kept when it covers at least half of the lane's
    ``n_points``; -1 otherwise."""
    out = np.full(len(n_points), -1, dtype=np.int64)
    if not len(lane):
        return out
    key, inv = np.unique(lane * n_marks + mark, return_inverse=True)
    cnt = np.bincount(inv)
    first = np.full(len(key), len(lane))
    np.minimum.at(first, inv, np.arange(len(lane)))
    order = np.lexsort((first, -cnt, key // n_marks))
    grp = key[order] // n_marks
    top = order[np.r_[True, grp[1:] != grp[:-1]]]
    k, m = key[top] // n_marks, key[top] % n_marks
    ok = cnt[top] * 2 >= n_points[k]
    out[k[ok]] = m[ok]
    return out


def _num(v: Any) -> float | None:
    try:
        return float(v) if v is not None else None
    except (TypeError, ValueError):
        return None


def _ids(v: Any) -> list[str]:
    if v is None:
        return []
    return [str(x) for x in np.ravel(np.asarray(v, dtype=object))]


# ------------------------------------------------------------------------------------ entry
def ingest_scenarionet(
    path: Path | str, *, licence: str | None = None, provenance: str = ""
) -> tuple[LogData, VectorMap]:
    """Read one ScenarioNet scenario pickle into (canonical log, its map).

    Args:
        path: the scenario ``.pkl``.
        licence: overrides the licence looked up from ``metadata.dataset`` (:data:`LICENCES`).
        provenance: prefix of the provenance tag (the dataset name, version, map and tokens follow).

    Raises:
        UnsafePickleError: the pickle names a global other than numpy's array reconstruction.
        InputError: missing keys, arrays that disagree in length, malformed map features.
    """
    path = Path(path)
    src = str(path)
    scn = load_pickle(path)
    if not isinstance(scn, dict) or "tracks" not in scn or "metadata" not in scn:
        raise InputError(f"{src}: not a ScenarioNet scenario (expected a dict with tracks, metadata, map_features)")
    md = scn["metadata"]
    dataset = str(md.get("dataset", "unknown"))
    sid = str(md.get("scenario_id") or md.get("id") or scn.get("id") or path.stem)
    n = int(scn.get("length") or len(md.get("ts", [])))
    ts = md.get("ts")
    if ts is not None:
        ts = np.asarray(ts, dtype=np.float64).ravel()
        if len(ts) != n:
            raise InputError(f"{src}: metadata.ts has {len(ts)} entries but length is {n} (arrays disagree in length)")
    else:
        ts = np.arange(n) * float(md.get("sample_rate", 0.1))
    if n == 0 or np.any(np.diff(ts) <= 0) or not np.all(np.isfinite(ts)):
        raise InputError(f"{src}: metadata.ts is empty or not strictly increasing")
    t_ns = np.round(ts * 1e9).astype(np.int64)
    log_id = safe_id(f"{dataset}_{sid}")
    map_name = str(md.get("map", "unknown"))
    frame = f"scenarionet/{dataset}/{map_name}"
    lic = licence or LICENCES.get(dataset, "unknown (ScenarioNet conversion; see the source dataset's terms)")
    token = md.get("scenario_token")
    prov = "; ".join(x for x in (provenance, f"dataset={dataset} {scn.get('version', '')}".strip(),
                                 f"map={map_name}", f"scenario={sid}",
                                 f"scenario_token={token}" if token else "") if x)
    sources = [SourceFile(path=src, sha256=sha256_file(path))]
    tracks, record, ego, n_invalid = _tracks_and_ego(scn, log_id, t_ns, dataset, src)
    tl, stop_points = _traffic_lights(scn, log_id, t_ns, src)
    vmap = scenarionet_map(scn, log_id, frame, dataset, stop_points, licence=lic, provenance=prov,
                           sources=list(sources), src=src)
    rejects = Rejects(log_id)
    tracks = quarantine_tracks(tracks, rejects, source=src, record=record)
    notes = [f"{n_invalid} invalid steps (valid=0) not converted",
             "acceleration: causal local quadratic fit on positions, 15 samples (k=3)",
             f"sdc_id={md.get('sdc_id')} -> ego"]
    if dataset == "nuscenes":
        notes.append("nuScenes 2 Hz keyframes interpolated to 10 Hz by ScenarioNet; velocity by its finite "
                     "differences (flagged derived)")
    meta = LogMeta(log_id=log_id, map_id=vmap.meta.map_id, frame=frame, source_type=SOURCE_TYPE, licence=lic,
                   provenance=prov, sources=sources, t_start_ns=int(t_ns[0]), t_end_ns=int(t_ns[-1]), notes=notes)
    return LogData(meta=meta, tracks=tracks, ego=ego, traffic_lights=tl, rejects=rejects), vmap


__all__ = ["LICENCES", "NUSCENES_REFINE", "SN_CLASS_MAP", "SN_LIGHT_MAP", "SN_MARKING", "ingest_scenarionet",
           "is_dataset_folder", "is_scenario_file", "scenario_files", "scenarionet_map"]


# ------------------------------------------------------------------------------------------ adapter
def _ingest(req: IngestRequest) -> Iterator[Ingested]:
    # The built-in recipe's tag is a fallback: each log then takes its source dataset's licence. A --licence or
    # another recipe's tag wins.
    log, vmap = ingest_scenarionet(req.path, licence=None if req.licence == ADAPTER.licence else req.licence,
                                   provenance=req.provenance)
    yield Ingested(log=log, map=vmap)


def _pickles(p: Path, entries: Sequence[Path], *, any_pkl: bool) -> list[Path]:
    """Scenario pickles of a folder: a dataset folder's listed files, else ``sd_*.pkl`` (any ``*.pkl`` but
    ``dataset_*.pkl`` when ``any_pkl``), recursively."""
    if is_dataset_folder(p):
        return scenario_files(p)
    out: list[Path] = []
    for q in entries:
        if not q.name.endswith(".pkl"):
            continue
        if is_dataset_folder(q.parent) and q.parent != p:
            continue  # listed by its own summary below
        if q.name.startswith("sd_") or (any_pkl and not q.name.startswith("dataset_")):
            out.append(q)
    for d in sorted({q.parent for q in entries if q.name == SUMMARY_FILE} - {p}):
        out += scenario_files(d)
    return sorted(set(out))


def _expand(p: Path) -> list[Path]:
    if not p.is_dir():
        return [p]
    files = _pickles(p, sorted(p.rglob("*")), any_pkl=True)
    if not files:
        raise InputError(f"{p}: no *.pkl files found for source type scenarionet")
    return files


ADAPTER = Adapter(
    name="scenarionet", detect=is_scenario_file,
    detect_rule="`sd_*.pkl`, or a folder with `dataset_summary.pkl` (nuScenes, WOMD, ... converted by ScenarioNet)",
    recipe="scenarionet",
    licence="per source dataset (nuScenes: CC BY-NC-SA 4.0 nuScenes Terms of Use; non-commercial)",
    ingest=_ingest, expand=_expand, find=lambda folder, entries: _pickles(folder, entries, any_pkl=False),
    many_logs=True,
)
