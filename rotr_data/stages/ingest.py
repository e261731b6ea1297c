"""Ingest stage: raw sources -> canonical tables.

Partitions are one map source or one log each. Every task function is pure: it reads its input
files, writes its own canonical folder and returns a JSON-able summary; nothing is shared between
tasks, so the executor and the worker count cannot change the output bytes.

Source types:

* ``autoware-mcap``: a ROS 2 MCAP file. Its map is the attached ``.osm`` (or ``--map``).
* ``lanelet2``: a Lanelet2 ``.osm`` map.
* ``av2-sensor``: an Argoverse 2 sensor log folder (annotations, ego poses, ``map/`` archive).
* ``av2-motion``: an Argoverse 2 motion-forecasting scenario folder (``scenario_*.parquet`` + map archive).
* ``interaction``: an INTERACTION ``vehicle_tracks_NNN.csv`` (+ ``pedestrian_tracks_NNN.csv``); its map is
  ``maps/<scenario>.osm`` of the dataset root (or ``--map``), read as Lanelet2 about (0, 0).
* ``lyft-l5``: an l5kit ``.zarr`` folder (one log per scene; ``meta.json`` beside it); no map unless ``--map``.
* ``waymo-motion``: a WOMD scenario TFRecord (``*.tfrecord``, ``*.tfrecord-NNNNN-of-NNNNN``); one log and
  one map per scenario record.
* ``scenarionet``: a ScenarioNet scenario pickle (``sd_*.pkl``), or a dataset folder with
  ``dataset_summary.pkl`` / ``dataset_mapping.pkl`` (expanded to its scenario files).
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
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


def _more_source(p: Path) -> str | None:
    """Source type of the folders / files of the motion-forecasting adapters (None if not one of theirs)."""
    from rotr_data.adapters.av2_motion import is_scenario_folder
    from rotr_data.adapters.interaction import is_track_file
    from rotr_data.adapters.lyft_l5 import is_lyft_zarr

    if p.is_file():
        return "interaction" if is_track_file(p) else None
    if is_scenario_folder(p):
        return "av2-motion"
    return "lyft-l5" if is_lyft_zarr(p) else None


def _more_inputs(p: Path, st: str) -> list[Path]:
    """Inputs of source type ``st`` at or below ``p``; an INTERACTION recording is named by one file."""
    from rotr_data.adapters.interaction import recording_files

    if p.is_dir():
        found = [q for q in [p, *sorted(p.rglob("*"))] if _more_source(q) == st]
    else:
        found = [p] if _more_source(p) == st else []
    if st == "interaction":
        found = sorted({recording_files(q)[0] for q in found})
    return found


def _is_interaction_map(q: Path) -> bool:
    """An ``.osm`` in ``<root>/maps`` beside ``<root>/recorded_trackfiles``: read through its track files."""
    return q.suffix == ".osm" and q.parent.name == "maps" and (q.parent.parent / "recorded_trackfiles").is_dir()


def _womd_files(p: Path) -> list[Path]:
    from rotr_data.adapters.waymo_motion import is_womd_tfrecord

    return sorted(q for q in p.rglob("*") if q.is_file() and is_womd_tfrecord(q))


def _scenarionet_files(p: Path, *, any_pkl: bool) -> list[Path]:
    """Scenario pickles of a folder: a dataset folder's listed files, else ``sd_*.pkl`` (any ``*.pkl`` but
    ``dataset_*.pkl`` when ``any_pkl``), recursively."""
    from rotr_data.adapters import scenarionet as sn

    if sn.is_dataset_folder(p):
        return sn.scenario_files(p)
    out: list[Path] = []
    for q in sorted(p.rglob("*.pkl")):
        if sn.is_dataset_folder(q.parent) and q.parent != p:
            continue  # listed by its own summary below
        if q.name.startswith("sd_") or (any_pkl and not q.name.startswith("dataset_")):
            out.append(q)
    for d in sorted({q.parent for q in p.rglob(sn.SUMMARY_FILE)} - {p}):
        out += sn.scenario_files(d)
    return sorted(set(out))


def detect_inputs(paths: list[Path], *, source_type: str | None = None) -> list[SourceInput]:
    """Resolve INPUT paths to typed inputs, recursing into folders. Sorted, de-duplicated."""
    found: dict[Path, str] = {}

    def add(p: Path, st: str) -> None:
        found.setdefault(p.resolve(), st)

    for raw in paths:
        p = Path(raw)
        if not p.exists():
            raise InputError(f"{p}: no such file or folder")
        if source_type in ("av2-motion", "interaction", "lyft-l5"):
            subs = _more_inputs(p, source_type)
            if not subs:
                raise InputError(f"{p}: no {source_type} input found (av2-motion: a folder with scenario_*.parquet "
                                 "and log_map_archive_*.json; interaction: vehicle_tracks_NNN.csv; lyft-l5: an "
                                 "l5kit .zarr folder)")
            for q in subs:
                add(q, source_type)
            continue
        if source_type is not None:
            if source_type == "av2-sensor" and p.is_dir() and not _is_av2_log(p):
                subs = sorted(q for q in p.iterdir() if _is_av2_log(q))
                if not subs:
                    raise InputError(f"{p}: not an Argoverse 2 sensor log folder (needs {AV2_ANNOTATIONS[0]} "
                                     "and city_SE3_egovehicle.feather)")
                for q in subs:
                    add(q, source_type)
            elif source_type in ("waymo-motion", "scenarionet") and p.is_dir():
                files = _womd_files(p) if source_type == "waymo-motion" else _scenarionet_files(p, any_pkl=True)
                if not files:
                    raise InputError(f"{p}: no {'*.tfrecord' if source_type == 'waymo-motion' else '*.pkl'} "
                                     f"files found for source type {source_type}")
                for q in files:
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
        more = _more_source(p)
        if more is not None:
            for q in _more_inputs(p, more):
                add(q, more)
        elif p.is_file():
            if p.suffix == ".mcap":
                add(p, "autoware-mcap")
            elif p.suffix == ".osm":
                add(p, "lanelet2")
            elif ".tfrecord" in p.name:
                add(p, "waymo-motion")
            elif p.suffix == ".pkl" and p.name.startswith("sd_"):
                add(p, "scenarionet")
            else:
                raise InputError(f"{p}: cannot detect the source type (expected .mcap, .osm or an AV2 log folder); "
                                 f"pass SOURCE_TYPE explicitly ({', '.join(SOURCE_TYPES)})")
        elif _is_av2_log(p):
            add(p, "av2-sensor")
        else:
            before = len(found)
            for q in _womd_files(p):
                add(q, "waymo-motion")
            for q in _scenarionet_files(p, any_pkl=False):
                add(q, "scenarionet")
            for q in sorted(p.rglob("*")):
                more = _more_source(q)
                if more is not None:
                    for r in _more_inputs(q, more):
                        add(r, more)
                elif q.is_file() and q.suffix in (".mcap", ".osm") and not _is_interaction_map(q):
                    add(q, "autoware-mcap" if q.suffix == ".mcap" else "lanelet2")
                elif _is_av2_log(q):
                    add(q, "av2-sensor")
            if len(found) == before:
                raise InputError(f"{p}: no inputs found (looked for .mcap, .osm, AV2 sensor and motion folders, "
                                 "INTERACTION track files, l5kit .zarr folders, WOMD .tfrecord and ScenarioNet "
                                 "sd_*.pkl files)")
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
    return _write_map_summary(task, vmap)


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
        extra_maps = [_write_map_summary(task, vmap)]
    elif task.source_type == "av2-motion":
        from rotr_data.adapters.av2_motion import ingest_av2_motion

        log, vmap = ingest_av2_motion(task.path, licence=task.licence, provenance=task.provenance)
        extra_maps = [_write_map_summary(task, vmap)]
    elif task.source_type == "interaction":
        from rotr_data.adapters.interaction import ingest_interaction

        log = ingest_interaction(task.path, map_id=task.map_id, frame=_map_frame(task.out_root, task.map_id),
                                 licence=task.licence, provenance=task.provenance)
        extra_maps = []
    elif task.source_type == "lyft-l5":
        from rotr_data.adapters.lyft_l5 import iter_lyft_l5

        frame = _map_frame(task.out_root, task.map_id)
        logs = []
        for lg in iter_lyft_l5(task.path, licence=task.licence, provenance=task.provenance):
            if task.map_id:
                # --map: the map must be in the scene's world frame; the log takes its id and frame name.
                lg.meta.map_id, lg.meta.frame = task.map_id, frame or lg.meta.frame
                lg.meta.notes = [n for n in lg.meta.notes if not n.startswith("map: none")]
                lg.meta.notes.append(f"map: {task.map_id} (--map)")
            logs.append(_write_log_summary(task, lg, None, []))
        return {"kind": "logs", "logs": logs}
    elif task.source_type in ("waymo-motion", "scenarionet"):
        # Written one scenario at a time: a WOMD shard holds hundreds.
        done = [_write_log_summary(task, lg, None, [_write_map_summary(task, vm)]) for lg, vm in _read_scenarios(task)]
        if not done:
            raise InputError(f"{task.path}: TFRecord file holds no records")
        return {"kind": "logs", "logs": done}
    else:  # pragma: no cover - guarded by detect_inputs
        raise InputError(f"{task.path}: source type {task.source_type} has no log adapter")
    return _write_log_summary(task, log, partial_error, extra_maps)


def _map_frame(out_root: Path, map_id: str | None) -> str | None:
    """The frame named by an ingested map's ``map.json`` (None if no such map)."""
    p = out_root / "maps" / (map_id or "") / "map.json"
    return cio.read_json(p)["frame"] if map_id and p.exists() else None


def _write_log_summary(task: LogTask, log: Any, partial_error: str | None, extra_maps: list[dict[str, Any]]
                       ) -> dict[str, Any]:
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


def _read_scenarios(task: LogTask) -> Iterator[tuple[Any, Any]]:
    """(log, map) pairs of a scenario-based source: one per WOMD record, one per ScenarioNet file."""
    if task.source_type == "waymo-motion":
        from rotr_data.adapters.waymo_motion import iter_waymo_motion

        return iter_waymo_motion(task.path, licence=task.licence, provenance=task.provenance)
    from rotr_data.adapters.scenarionet import ingest_scenarionet
    from rotr_data.config import load_recipe

    # The built-in recipe's tag is a fallback: each log then takes its source dataset's licence. A --licence or
    # another recipe's tag wins.
    builtin = load_recipe("scenarionet").licence
    return iter([ingest_scenarionet(task.path, licence=None if task.licence == builtin else task.licence,
                                    provenance=task.provenance)])


def _write_map_summary(task: LogTask | MapTask, vmap: Any) -> dict[str, Any]:
    """Write a canonical map (sources relative to the dataset) and return its manifest entry."""
    _relativize_sources(vmap.meta.sources, task.out_root)
    folder = write_map(task.out_root, vmap)
    return {
        "kind": "map", "map_id": vmap.meta.map_id, "folder": str(folder.relative_to(task.out_root)),
        "outputs": _output_summary(folder), "warnings": list(vmap.meta.warnings),
        "intersections": vmap.intersections.num_rows, "licence": vmap.meta.licence,
        "provenance": vmap.meta.provenance,
    }


# ---------------------------------------------------------------------------- map discovery
def extract_mcap_map(mcap_path: Path, dest_dir: Path) -> tuple[str | None, Path | None, dict[str, str]]:
    """Find the ``.osm`` attachment and ``rotr.log`` metadata of an MCAP without decoding messages.

    The attachment is written to ``dest_dir/<sha256[:16]>/<name>`` (content-addressed, so logs that
    carry the same map share one file). Returns (map_id, path, metadata).
    """
    from rotr_data.ros2.mcapio import scan_mcap, stream_scan
    from rotr_data.ros2.writer import METADATA_NAME

    # An intact file: attachments and metadata from its summary's indexes (no chunk is read). A damaged one
    # (no usable summary, a cut or corrupt record): the tolerant scanner, which still yields the attachments
    # before the damage; attachment CRCs are checked either way.
    scan = stream_scan(mcap_path, [])
    if scan is None:
        try:
            data = Path(mcap_path).read_bytes()
        except OSError as exc:
            raise InputError(f"{mcap_path}: cannot read: {exc}") from None
        scan = scan_mcap(data, decode_chunks=False)
        del data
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


# ------------------------------------------------------------------------------------- plan / reduce
RECIPE_FOR_SOURCE = {"autoware-mcap": "autoware_mcap", "lanelet2": "lanelet2", "av2-sensor": "av2_sensor",
                     "av2-motion": "av2_motion", "interaction": "interaction", "lyft-l5": "lyft_l5",
                     "waymo-motion": "waymo_motion", "scenarionet": "scenarionet"}
"""The built-in recipe of each source type (its licence/provenance tag)."""


def _tag_for(source_type: str, opts: Any) -> tuple[str, str]:
    """Licence / provenance tag: the recipe's when it names this source type, else that source's recipe."""
    from rotr_data.config import load_recipe

    if opts.licence:
        return opts.licence, opts.recipe.provenance
    if opts.recipe.source_type == source_type:
        return opts.recipe.licence, opts.recipe.provenance
    r = load_recipe(RECIPE_FOR_SOURCE[source_type])
    return r.licence, r.provenance


def plan_ingest(ctx: Any) -> Any:
    """Raw -> canonical tasks: one per map, then one per log (a log task reads its map). ``ctx.ingest``:
    ``options`` (the build options), ``inputs`` (detected :class:`SourceInput`) and ``tags_from_logs`` (the
    generated sample world, whose networks differ in licence: each MCAP log and its attached map take the
    licence/provenance of the log's ``rotr.log`` metadata)."""
    from rotr_data.canonical import io as cio
    from rotr_data.canonical.store import safe_id
    from rotr_data.errors import InputError
    from rotr_data.journal import stat_digest, task_key
    from rotr_data.stages.base import Plan, TaskBatch

    opts = ctx.ingest.options
    inputs: list[SourceInput] = list(ctx.ingest.inputs)
    tags_from_logs = ctx.ingest.tags_from_logs
    canonical = opts.out_dir / "canonical"
    canonical.mkdir(parents=True, exist_ok=True)
    map_tasks: dict[str, MapTask] = {}
    map_sources: dict[str, str] = {}
    log_tasks: list[LogTask] = []
    ingest_cfg = opts.recipe.ingest
    if opts.allow_partial:
        ingest_cfg = ingest_cfg.model_copy(update={"allow_partial": True})

    def add_map(osm: Path, map_id: str, st: str = "lanelet2", origin: tuple[float, float] | None = None,
                tag: tuple[str, str] | None = None) -> str:
        """Register a map source; returns the map id it is ingested under (an identical file that is already
        registered keeps its first id, so one map never becomes two)."""
        licence, prov = tag or _tag_for(st, opts)
        digest = cio.sha256_file(osm)
        same = [k for k, d in map_sources.items() if d == digest]
        if same:
            return same[0]
        if map_id in map_sources:
            raise InputError(
                f"{osm}: map id {map_id!r} is already used by a different map ({map_tasks[map_id].osm_path})"
            )
        map_sources[map_id] = digest
        map_tasks[map_id] = MapTask(osm, map_id, canonical, licence, prov, origin or ingest_cfg.map_origin_lat_lon,
                                    ingest_cfg.map_frame_id)
        return map_id

    override_id = None
    if opts.map_override is not None:
        if not opts.map_override.exists():
            raise InputError(f"{opts.map_override}: --map file not found")
        # INTERACTION positions are metres about (0, 0): a --map given for them is projected the same way.
        from rotr_data.adapters.interaction import INTERACTION_ORIGIN

        origin = INTERACTION_ORIGIN if any(si.source_type == "interaction" for si in inputs) else None
        # The map carries the tag of the logs it serves when they are of one source type.
        kinds = {si.source_type for si in inputs} - {"lanelet2"}
        st = kinds.pop() if len(kinds) == 1 else "autoware-mcap"
        override_id = add_map(opts.map_override, safe_id(opts.map_override.stem), st, origin)
    # Maps attached to logs first, then standalone .osm inputs: a standalone copy of an attached map is
    # recognised by its content and not ingested twice.
    ordered = sorted(inputs, key=lambda si: si.source_type == "lanelet2")  # stable: keeps the input order
    for si in ordered:
        if si.source_type == "lanelet2":
            add_map(si.path, safe_id(si.path.stem))
        elif si.source_type == "autoware-mcap":
            map_id = override_id
            if map_id is None:
                mid, osm, meta = extract_mcap_map(si.path, canonical / "map_sources")
                tag = (meta["licence"], meta.get("provenance", "")) if tags_from_logs and meta.get("licence") \
                    else None
                if osm is not None and mid is not None:
                    mid = add_map(osm, mid, "autoware-mcap", tag=tag)
                map_id = mid
            else:
                tag = None
            licence, prov = tag or _tag_for(si.source_type, opts)
            log_tasks.append(LogTask(si.path, si.source_type, canonical, licence, prov, map_id, ingest_cfg))
        elif si.source_type in ("interaction", "lyft-l5"):
            map_id = override_id
            if map_id is None and si.source_type == "interaction":
                from rotr_data.adapters.interaction import INTERACTION_ORIGIN, find_map, map_id_for

                map_id = add_map(find_map(si.path), map_id_for(si.path), "interaction", INTERACTION_ORIGIN)
            licence, prov = _tag_for(si.source_type, opts)
            log_tasks.append(LogTask(si.path, si.source_type, canonical, licence, prov, map_id, ingest_cfg))
        else:
            licence, prov = _tag_for(si.source_type, opts)
            log_tasks.append(LogTask(si.path, si.source_type, canonical, licence, prov, None, ingest_cfg))

    # Journaled (rotr_data.journal): a rerun after a kill, or with logs added, reuses every completed task
    # whose inputs are unchanged.
    dataset_dir = canonical.parent
    map_list = [map_tasks[k] for k in sorted(map_tasks)]
    map_keys = [task_key("ingest-map", t, dataset_dir=dataset_dir, inputs=[stat_digest(t.osm_path)])
                for t in map_list]
    def log_keys(done: list[list[Any]]) -> list[str]:
        # A log task reads its map (signal lanes, frame): the map's output digests are part of its key.
        map_digest = {r["map_id"]: cio.canonical_json(r["outputs"]).decode() for r in done[0]}
        return [task_key("ingest-log", t, dataset_dir=dataset_dir,
                         inputs=[stat_digest(t.path), map_digest.get(t.map_id or "", "")]) for t in log_tasks]

    return Plan([
        TaskBatch("ingest-maps", run_map_task, map_list, map_keys, "ingest maps",
                  valid=lambda r: outputs_unchanged(canonical, r)),
        TaskBatch("ingest-logs", run_log_task, log_tasks, log_keys, "ingest logs",
                  valid=lambda r: outputs_unchanged(canonical, r)),
    ], {"map_sources": map_sources, "log_tasks": log_tasks, "map_count": len(map_list)})


def reduce_ingest(ctx: Any, plan: Any, results: list[list[Any]]) -> Any:
    """Task results -> the ingest entry (maps, logs, map sources; reused counts for ``run.json``)."""
    from rotr_data.errors import InputError
    from rotr_data.stages.base import StageOutcome

    map_results, log_results = results
    log_tasks = plan.state["log_tasks"]
    map_sources = plan.state["map_sources"]
    maps = {r["map_id"]: r for r in map_results}
    # A multi-scene source (lyft-l5) returns one summary per scene log.
    log_results, log_tasks = (
        [x for r in log_results for x in (r["logs"] if r.get("kind") == "logs" else [r])],
        [t for r, t in zip(log_results, log_tasks) for _ in (r["logs"] if r.get("kind") == "logs" else [r])],
    )
    for r in log_results:
        for m in r.pop("maps", []):
            maps.setdefault(m["map_id"], m)
    seen: dict[str, str] = {}
    for r, t in zip(log_results, log_tasks):
        if r["log_id"] in seen:
            raise InputError(f"{t.path}: log id {r['log_id']!r} already produced by {seen[r['log_id']]}")
        seen[r["log_id"]] = str(t.path)
    return StageOutcome({
        "maps": [maps[k] for k in sorted(maps)],
        "logs": sorted(log_results, key=lambda r: r["log_id"]),
        "map_sources": {k: map_sources[k] for k in sorted(map_sources)},
    })


def outputs_unchanged(canonical: Path, result: Any) -> bool:
    """A journaled ingest result still describes the files on disk (its folders' outputs, nested ones too)."""
    if not isinstance(result, dict):
        return False
    from rotr_data.journal import files_unchanged

    if "folder" in result and not files_unchanged(canonical / result["folder"], result.get("outputs") or []):
        return False
    return all(outputs_unchanged(canonical, sub) for sub in (result.get("maps") or []) + (result.get("logs") or []))
