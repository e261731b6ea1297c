"""Ingest stage: raw sources -> canonical tables.

Partitions are one map source or one log each. Every task function is pure: it reads its input
files, writes its own canonical folder and returns a JSON-able summary; nothing is shared between
tasks, so the executor and the worker count cannot change the output bytes.

Source types:

* ``autoware-mcap``: a ROS 2 MCAP file. Its map is the attached ``.osm`` (or ``--map``).
* ``lanelet2``: a Lanelet2 ``.osm`` map.
* ``av2-sensor``: an Argoverse 2 sensor log folder (annotations, ego poses, ``map/`` archive).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rotr_data.canonical import io as cio
from rotr_data.canonical.store import read_map, safe_id, write_log, write_map
from rotr_data.config import SOURCE_TYPES, IngestConfig
from rotr_data.errors import InputError, PartialInputError

AV2_ANNOTATIONS = ("annotations.feather", "annotations_with_ego.feather")


@dataclass(frozen=True)
class SourceInput:
    """One detected input: a file or folder and its source type."""

    path: Path
    source_type: str


def _is_av2_log(p: Path) -> bool:
    has_ann = any((p / a).exists() for a in AV2_ANNOTATIONS)
    return p.is_dir() and has_ann and (p / "city_SE3_egovehicle.feather").exists()


def detect_inputs(paths: list[Path], *, source_type: str | None = None) -> list[SourceInput]:
    """Resolve INPUT paths to typed inputs, recursing into folders. Sorted, de-duplicated."""
    found: dict[Path, str] = {}

    def add(p: Path, st: str) -> None:
        found.setdefault(p.resolve(), st)

    for raw in paths:
        p = Path(raw)
        if not p.exists():
            raise InputError(f"{p}: no such file or folder")
        if source_type is not None:
            if source_type == "av2-sensor" and p.is_dir() and not _is_av2_log(p):
                subs = sorted(q for q in p.iterdir() if _is_av2_log(q))
                if not subs:
                    raise InputError(f"{p}: not an Argoverse 2 sensor log folder (needs {AV2_ANNOTATIONS[0]} "
                                     "and city_SE3_egovehicle.feather)")
                for q in subs:
                    add(q, source_type)
            elif source_type in ("autoware-mcap", "lanelet2") and p.is_dir():
                suffix = ".mcap" if source_type == "autoware-mcap" else ".osm"
                files = sorted(p.rglob(f"*{suffix}"))
                if not files:
                    raise InputError(f"{p}: no {suffix} files found for source type {source_type}")
                for q in files:
                    add(q, source_type)
            else:
                add(p, source_type)
            continue
        if p.is_file():
            if p.suffix == ".mcap":
                add(p, "autoware-mcap")
            elif p.suffix == ".osm":
                add(p, "lanelet2")
            else:
                raise InputError(f"{p}: cannot detect the source type (expected .mcap, .osm or an AV2 log folder); "
                                 f"pass SOURCE_TYPE explicitly ({', '.join(SOURCE_TYPES)})")
        elif _is_av2_log(p):
            add(p, "av2-sensor")
        else:
            before = len(found)
            for q in sorted(p.rglob("*")):
                if q.is_file() and q.suffix in (".mcap", ".osm"):
                    add(q, "autoware-mcap" if q.suffix == ".mcap" else "lanelet2")
                elif _is_av2_log(q):
                    add(q, "av2-sensor")
            if len(found) == before:
                raise InputError(f"{p}: no inputs found (looked for .mcap, .osm and AV2 log folders)")
    return [SourceInput(p, st) for p, st in sorted(found.items(), key=lambda kv: str(kv[0]))]


# --------------------------------------------------------------------------------------- tasks
@dataclass(frozen=True)
class MapTask:
    """Ingest one Lanelet2 map file into ``canonical/maps/<map_id>``."""

    osm_path: Path
    map_id: str
    out_root: Path
    licence: str
    provenance: str
    origin: tuple[float, float] | None = None
    frame_id: str | None = None


@dataclass(frozen=True)
class LogTask:
    """Ingest one log into ``canonical/logs/<log_id>`` (and its map, for AV2)."""

    path: Path
    source_type: str
    out_root: Path
    licence: str
    provenance: str
    map_id: str | None = None
    ingest: IngestConfig = field(default_factory=IngestConfig)


def _output_summary(folder: Path) -> list[dict[str, Any]]:
    out = []
    for p in sorted(folder.iterdir()):
        if p.is_file() and not p.name.startswith("."):
            rows = None
            if p.suffix == ".parquet":
                import pyarrow.parquet as pq

                rows = pq.ParquetFile(p).metadata.num_rows
            out.append({"path": p.name, "rows": rows, "sha256": cio.sha256_file(p)})
    return out


def _relativize_sources(sources: list, out_root: Path) -> None:
    """Store input paths relative to the dataset folder when inside it, so that the canonical files do not
    depend on where the dataset lives."""
    base = out_root.resolve().parent
    for s in sources:
        try:
            s.path = str(Path(s.path).resolve().relative_to(base))
        except ValueError:
            s.path = str(Path(s.path).resolve())


def run_map_task(task: MapTask) -> dict[str, Any]:
    from rotr_data.adapters.lanelet2_osm import ingest_lanelet2

    vmap = ingest_lanelet2(task.osm_path, map_id=task.map_id, origin=task.origin, licence=task.licence,
                           provenance=task.provenance, frame_id=task.frame_id)
    _relativize_sources(vmap.meta.sources, task.out_root)
    folder = write_map(task.out_root, vmap)
    return {
        "kind": "map",
        "map_id": vmap.meta.map_id,
        "folder": str(folder.relative_to(task.out_root)),
        "outputs": _output_summary(folder),
        "warnings": list(vmap.meta.warnings),
        "intersections": vmap.intersections.num_rows,
        "licence": vmap.meta.licence,
        "provenance": vmap.meta.provenance,
    }


def _signal_lanes(out_root: Path, map_id: str | None) -> dict[str, list[str]] | None:
    if not map_id:
        return None
    folder = out_root / "maps" / map_id
    if not (folder / "map.json").exists():
        return None
    tll = read_map(folder).traffic_light_lanes.to_pydict()
    lanes: dict[str, list[str]] = {}
    for sig, lane in zip(tll["signal_id"], tll["lane_id"]):
        lanes.setdefault(sig, []).append(lane)
    return {k: sorted(set(v)) for k, v in lanes.items()}


def run_log_task(task: LogTask) -> dict[str, Any]:
    partial_error: str | None = None
    if task.source_type == "autoware-mcap":
        from rotr_data.adapters.autoware_mcap import ingest_autoware_mcap
        from rotr_data.ros2.writer import AutowareTopics

        t = task.ingest.topics
        topics = AutowareTopics(objects=t.objects, signals=t.signals, odometry=t.odometry)
        res = ingest_autoware_mcap(
            task.path, topics=topics, signal_lanes=_signal_lanes(task.out_root, task.map_id),
            licence=task.licence, provenance=task.provenance, allow_partial=task.ingest.allow_partial,
        )
        log = res.log
        if task.map_id:
            log.meta.map_id = task.map_id
            map_json = task.out_root / "maps" / task.map_id / "map.json"
            if map_json.exists():
                # The log's positions are in its map's metric frame: name that frame, as the map does.
                log.meta.frame = cio.read_json(map_json)["frame"]
            elif not log.meta.frame.startswith(f"{task.map_id}/"):
                log.meta.frame = f"{task.map_id}/{log.meta.frame.split('/')[-1]}"
        if log.meta.partial:
            pi = log.meta.partial
            partial_error = f"{task.path}: {pi.get('summary')}"
        extra_maps: list[dict[str, Any]] = []
    elif task.source_type == "av2-sensor":
        from rotr_data.adapters.av2_sensor import ingest_av2_sensor

        log, vmap = ingest_av2_sensor(task.path, licence=task.licence, provenance=task.provenance)
        _relativize_sources(vmap.meta.sources, task.out_root)
        folder = write_map(task.out_root, vmap)
        extra_maps = [{
            "kind": "map", "map_id": vmap.meta.map_id, "folder": str(folder.relative_to(task.out_root)),
            "outputs": _output_summary(folder), "warnings": list(vmap.meta.warnings),
            "intersections": vmap.intersections.num_rows, "licence": vmap.meta.licence,
            "provenance": vmap.meta.provenance,
        }]
    else:  # pragma: no cover - guarded by detect_inputs
        raise InputError(f"{task.path}: source type {task.source_type} has no log adapter")
    log.meta.log_id = safe_id(log.meta.log_id)
    _relativize_sources(log.meta.sources, task.out_root)
    folder = write_log(task.out_root, log)
    return {
        "kind": "log",
        "log_id": log.meta.log_id,
        "map_id": log.meta.map_id,
        "folder": str(folder.relative_to(task.out_root)),
        "outputs": _output_summary(folder),
        "row_counts": dict(log.meta.row_counts),
        "reject_counts": dict(log.meta.reject_counts),
        "partial": log.meta.partial,
        "partial_error": partial_error,
        "licence": log.meta.licence,
        "provenance": log.meta.provenance,
        "maps": extra_maps,
    }


# ---------------------------------------------------------------------------- map discovery
def extract_mcap_map(mcap_path: Path, dest_dir: Path) -> tuple[str | None, Path | None, dict[str, str]]:
    """Find the ``.osm`` attachment and ``rotr.log`` metadata of an MCAP without decoding messages.

    The attachment is written to ``dest_dir/<sha256[:16]>/<name>`` (content-addressed, so logs that
    carry the same map share one file). Returns (map_id, path, metadata).
    """
    from rotr_data.ros2.mcapio import scan_mcap
    from rotr_data.ros2.writer import METADATA_NAME

    try:
        data = Path(mcap_path).read_bytes()
    except OSError as exc:
        raise InputError(f"{mcap_path}: cannot read: {exc}") from None
    # The tolerant scanner, not the mcap package: a damaged file (no summary, a cut or corrupt record)
    # still yields the attachments before the damage, and attachment CRCs are checked.
    scan = scan_mcap(data, decode_chunks=False)
    meta: dict[str, str] = dict(scan.metadata.get(METADATA_NAME, {}))
    found = next((a for a in scan.attachments if a[0].endswith(".osm")), None)
    if scan.error:
        # The log task reports the damage in detail (and names a cut-off map attachment).
        meta["_scan_error"] = scan.error
    if found is None:
        return meta.get("map_id"), None, meta
    name, _t, _media, blob = found
    digest = hashlib.sha256(blob).hexdigest()
    dest = dest_dir / digest[:16] / Path(name).name
    if not dest.exists():
        cio.atomic_write_bytes(dest, blob)
    map_id = meta.get("map_id") or safe_id(Path(name).stem)
    return map_id, dest, meta


__all__ = [
    "LogTask", "MapTask", "PartialInputError", "SourceInput", "detect_inputs", "extract_mcap_map",
    "run_log_task", "run_map_task",
]
