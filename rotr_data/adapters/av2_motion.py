"""Argoverse 2 Motion Forecasting scenarios -> canonical log + map.

Input layout (one scenario folder)::

    <scenario_id>/scenario_<scenario_id>.parquet       one row per (track, timestep), city frame, 10 Hz
    <scenario_id>/log_map_archive_<scenario_id>.json   vector map, city frame (same schema as av2-sensor)

Frames and time
    * Positions, headings and velocities are in the AV2 city frame. The scenario's ``city`` (``austin``)
      names it through :data:`rotr_data.adapters.av2_map.AV2_CITY_CODES`: frame ``av2/ATX_city``, the same
      frame name as the sensor-log maps of that city, so the two datasets share places.
    * ``start_timestamp`` / ``end_timestamp`` are float64 ns (sub-microsecond precision is lost); the
      timestamp of ``timestep`` i is ``round(start) + round(i * (end - start) / (num_timestamps - 1))``,
      exactly 100 ms steps at 10 Hz.

Measured vs derived (``measured_mask`` / ``derived_mask``)
    * measured: ``position_x/y`` (x, y), ``heading`` (yaw, wrapped to (-pi, pi]), ``velocity_x/y``.
    * derived: acceleration and its covariance, by the local quadratic least-squares fit of
      :func:`rotr_data.adapters.kinematics.smoothed_derivatives` (k = 3) on the positions; the box
      extent, from :data:`AV2M_EXTENT_M` by object type (the dataset has no box sizes); existence 1.0.
    * unknown (NaN, neither bit): z, position and velocity covariance (the height is a class default,
      derived with the extent).

Classes (``source_label`` keeps ``object_type``)
    vehicle -> vehicle; bus -> bus_truck; motorcyclist -> motorcyclist; cyclist, riderless_bicycle ->
    cyclist; pedestrian -> pedestrian; static, background, construction, unknown -> unknown. Any other
    value maps to ``""`` and is quarantined (``unknown_class_label``).

Ego
    The ``AV`` track (``track_id == "AV"``) becomes the ego table (yaw as a z-rotation quaternion, the
    measured velocity); it is not a row of ``tracks``.

Track categories (``track_categories.parquet``, :data:`rotr_data.canonical.tables.TRACK_CATEGORIES`)
    ``object_category`` 0 -> fragment, 1 -> unscored, 2 -> scored, 3 -> focal; one row per track (AV
    excluded). A track whose rows disagree on the category, a focal category on another track than
    ``focal_track_id``, or an unknown code is an :class:`InputError`.

Map
    :func:`rotr_data.adapters.av2_map.ingest_av2_map` (shared with av2-sensor): lanes with the file's
    centrelines, crossings, drivable areas and intersections from ``is_intersection`` lane clusters.
    map id ``av2_<CODE>_city_<map_id>_<scenario_id[:8]>``: the archives are cropped per scenario, so two
    scenarios of one city map never overwrite each other's crop (the split treats overlapping crops of one
    city frame as one place).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from rotr_data.adapters.av2_map import city_frame, ingest_av2_map
from rotr_data.adapters.kinematics import ACCELERATION_KEYS, RowLocator, smoothed_derivatives
from rotr_data.adapters.protocol import Adapter, detected_below, ingest_log_and_map
from rotr_data.canonical.containers import EgoPoses, Tracks, TrafficLightStates, full_object, wrap_angle
from rotr_data.canonical.enums import FieldFlag, TrackCategory
from rotr_data.canonical.io import sha256_file
from rotr_data.canonical.quality import Rejects, quarantine_tracks
from rotr_data.canonical.store import LogData, LogMeta, SourceFile, VectorMap, safe_id
from rotr_data.canonical.tables import TRACK_CATEGORIES
from rotr_data.errors import InputError

SOURCE_TYPE = "av2_motion"
LICENCE = "CC BY-NC-SA 4.0 (Argoverse 2 terms of use)"
EGO_TRACK_ID = "AV"

AV2M_CLASS_MAP: dict[str, str] = {
    "vehicle": "vehicle", "bus": "bus_truck", "motorcyclist": "motorcyclist", "cyclist": "cyclist",
    "riderless_bicycle": "cyclist", "pedestrian": "pedestrian", "static": "unknown", "background": "unknown",
    "construction": "unknown", "unknown": "unknown",
}
"""AV2 motion ``object_type`` -> canonical ObjectClass value; others map to "" (quarantined)."""

AV2M_EXTENT_M: dict[str, tuple[float, float, float]] = {
    "vehicle": (4.5, 1.9, 1.6), "bus": (12.0, 2.6, 3.2), "motorcyclist": (2.0, 0.8, 1.5),
    "cyclist": (1.8, 0.7, 1.7), "riderless_bicycle": (1.8, 0.6, 1.0), "pedestrian": (0.6, 0.6, 1.7),
}
"""Default box (length, width, height) in m by object type; any other type gets 1 x 1 x 1 m. Derived."""

AV2M_CATEGORY: dict[int, str] = {
    0: TrackCategory.FRAGMENT.value, 1: TrackCategory.UNSCORED.value, 2: TrackCategory.SCORED.value,
    3: TrackCategory.FOCAL.value,
}
"""AV2 ``object_category`` code -> TrackCategory value."""

REQUIRED_COLUMNS = ("track_id", "object_type", "object_category", "timestep", "position_x", "position_y",
                    "heading", "velocity_x", "velocity_y", "scenario_id", "start_timestamp", "end_timestamp",
                    "num_timestamps", "focal_track_id", "city", "map_id")


def find_scenario_files(folder: Path) -> tuple[Path, Path]:
    """``(scenario parquet, map json)`` of a scenario folder (exactly one of each)."""
    folder = Path(folder)
    pq_files = sorted(folder.glob("scenario_*.parquet"))
    maps = sorted(folder.glob("log_map_archive_*.json"))
    if len(pq_files) != 1:
        raise InputError(f"{folder}: expected exactly one scenario_*.parquet, found {len(pq_files)}")
    if len(maps) != 1:
        raise InputError(f"{folder}: expected exactly one log_map_archive_*.json, found {len(maps)}")
    return pq_files[0], maps[0]


def is_scenario_folder(p: Path) -> bool:
    """A folder with one ``scenario_*.parquet`` and one ``log_map_archive_*.json`` (AV2 motion layout)."""
    return p.is_dir() and any(p.glob("scenario_*.parquet")) and any(p.glob("log_map_archive_*.json"))


def _read_scenario(path: Path) -> pa.Table:
    try:
        # String columns (ids, types, scenario-level values) come dictionary-encoded straight from Parquet's
        # dictionary pages: no string per row is materialized (measured on 500k rows: 0.08 s -> 0.03 s).
        strings = [f.name for f in pq.read_schema(path)
                   if pa.types.is_string(f.type) or pa.types.is_large_string(f.type)]
        t = pq.read_table(path, read_dictionary=strings)
    except (OSError, pa.ArrowInvalid) as exc:
        raise InputError(f"{path}: cannot read scenario Parquet: {exc}") from None
    missing = [c for c in REQUIRED_COLUMNS if c not in t.column_names]
    if missing:
        raise InputError(f"{path}: missing column(s) {missing}")
    for c in ("scenario_id", "start_timestamp", "end_timestamp", "num_timestamps", "focal_track_id", "city",
              "map_id"):
        col = t.column(c)
        if col.null_count or (len(col) and _count_distinct(col) != 1):
            raise InputError(f"{path}: column '{c}' must hold one scenario-level value on every row")
    for c in ("track_id", "object_type", "object_category", "timestep"):
        if t.column(c).null_count:
            row = int(np.flatnonzero(np.asarray(pc.is_null(t.column(c))))[0])
            raise InputError(f"{path}: row {row}: column '{c}' is null")
    return t


def _encoded(col: pa.ChunkedArray) -> pa.DictionaryArray:
    """``col`` as one dictionary array whose dictionary holds each value once (codes equal exactly where values
    are), whether it was read dictionary-encoded or not."""
    if pa.types.is_dictionary(col.type):
        enc = col.unify_dictionaries().combine_chunks() if col.num_chunks else pa.array([], col.type)
        if len(pc.unique(enc.dictionary)) == len(enc.dictionary):
            return enc
        col = col.cast(col.type.value_type)  # a dictionary page with repeated values: encode afresh
    return col.combine_chunks().dictionary_encode()


def _count_distinct(col: pa.ChunkedArray) -> int:
    if pa.types.is_dictionary(col.type):
        return int(pc.count_distinct(_encoded(col).indices).as_py())
    return int(pc.count_distinct(col).as_py())


def _timestamps(t: pa.Table, path: Path) -> np.ndarray:
    """int64 ns of every row from its timestep (see the module docstring)."""
    start = float(t.column("start_timestamp")[0].as_py())
    end = float(t.column("end_timestamp")[0].as_py())
    num = int(t.column("num_timestamps")[0].as_py())
    step = t.column("timestep").to_numpy().astype(np.int64)
    if num < 2 or not (np.isfinite(start) and np.isfinite(end) and end > start):
        raise InputError(f"{path}: scenario timing start={start}, end={end}, num_timestamps={num} is unusable")
    bad = np.flatnonzero((step < 0) | (step >= num))
    if len(bad):
        raise InputError(f"{path}: row {int(bad[0])}: timestep {int(step[bad[0]])} outside 0..{num - 1}")
    dt = (end - start) / (num - 1)
    return np.int64(round(start)) + np.round(step * dt).astype(np.int64)


def _track_codes(t: pa.Table) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(codes (N,), names (T,) object, rank (T,))``: dictionary codes of ``track_id`` per row, the distinct
    ids, and each id's rank in string order (for the canonical (timestamp, track) sort without sorting
    strings per row)."""
    enc = _encoded(t.column("track_id"))
    names = np.asarray(enc.dictionary.to_pylist(), dtype=object)
    rank = np.empty(len(names), dtype=np.int64)
    rank[np.argsort(names.astype(str), kind="stable")] = np.arange(len(names))
    return enc.indices.to_numpy().astype(np.int64), names, rank


def _categories(t: pa.Table, path: Path, log_id: str, is_ego: np.ndarray, codes: np.ndarray, names: np.ndarray
                ) -> pa.Table:
    code = t.column("object_category").to_numpy().astype(np.int64)[~is_ego]
    tc = codes[~is_ego]
    present = np.flatnonzero(np.bincount(tc, minlength=len(names)) > 0)
    lo = np.full(len(names), np.iinfo(np.int64).max)
    hi = np.full(len(names), np.iinfo(np.int64).min)
    np.minimum.at(lo, tc, code)
    np.maximum.at(hi, tc, code)
    ids, lo, hi = names[present].astype(str), lo[present], hi[present]
    srt = np.argsort(ids, kind="stable")
    ids, lo, hi = ids[srt], lo[srt], hi[srt]
    mixed = np.flatnonzero(lo != hi)
    if len(mixed):
        raise InputError(f"{path}: track {ids[mixed[0]]}: object_category changes over time "
                         f"({int(lo[mixed[0]])} .. {int(hi[mixed[0]])})")
    unknown = [int(c) for c in np.unique(lo) if int(c) not in AV2M_CATEGORY]
    if unknown:
        k = int(np.flatnonzero(lo == unknown[0])[0])
        raise InputError(f"{path}: track {ids[k]}: unknown object_category {unknown[0]} "
                         f"(expected {sorted(AV2M_CATEGORY)})")
    focal = str(t.column("focal_track_id")[0].as_py())
    cat = np.array([AV2M_CATEGORY[int(c)] for c in lo], dtype=object)
    wrong = [i for i, c in zip(ids, cat) if c == TrackCategory.FOCAL.value and i != focal]
    if wrong:
        raise InputError(f"{path}: track {wrong[0]} has the focal category but focal_track_id is {focal}")
    return pa.table({
        "log_id": pa.array([log_id] * len(ids), pa.string()), "track_id": pa.array(ids, pa.string()),
        "category": pa.array(cat, pa.string()), "source_value": pa.array(lo.astype(str), pa.string()),
    }, schema=TRACK_CATEGORIES.schema)


def _ego(t: pa.Table, ts: np.ndarray, is_ego: np.ndarray, log_id: str) -> EgoPoses:
    idx = np.flatnonzero(is_ego)
    idx = idx[np.argsort(ts[idx], kind="stable")]
    yaw = wrap_angle(t.column("heading").to_numpy()[idx])
    n = len(idx)
    return EgoPoses(
        log_id=full_object(n, log_id), timestamp_ns=ts[idx],
        x_m=t.column("position_x").to_numpy()[idx].astype(np.float64),
        y_m=t.column("position_y").to_numpy()[idx].astype(np.float64), z_m=np.full(n, np.nan),
        qw=np.cos(yaw / 2), qx=np.zeros(n), qy=np.zeros(n), qz=np.sin(yaw / 2), yaw_rad=yaw,
        vx_mps=t.column("velocity_x").to_numpy()[idx].astype(np.float32),
        vy_mps=t.column("velocity_y").to_numpy()[idx].astype(np.float32),
    )


def scenario_to_tracks(
    t: pa.Table, ts: np.ndarray, keep: np.ndarray, log_id: str,
    track_codes: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> tuple[Tracks, RowLocator]:
    """The non-ego rows ``keep`` of a scenario table -> Tracks in (timestamp, track) order + row locators.

    Columnar throughout: one lexsort, one vectorized derivative fit, dictionary lookups per distinct label.
    """
    f32 = np.float32
    codes_all, tid_names, rank = track_codes or _track_codes(t)
    codes = codes_all[keep]
    typ = _encoded(t.column("object_type"))
    typ_codes = typ.indices.to_numpy()[keep]
    typ_names = typ.dictionary.to_pylist()
    tsk = ts[keep]
    order = np.lexsort((tsk, codes))
    # The fit runs in (track, time) order; the output is in canonical (timestamp, track) order.
    d = smoothed_derivatives(tsk[order], np.stack([t.column("position_x").to_numpy()[keep[order]],
                                                    t.column("position_y").to_numpy()[keep[order]]], axis=1),
                             codes[order], k=3)
    final = np.lexsort((rank[codes], tsk))
    inv = np.empty(len(order), dtype=np.int64)
    inv[order] = np.arange(len(order))
    fit_row = inv[final]  # fit output row of each canonical row
    d = {k: d[k][fit_row] for k in ACCELERATION_KEYS}  # reordered: only the outputs used below
    rows = keep[final]
    codes, tsk, typ_codes = codes[final], tsk[final], typ_codes[final]
    n = len(rows)
    cls = np.asarray([AV2M_CLASS_MAP.get(str(v), "") for v in typ_names], dtype=object)[typ_codes]
    ext = np.asarray([AV2M_EXTENT_M.get(str(v), (1.0, 1.0, 1.0)) for v in typ_names], dtype=f32).reshape(-1, 3)
    size = ext[typ_codes]
    measured = int(FieldFlag.POSITION | FieldFlag.YAW | FieldFlag.VELOCITY)
    der = np.full(n, int(FieldFlag.EXISTENCE | FieldFlag.EXTENT), dtype=np.int64)
    der |= np.where(np.isfinite(d["ax"]), int(FieldFlag.ACCELERATION), 0)
    der |= np.where(np.isfinite(d["acc_xx"]), int(FieldFlag.ACCELERATION_COV), 0)
    nan = np.full(n, np.nan, f32)
    tracks = Tracks(
        log_id=full_object(n, log_id), timestamp_ns=tsk, track_id=tid_names[codes],
        object_class=cls, source_label=np.asarray(typ_names, dtype=object)[typ_codes],
        existence_prob=np.ones(n, dtype=f32), x_m=t.column("position_x").to_numpy()[rows].astype(np.float64),
        y_m=t.column("position_y").to_numpy()[rows].astype(np.float64),
        z_m=np.full(n, np.nan), yaw_rad=wrap_angle(t.column("heading").to_numpy()[rows]),
        vx_mps=t.column("velocity_x").to_numpy()[rows].astype(f32),
        vy_mps=t.column("velocity_y").to_numpy()[rows].astype(f32),
        ax_mps2=d["ax"].astype(f32), ay_mps2=d["ay"].astype(f32),
        length_m=size[:, 0], width_m=size[:, 1], height_m=size[:, 2],
        pos_cov_xx=nan, pos_cov_xy=nan.copy(), pos_cov_yy=nan.copy(),
        vel_cov_xx=nan.copy(), vel_cov_xy=nan.copy(), vel_cov_yy=nan.copy(),
        acc_cov_xx=d["acc_xx"].astype(f32), acc_cov_xy=d["acc_xy"].astype(f32), acc_cov_yy=d["acc_yy"].astype(f32),
        measured_mask=np.full(n, measured, dtype=np.uint16), derived_mask=der.astype(np.uint16),
    )
    return tracks, RowLocator("row ", rows)


def ingest_av2_motion(
    folder: Path, *, licence: str = LICENCE, provenance: str = ""
) -> tuple[LogData, VectorMap]:
    """Read one AV2 motion-forecasting scenario folder into a canonical log and its map (city frame).

    Raises:
        InputError: missing files or columns, inconsistent scenario-level values or categories.
        MapError: a map file that cannot be interpreted.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: not a directory")
    pq_path, map_path = find_scenario_files(folder)
    t = _read_scenario(pq_path)
    scenario_id = str(t.column("scenario_id")[0].as_py())
    log_id = safe_id(f"av2m_{scenario_id}")
    code, frame = city_frame(str(t.column("city")[0].as_py()))
    map_id = safe_id(f"av2_{code}_city_{t.column('map_id')[0].as_py()}_{scenario_id[:8]}")
    vmap = ingest_av2_map(map_path, licence=licence, provenance=provenance, map_id=map_id, frame=frame)
    ts = _timestamps(t, pq_path)
    codes, names, rank = _track_codes(t)
    is_ego = (names == EGO_TRACK_ID)[codes]
    cats = _categories(t, pq_path, log_id, is_ego, codes, names)
    tracks, record = scenario_to_tracks(t, ts, np.flatnonzero(~is_ego), log_id, (codes, names, rank))
    rejects = Rejects(log_id)
    tracks = quarantine_tracks(tracks, rejects, source=str(pq_path), record=record,
                               track_codes=codes[record.rows])
    ego = _ego(t, ts, is_ego, log_id)
    all_ts = np.concatenate([tracks.timestamp_ns, ego.timestamp_ns])
    meta = LogMeta(
        log_id=log_id, map_id=map_id, frame=frame, source_type=SOURCE_TYPE, licence=licence,
        provenance=provenance,
        sources=[SourceFile(path=str(p), sha256=sha256_file(p)) for p in (pq_path, map_path)],
        t_start_ns=int(all_ts.min()) if len(all_ts) else 0, t_end_ns=int(all_ts.max()) if len(all_ts) else 0,
        notes=[f"scenario {scenario_id}, focal track {t.column('focal_track_id')[0].as_py()}, "
               f"city {t.column('city')[0].as_py()}",
               "extent: class defaults (derived); acceleration: causal local quadratic fit, 15 samples (k=3)"],
    )
    return LogData(meta=meta, tracks=tracks, ego=ego, traffic_lights=TrafficLightStates.empty(), rejects=rejects,
                   track_categories=cats), vmap


__all__ = ["AV2M_CATEGORY", "AV2M_CLASS_MAP", "AV2M_EXTENT_M", "find_scenario_files", "ingest_av2_motion",
           "is_scenario_folder", "scenario_to_tracks"]


# ------------------------------------------------------------------------------------------ adapter
_ingest = ingest_log_and_map(ingest_av2_motion)


ADAPTER = Adapter(
    name="av2-motion", detect=is_scenario_folder,
    detect_rule="a folder with `scenario_*.parquet` and `log_map_archive_*.json`", recipe="av2_motion",
    licence="CC BY-NC-SA 4.0 (Argoverse 2 terms of use; non-commercial)", ingest=_ingest,
    expand=detected_below("av2-motion", "a folder with scenario_*.parquet and log_map_archive_*.json",
                          is_scenario_folder),
)
