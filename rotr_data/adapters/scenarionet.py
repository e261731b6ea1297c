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

from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from rotr_data.adapters.kinematics import grid_rows
from rotr_data.adapters.protocol import Adapter, Ingested, IngestRequest, files_below
from rotr_data.adapters.scenarionet_map import SN_MARKING, scenarionet_map
from rotr_data.adapters.womd_names import WOMD_LIGHT_MAP
from rotr_data.canonical.containers import EgoPoses, Tracks, TrafficLightStates, wrap_angle
from rotr_data.canonical.enums import FieldFlag
from rotr_data.canonical.io import sha256_file
from rotr_data.canonical.quality import Rejects, quarantine_tracks
from rotr_data.canonical.store import LogData, LogMeta, SourceFile, VectorMap, safe_id
from rotr_data.errors import InputError
from rotr_data.formats.safe_pickle import load_pickle

SOURCE_TYPE = "scenarionet"
SUMMARY_FILE = "dataset_summary.pkl"
MAPPING_FILE = "dataset_mapping.pkl"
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


def _state_columns(
    tracks_in: dict, keys: list, n_t: int, src: str
) -> tuple[dict[str, np.ndarray], list[str], list[str], list[str]]:
    """Every track's state arrays, concatenated track after track (``n_t`` steps each), with per track its
    source label, canonical class and id."""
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
    return flat, labels, classes, ids


def _ego_poses(flat: dict[str, np.ndarray], e: np.ndarray, t_ns: np.ndarray, log_id: str) -> EgoPoses:
    """The ego's valid steps ``e`` (rows of ``flat``; ``t_ns`` their times) as ego poses."""
    yaw_e = wrap_angle(flat["yaw"][e])
    z_e = flat["z"][e]
    z_e = np.where(z_e == 0.0, np.nan, z_e)  # ScenarioNet stores the ego z as 0: unknown, not sea level
    return EgoPoses(
        log_id=np.full(len(e), log_id, dtype=object), timestamp_ns=t_ns, x_m=flat["x"][e], y_m=flat["y"][e],
        z_m=z_e, qw=np.cos(yaw_e / 2), qx=np.zeros(len(e)), qy=np.zeros(len(e)), qz=np.sin(yaw_e / 2),
        yaw_rad=yaw_e, vx_mps=flat["vx"][e].astype(np.float32), vy_mps=flat["vy"][e].astype(np.float32),
    )


def _tracks_and_ego(
    scn: dict, log_id: str, t_ns: np.ndarray, dataset: str, src: str
) -> tuple[Tracks, np.ndarray, EgoPoses, int]:
    n_t = len(t_ns)
    sdc = str(scn.get("metadata", {}).get("sdc_id", ""))
    tracks_in = scn.get("tracks")
    if not isinstance(tracks_in, dict):
        raise InputError(f"{src}: 'tracks' is not a dict")
    keys = sorted(tracks_in, key=str)
    flat, labels, classes, ids = _state_columns(tracks_in, keys, n_t, src)
    ti = np.repeat(np.arange(len(keys)), n_t)
    step = np.tile(np.arange(n_t), len(keys))
    valid = flat["valid"] > 0.5
    n_invalid = int((~valid).sum())
    key_arr = np.array([str(k) for k in keys] + [""], dtype=object)[:-1]
    is_sdc = key_arr[ti] == sdc if len(ti) else np.zeros(0, dtype=bool)

    e = np.flatnonzero(valid & is_sdc)
    ego = _ego_poses(flat, e, t_ns[step[e]], log_id)
    rows = np.flatnonzero(valid & ~is_sdc)
    tr_i, st_i, ts, x, y, d = grid_rows(rows, ti, step, t_ns, flat["x"], flat["y"])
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


ADAPTER = Adapter(
    name="scenarionet", detect=is_scenario_file,
    detect_rule="`sd_*.pkl`, or a folder with `dataset_summary.pkl` (nuScenes, WOMD, ... converted by ScenarioNet)",
    recipe="scenarionet",
    licence="per source dataset (nuScenes: CC BY-NC-SA 4.0 nuScenes Terms of Use; non-commercial)",
    ingest=_ingest,
    expand=files_below("scenarionet", "*.pkl", lambda p: _pickles(p, sorted(p.rglob("*")), any_pkl=True)),
    find=lambda folder, entries: _pickles(folder, entries, any_pkl=False),
    many_logs=True,
)
