"""INTERACTION dataset track files (CSV) + their Lanelet2 map -> canonical log.

Input layout (the dataset's own)::

    <root>/maps/<scenario>.osm                                        Lanelet2 map (lat/lon about (0, 0))
    <root>/recorded_trackfiles/<scenario>/vehicle_tracks_<NNN>.csv    vehicles (cars, trucks)
    <root>/recorded_trackfiles/<scenario>/pedestrian_tracks_<NNN>.csv pedestrians / bicycles (optional)

One log = one recording ``<NNN>`` of one scenario: its vehicle file plus the pedestrian file with the same
number, if any. Log id ``interaction_<scenario>_<NNN>``; map id ``interaction_<scenario>`` (leading dots of
hidden sample names are dropped).

Frame
    The CSV ``x``/``y`` are metres in the dataset's local projection: the map's lat/lon projected with UTM
    about the origin (0 deg, 0 deg), as the dataset's own tools load it
    (``lanelet2.projection.UtmProjector(Origin(0, 0))``). The map is therefore read with the Lanelet2 adapter
    (:func:`rotr_data.adapters.lanelet2_osm.ingest_lanelet2`) with ``origin = (0.0, 0.0)``
    (:data:`INTERACTION_ORIGIN`), or with the nodes' ``local_x``/``local_y`` when the map carries them; the
    log takes the map's frame name.

Time
    ``timestamp_ms`` (ms since the start of the recording) -> ``timestamp_ns = timestamp_ms * 1e6``; the
    absolute time of day is not published. ``frame_id`` is checked to be an integer and otherwise unused.

Measured vs derived
    * measured: x, y; ``vx``/``vy`` (the dataset's smoothed velocities); for vehicle files also
      ``psi_rad`` (yaw) and ``length``/``width``.
    * derived: acceleration (+ covariance) by the local quadratic fit of
      :func:`rotr_data.adapters.kinematics.smoothed_derivatives` (k = 3) on the positions; for pedestrian
      files the yaw (``atan2(vy, vx)``, 0 when |v| < 0.2 m/s) and the box (0.6 x 0.6 m); existence 1.0.
    * unknown (NaN): z, height, every covariance but the acceleration fit's.

Classes (``source_label`` keeps ``agent_type``)
    car -> vehicle; truck, bus -> bus_truck; motorcycle -> motorcyclist; bicycle -> cyclist;
    pedestrian, pedestrian/bicycle -> pedestrian (the dataset does not separate the two in its pedestrian
    files; most are walkers). Any other label maps to ``""`` and is quarantined (``unknown_class_label``).
    No traffic lights (the dataset has none) and no ego (drone / infrastructure recordings).

Bad input
    A missing column, or a cell that is empty or not a number -> :class:`InputError` naming the file, the
    data row (and its line in the file) and the column. Non-finite numbers (``nan``, ``inf``), zero-size boxes,
    duplicate (timestamp, track) rows and unknown labels are quarantined with a counted reason
    (:func:`rotr_data.canonical.quality.quarantine_tracks`).
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pcsv

from rotr_data.adapters.kinematics import ACCELERATION_KEYS, RowLocator, smoothed_derivatives
from rotr_data.adapters.protocol import Adapter, AttachedMap, Ingested, IngestRequest
from rotr_data.canonical.containers import EgoPoses, Tracks, TrafficLightStates, full_object, wrap_angle
from rotr_data.canonical.enums import FieldFlag
from rotr_data.canonical.io import sha256_file
from rotr_data.canonical.quality import Rejects, quarantine_tracks
from rotr_data.canonical.store import LogData, LogMeta, SourceFile, safe_id
from rotr_data.errors import InputError

SOURCE_TYPE = "interaction"
INTERACTION_ORIGIN = (0.0, 0.0)
"""(lat, lon) of the dataset's UTM projection origin, deg."""

VEHICLE_COLUMNS: dict[str, pa.DataType] = {
    "track_id": pa.int64(), "frame_id": pa.int64(), "timestamp_ms": pa.int64(), "agent_type": pa.string(),
    "x": pa.float64(), "y": pa.float64(), "vx": pa.float64(), "vy": pa.float64(), "psi_rad": pa.float64(),
    "length": pa.float64(), "width": pa.float64(),
}
PEDESTRIAN_COLUMNS: dict[str, pa.DataType] = {k: VEHICLE_COLUMNS[k] for k in list(VEHICLE_COLUMNS)[:8]}

INTERACTION_CLASS_MAP: dict[str, str] = {
    "car": "vehicle", "truck": "bus_truck", "bus": "bus_truck", "motorcycle": "motorcyclist",
    "bicycle": "cyclist", "pedestrian": "pedestrian", "pedestrian/bicycle": "pedestrian",
}
"""INTERACTION ``agent_type`` -> canonical ObjectClass value; others map to "" (quarantined)."""
PEDESTRIAN_BOX_M = 0.6
_TRACK_FILE = re.compile(r"^(?P<kind>vehicle|pedestrian)_tracks_(?P<num>\d+)\.csv$")
_INT = r"^\s*[-+]?\d+\s*$"
_FLOAT = r"(?i)^\s*[-+]?((\d+\.?\d*|\.\d+)([e][-+]?\d+)?|nan|inf|infinity)\s*$"


def is_track_file(p: Path) -> bool:
    """``vehicle_tracks_<NNN>.csv`` or ``pedestrian_tracks_<NNN>.csv``."""
    return p.is_file() and _TRACK_FILE.match(p.name) is not None


def scenario_name(track_file: Path) -> str:
    """The scenario of a track file: its folder's name without leading dots."""
    return Path(track_file).parent.name.lstrip(".") or "scenario"


def map_id_for(track_file: Path) -> str:
    return safe_id(f"interaction_{scenario_name(track_file)}")


def find_map(track_file: Path) -> Path:
    """``<root>/maps/<scenario>.osm`` for ``<root>/recorded_trackfiles/<scenario>/<file>.csv``.

    Raises InputError naming the path looked for; ``--map`` gives the map explicitly.
    """
    folder = Path(track_file).parent
    root = folder.parent.parent
    candidates = [root / "maps" / f"{folder.name}.osm", root / "maps" / f"{folder.name.lstrip('.')}.osm"]
    for c in candidates:
        if c.is_file():
            return c
    raise InputError(f"{track_file}: no map found (looked for {candidates[0]}); pass --map")


def recording_files(track_file: Path) -> list[Path]:
    """The vehicle and pedestrian files of the recording of ``track_file`` (those that exist), vehicle first."""
    m = _TRACK_FILE.match(Path(track_file).name)
    if m is None:
        raise InputError(f"{track_file}: not an INTERACTION track file (vehicle_tracks_NNN.csv)")
    folder = Path(track_file).parent
    return [p for p in (folder / f"vehicle_tracks_{m['num']}.csv", folder / f"pedestrian_tracks_{m['num']}.csv")
            if p.is_file()]


def _locate_bad_cell(path: Path, columns: dict[str, pa.DataType]) -> str:
    """Find the first empty or non-numeric cell of ``path`` (read as text) and describe it."""
    t = pcsv.read_csv(path, convert_options=pcsv.ConvertOptions(
        column_types={k: pa.string() for k in columns}, strings_can_be_null=False, null_values=[]))
    first: tuple[int, str, str] | None = None
    for name, typ in columns.items():
        if pa.types.is_string(typ) or name not in t.column_names:
            continue
        col = t.column(name)
        ok = pc.match_substring_regex(col, _INT if pa.types.is_integer(typ) else _FLOAT)
        bad = np.flatnonzero(~np.asarray(ok.combine_chunks().to_numpy(zero_copy_only=False), dtype=bool))
        if len(bad) and (first is None or bad[0] < first[0]):
            first = (int(bad[0]), name, str(col[int(bad[0])].as_py()))
    if first is None:
        return "unparseable CSV"
    row, name, value = first
    what = "empty cell" if not value.strip() else f"non-numeric value {value!r}"
    kind = "an integer" if pa.types.is_integer(columns[name]) else "a number"
    return f"data row {row} (line {row + 2}), column '{name}': {what}, expected {kind}"


def read_track_csv(path: Path, columns: dict[str, pa.DataType]) -> pa.Table:
    """Read one INTERACTION CSV with typed columns; bad input -> InputError naming file, row and column."""
    path = Path(path)
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            names = [c.strip().strip('"') for c in fh.readline().rstrip("\r\n").split(",")]
    except OSError as exc:
        raise InputError(f"{path}: cannot read CSV: {exc}") from None
    missing = [c for c in columns if c not in names]
    if missing:
        raise InputError(f"{path}: missing column(s) {missing}; found {names}")
    try:
        t = pcsv.read_csv(path, convert_options=pcsv.ConvertOptions(
            column_types=columns, include_columns=list(columns), null_values=[""], strings_can_be_null=False))
    except pa.ArrowInvalid as exc:
        if "conversion error" not in str(exc):
            raise InputError(f"{path}: malformed CSV: {exc}") from None
        raise InputError(f"{path}: {_locate_bad_cell(path, columns)}") from None
    for name in columns:
        col = t.column(name)
        if col.null_count:
            row = int(np.flatnonzero(np.asarray(pc.is_null(col).combine_chunks()))[0])
            raise InputError(f"{path}: data row {row} (line {row + 2}), column '{name}': empty cell")
    return t


def _track_codes(t: pa.Table, pedestrian_file: bool) -> tuple[np.ndarray, np.ndarray]:
    """``(codes (N,), names (T,) object)``: a code per row (hashed, no sort of every row) and the track id
    string of each code (``p`` + the number in pedestrian files, whose ids are counted separately)."""
    enc = pc.dictionary_encode(t.column("track_id").combine_chunks())
    names = enc.dictionary.to_numpy().astype(str)
    if pedestrian_file:
        names = np.char.add("p", names)
    return enc.indices.to_numpy().astype(np.int64), names.astype(object)


def _string_rank(names: np.ndarray) -> np.ndarray:
    """Rank of each distinct id in string order (numpy's str order: code points, as UTF-8 bytes sort)."""
    rank = np.empty(len(names), dtype=np.int64)
    rank[np.argsort(names.astype(str), kind="stable")] = np.arange(len(names))
    return rank


def csv_to_tracks(t: pa.Table, log_id: str, *, pedestrian_file: bool, row_prefix: str,
                  order: np.ndarray | None = None, track_codes: tuple[np.ndarray, np.ndarray] | None = None,
                  ) -> tuple[Tracks, RowLocator]:
    """One typed INTERACTION table -> Tracks (input row order, or the input rows ``order``) + row locators.
    Columnar. ``track_codes``: :func:`_track_codes` of ``t``, when the caller has them."""
    f32 = np.float32
    rows = np.arange(t.num_rows) if order is None else np.asarray(order, dtype=np.int64)
    n = len(rows)

    def col(name: str) -> np.ndarray:
        v = t.column(name).to_numpy()
        return v if order is None else v[rows]

    code, names = track_codes or _track_codes(t, pedestrian_file)
    ts = col("timestamp_ms").astype(np.int64) * 1_000_000
    typ = t.column("agent_type").combine_chunks().dictionary_encode()
    typ_names = typ.dictionary.to_pylist()
    typ_codes = typ.indices.to_numpy()[rows]
    cls = np.asarray([INTERACTION_CLASS_MAP.get(str(v).strip().lower(), "") for v in typ_names], dtype=object)
    x, y = col("x"), col("y")
    vx, vy = col("vx"), col("vy")
    measured = FieldFlag.POSITION | FieldFlag.VELOCITY
    derived = FieldFlag.EXISTENCE
    if pedestrian_file:
        speed = np.hypot(vx, vy)
        yaw = np.where(speed >= 0.2, np.arctan2(vy, vx), 0.0)
        length = width = np.full(n, PEDESTRIAN_BOX_M, f32)
        derived |= FieldFlag.YAW | FieldFlag.EXTENT
    else:
        yaw = col("psi_rad")
        length, width = col("length").astype(f32), col("width").astype(f32)
        measured |= FieldFlag.YAW | FieldFlag.EXTENT
    nan = np.full(n, np.nan, f32)
    tracks = Tracks(
        log_id=full_object(n, log_id), timestamp_ns=ts, track_id=names[code[rows]],
        object_class=cls[typ_codes], source_label=np.asarray(typ_names, dtype=object)[typ_codes],
        existence_prob=np.ones(n, dtype=f32),
        x_m=x.astype(np.float64), y_m=y.astype(np.float64), z_m=np.full(n, np.nan),
        yaw_rad=np.where(np.isfinite(yaw), wrap_angle(np.nan_to_num(yaw)), np.nan),
        vx_mps=vx.astype(f32), vy_mps=vy.astype(f32), ax_mps2=nan, ay_mps2=nan.copy(),
        length_m=length, width_m=width, height_m=nan.copy(),
        pos_cov_xx=nan.copy(), pos_cov_xy=nan.copy(), pos_cov_yy=nan.copy(),
        vel_cov_xx=nan.copy(), vel_cov_xy=nan.copy(), vel_cov_yy=nan.copy(),
        acc_cov_xx=nan.copy(), acc_cov_xy=nan.copy(), acc_cov_yy=nan.copy(),
        measured_mask=np.full(n, int(measured), dtype=np.uint16),
        derived_mask=np.full(n, int(derived), dtype=np.uint16),
    )
    return tracks, RowLocator(f"{row_prefix} row ", rows)


def _derive_acceleration(tracks: Tracks, codes: np.ndarray | None = None, rank: np.ndarray | None = None
                         ) -> Tracks:
    """Fill acceleration (+ covariance) by the quadratic fit per track; return the rows in canonical
    (timestamp, track) order. ``codes`` (per row) / ``rank`` (per code, in id string order), when the caller
    has them; otherwise the ids are dictionary-encoded here (no per-row string sort). Rows already in canonical
    order are not moved."""
    if codes is None or rank is None:
        enc = pa.array(tracks.track_id, pa.string()).dictionary_encode()
        codes = enc.indices.to_numpy().astype(np.int64)
        rank = _string_rank(np.asarray(enc.dictionary.to_pylist(), dtype=object))
    ts = tracks.timestamp_ns
    key = rank[codes]
    dt, dk = np.diff(ts), np.diff(key)
    if not np.all((dt > 0) | ((dt == 0) & (dk >= 0))):
        final = np.lexsort((key, ts))
        tracks, codes, ts = tracks.take(final), codes[final], ts[final]
    # Time-sorted rows, stably sorted by track: (track, time) order for the fit.
    by_track = np.argsort(codes.astype(np.uint16) if len(rank) <= 1 << 16 else codes, kind="stable")
    d = smoothed_derivatives(ts[by_track], np.stack([tracks.x_m[by_track], tracks.y_m[by_track]], axis=1),
                             codes[by_track], k=3)
    back = np.empty(len(by_track), dtype=np.int64)
    back[by_track] = np.arange(len(by_track))
    d = {k: d[k][back] for k in ACCELERATION_KEYS}  # reordered: only the outputs used below
    tr = tracks
    tr.ax_mps2, tr.ay_mps2 = d["ax"].astype(np.float32), d["ay"].astype(np.float32)
    for c in ("xx", "xy", "yy"):
        setattr(tr, f"acc_cov_{c}", d[f"acc_{c}"].astype(np.float32))
    der = tr.derived_mask.astype(np.int64)
    der |= np.where(np.isfinite(d["ax"]), int(FieldFlag.ACCELERATION), 0)
    der |= np.where(np.isfinite(d["acc_xx"]), int(FieldFlag.ACCELERATION_COV), 0)
    tr.derived_mask = der.astype(np.uint16)
    return tr


def ingest_interaction(
    track_file: Path, *, map_id: str | None = None, frame: str | None = None,
    licence: str = "see the INTERACTION dataset licence", provenance: str = "",
) -> LogData:
    """Read one INTERACTION recording (vehicle + pedestrian file) into a canonical log.

    Args:
        track_file: ``vehicle_tracks_<NNN>.csv`` (or the pedestrian file) of the recording.
        map_id, frame: of the map the log refers to (ingested separately with the Lanelet2 adapter, origin
            :data:`INTERACTION_ORIGIN`); default ``interaction_<scenario>`` and ``<map_id>/local``.

    Raises:
        InputError: missing columns, empty or non-numeric cells (naming file, row and column).
    """
    track_file = Path(track_file)
    files = recording_files(track_file)
    m = _TRACK_FILE.match(track_file.name)
    assert m is not None  # checked by recording_files
    log_id = safe_id(f"interaction_{scenario_name(track_file)}_{m['num']}")
    map_id = map_id or map_id_for(track_file)
    rejects = Rejects(log_id)
    parts, part_codes = [], []
    for p in files:
        ped = p.name.startswith("pedestrian")
        t = read_track_csv(p, PEDESTRIAN_COLUMNS if ped else VEHICLE_COLUMNS)
        code, names = _track_codes(t, ped)
        rank = _string_rank(names)
        # Rows are built in canonical (timestamp, track) order, so neither the fit nor the writer moves a row;
        # the quarantine rules and the rejects' order still follow the file's row order.
        ts = t.column("timestamp_ms").to_numpy()
        order = np.lexsort((rank[code], ts))
        tr, rec = csv_to_tracks(t, log_id, pedestrian_file=ped, row_prefix=p.name, order=order,
                                track_codes=(code, names))
        kept = quarantine_tracks(tr, rejects, source=str(p), record=rec, track_codes=code[order],
                                 input_order=order)
        parts.append(kept)
        part_codes.append(code[order] if len(kept) == len(tr) else None)
    if len(parts) == 1:  # the rows are in canonical order already; the codes still hold without rejects
        tracks = _derive_acceleration(parts[0], part_codes[0], rank if part_codes[0] is not None else None)
    else:
        tracks = _derive_acceleration(Tracks.concat(parts))
    notes = ["time: timestamp_ms since the start of the recording (no absolute time)",
             "acceleration: causal local quadratic fit, 15 samples (k=3)"]
    speed = np.hypot(tracks.vx_mps, tracks.vy_mps)
    moving = speed > 1.0
    if moving.any():
        off = np.abs(wrap_angle(np.arctan2(tracks.vy_mps, tracks.vx_mps).astype(np.float64) - tracks.yaw_rad))
        n_bad = int((off[moving] > np.pi / 2).sum())
        if n_bad:
            notes.append(f"psi_rad disagrees with the velocity direction by > 90 deg on {n_bad} of "
                         f"{int(moving.sum())} moving rows (kept as measured)")
    meta = LogMeta(
        log_id=log_id, map_id=map_id, frame=frame or f"{map_id}/local", source_type=SOURCE_TYPE, licence=licence,
        provenance=provenance, sources=[SourceFile(path=str(p), sha256=sha256_file(p)) for p in files],
        t_start_ns=int(tracks.timestamp_ns.min()) if len(tracks) else 0,
        t_end_ns=int(tracks.timestamp_ns.max()) if len(tracks) else 0, notes=notes,
    )
    return LogData(meta=meta, tracks=tracks, ego=EgoPoses.empty(), traffic_lights=TrafficLightStates.empty(),
                   rejects=rejects)


__all__ = ["INTERACTION_CLASS_MAP", "INTERACTION_ORIGIN", "PEDESTRIAN_COLUMNS", "VEHICLE_COLUMNS", "csv_to_tracks",
           "find_map", "ingest_interaction", "is_track_file", "map_id_for", "read_track_csv", "recording_files"]


# ------------------------------------------------------------------------------------------ adapter
def _ingest(req: IngestRequest) -> Iterator[Ingested]:
    yield Ingested(log=ingest_interaction(req.path, map_id=req.map_id, frame=req.map_frame(), licence=req.licence,
                                          provenance=req.provenance))


def _recordings(track_files: list[Path]) -> list[Path]:
    """One input per recording, named by its first file (vehicle tracks, else pedestrian tracks)."""
    return sorted({recording_files(q)[0] for q in track_files})


def _expand(p: Path) -> list[Path]:
    candidates = [p, *sorted(p.rglob("*"))] if p.is_dir() else [p]
    found = [q for q in candidates if is_track_file(q)]
    if not found:
        raise InputError(f"{p}: no interaction input found (vehicle_tracks_NNN.csv)")
    return _recordings(found)


def _attached_map(track_file: Path, dest_dir: Path) -> AttachedMap:
    return AttachedMap(map_id_for(track_file), find_map(track_file))


def _is_map(q: Path) -> bool:
    """An ``.osm`` in ``<root>/maps`` beside ``<root>/recorded_trackfiles``: read through its track files."""
    return q.suffix == ".osm" and q.parent.name == "maps" and (q.parent.parent / "recorded_trackfiles").is_dir()


ADAPTER = Adapter(
    name="interaction", detect=is_track_file,
    detect_rule="`vehicle_tracks_NNN.csv`, `pedestrian_tracks_NNN.csv` (its map: `<root>/maps/<scenario>.osm`)",
    recipe="interaction", licence="INTERACTION dataset licence (non-commercial research use)", ingest=_ingest,
    expand=_expand, find=lambda folder, entries: _recordings([q for q in entries if is_track_file(q)]),
    takes_map=True, attached_map=_attached_map, map_origin=INTERACTION_ORIGIN, owns=_is_map,
)
