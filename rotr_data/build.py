"""``rotr-data build``: run the stages and write the dataset manifest.

Output layout::

    DIR/raw/                 generated sample world (only when no INPUT is given)
    DIR/canonical/           canonical tables (see rotr_data.canonical.store)
    DIR/canonical/map_sources/<sha16>/<name>.osm   maps extracted from MCAP attachments
    DIR/manifest.json        deterministic: config, schema versions, inputs + sha256, stage outputs
    DIR/run.json             timings, host, package versions (differs run to run)

The manifest is byte-identical for the same inputs and config, whatever the worker count.
"""

from __future__ import annotations

import platform
import sys
import time
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

from rotr_data import __version__
from rotr_data.canonical import io as cio
from rotr_data.canonical.store import LOG_META_VERSION, MAP_META_VERSION, safe_id
from rotr_data.canonical.tables import ALL_TABLES
from rotr_data.config import Recipe, load_recipe
from rotr_data.errors import InputError
from rotr_data.executor import Executor, default_workers, make_executor
from rotr_data.journal import files_unchanged, journaled_map, stat_digest, task_key
from rotr_data.lock import output_lock
from rotr_data.manifest import (  # noqa: F401 (ALL_STAGES, STALE re-exported)
    ALL_STAGES,
    MANIFEST_VERSION,
    STALE,
    log_inputs_digest,
    update_manifest,
)
from rotr_data.stages.ingest import (
    LogTask,
    MapTask,
    SourceInput,
    detect_inputs,
    extract_mcap_map,
    run_log_task,
    run_map_task,
)

RECIPE_FOR_SOURCE = {"autoware-mcap": "autoware_mcap", "lanelet2": "lanelet2", "av2-sensor": "av2_sensor",
                     "av2-motion": "av2_motion", "interaction": "interaction", "lyft-l5": "lyft_l5",
                     "waymo-motion": "waymo_motion", "scenarionet": "scenarionet"}


@dataclass
class BuildOptions:
    """What the user asked for on the command line."""

    inputs: list[Path]
    """Local paths; :func:`build` also takes ``s3://``, ``gs://`` and ``file://`` URIs (as strings)."""
    out_dir: Path
    """The dataset folder; :func:`build` also takes a URI (as a string)."""
    recipe: Recipe
    source_type: str | None = None
    map_override: Path | None = None
    workers: int | None = None
    executor: str = "local"
    """``local`` (a process pool) or ``ray`` (see rotr_data.executor)."""
    ray_address: str | None = None
    quiet: bool = False
    allow_partial: bool = False
    licence: str | None = None
    stages: tuple[str, ...] = ("ingest", "events", "split", "normalize", "rasterize", "stats")
    split_overrides: dict[str, Any] = field(default_factory=dict)
    """SplitConfig fields given on the command line; they win over the recipe."""
    input_labels: dict[str, str] = field(default_factory=dict)
    """Staged input folder or file (local path) -> the URI it was fetched from (filled by :func:`build`); the
    manifest records the URI."""


@dataclass
class BuildResult:
    manifest_path: Path
    manifest: dict[str, Any]
    run: dict[str, Any]
    warnings: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    published: dict[str, Any] | None = None
    """For an object-store ``--out``: the URI and what :func:`rotr_data.storage.publish` uploaded."""


def _rel(path: Path, base: Path) -> str:
    path = Path(path).resolve()
    try:
        return str(path.relative_to(base.resolve()))
    except ValueError:
        return str(path)


def _tag_for(source_type: str, opts: BuildOptions) -> tuple[str, str]:
    """Licence / provenance tag: the recipe's when it names this source type, else that source's recipe."""
    if opts.licence:
        return opts.licence, opts.recipe.provenance
    if opts.recipe.source_type == source_type:
        return opts.recipe.licence, opts.recipe.provenance
    r = load_recipe(RECIPE_FOR_SOURCE[source_type])
    return r.licence, r.provenance


def generate_raw(opts: BuildOptions, executor: Executor) -> list[Path]:
    """Generate the recipe's sample world into ``DIR/raw`` (reused when already complete and identical)."""
    from rotr_data.sampleworld.generate import SampleWorldConfig, generate_sample_world

    cfg = SampleWorldConfig.from_dict(opts.recipe.sample_world or {})
    raw = opts.out_dir / "raw"
    # Generated on this machine (its own pool): a Ray cluster's CPU count says nothing about local cores.
    generate_sample_world(raw, cfg, workers=min(executor.workers, default_workers()), progress=not opts.quiet)
    return [raw]


def ingest(opts: BuildOptions, inputs: list[SourceInput], executor: Executor, *,
           tags_from_logs: bool = False) -> dict[str, Any]:
    """Raw -> canonical. ``tags_from_logs`` (the generated sample world, whose networks differ in licence):
    each MCAP log and its attached map take the licence/provenance of the log's ``rotr.log`` metadata."""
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
    map_results, reused_maps = journaled_map(executor, run_map_task, map_list, map_keys, dataset_dir=dataset_dir,
                                             stage="ingest-maps", desc="ingest maps",
                                             valid=lambda r: _outputs_unchanged(canonical, r))
    # A log task reads its map (signal lanes, frame): the map's output digests are part of its key.
    map_digest = {r["map_id"]: cio.canonical_json(r["outputs"]).decode() for r in map_results}
    log_keys = [task_key("ingest-log", t, dataset_dir=dataset_dir,
                         inputs=[stat_digest(t.path), map_digest.get(t.map_id or "", "")]) for t in log_tasks]
    log_results, reused_logs = journaled_map(executor, run_log_task, log_tasks, log_keys, dataset_dir=dataset_dir,
                                             stage="ingest-logs", desc="ingest logs",
                                             valid=lambda r: _outputs_unchanged(canonical, r))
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
    return {
        "maps": [maps[k] for k in sorted(maps)],
        "logs": sorted(log_results, key=lambda r: r["log_id"]),
        "map_sources": {k: map_sources[k] for k in sorted(map_sources)},
        "reused": {"map_tasks": reused_maps, "log_tasks": reused_logs},
    }


def _outputs_unchanged(canonical: Path, result: Any) -> bool:
    """A journaled ingest result still describes the files on disk (its folders' outputs, nested ones too)."""
    if not isinstance(result, dict):
        return False
    if "folder" in result and not files_unchanged(canonical / result["folder"], result.get("outputs") or []):
        return False
    return all(_outputs_unchanged(canonical, sub) for sub in (result.get("maps") or []) + (result.get("logs") or []))


def _package_versions() -> dict[str, str]:
    out = {}
    for name in ("numpy", "pyarrow", "mcap", "mcap-ros2-support", "lanelet2", "shapely", "pyproj", "click", "torch"):
        try:
            out[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            continue
    return out


def build(opts: BuildOptions) -> BuildResult:
    """Run every stage and write ``manifest.json`` and ``run.json``, holding the output folder's lock
    (a second run into the same folder fails at once, naming this one; see rotr_data.lock).

    Inputs and the output may be URIs (``s3://``, ``gs://``, ``file://``): object-store inputs are fetched
    into staging folders, an object-store output is built in its staging folder and then published, manifest
    last (see :mod:`rotr_data.storage`)."""
    from dataclasses import replace

    from rotr_data import storage

    inputs: list[Path] = []
    labels = dict(opts.input_labels)
    for item in opts.inputs:
        if storage.is_remote(item):
            got = storage.fetch(str(item), progress=not opts.quiet)
            labels[str(got.path)] = str(item).split("?", 1)[0]
            inputs.append(got.path)
        else:
            inputs.append(storage.local_path(item))
    out_uri = str(opts.out_dir) if storage.is_remote(opts.out_dir) else None
    if out_uri is not None:
        out_dir = storage.staging_dir(out_uri, "out")
        out_dir.mkdir(parents=True, exist_ok=True)
    else:
        out_dir = storage.local_path(opts.out_dir)
    map_override: Path | None = None
    if opts.map_override is not None and storage.is_remote(opts.map_override):
        got = storage.fetch(str(opts.map_override), progress=not opts.quiet)
        labels[str(got.path)] = str(opts.map_override).split("?", 1)[0]
        map_override = got.path
    elif opts.map_override is not None:
        map_override = storage.local_path(opts.map_override)
    opts = replace(opts, inputs=inputs, out_dir=out_dir, map_override=map_override, input_labels=labels)
    with output_lock(opts.out_dir):
        if out_uri is not None and not (out_dir / "manifest.json").exists():
            # Another machine (or a wiped cache) built this URI before: start from what it published.
            storage.pull(out_uri, out_dir, progress=not opts.quiet)
        _remove_stale_temporaries(opts.out_dir)
        result = _build(opts)
        if out_uri is not None:
            pub = storage.publish(out_dir, out_uri, progress=not opts.quiet)
            result.published = {"uri": out_uri.split("?", 1)[0], "staging_dir": str(out_dir),
                                "uploaded": pub.uploaded, "unchanged": pub.unchanged, "deleted": pub.deleted,
                                "bytes": pub.bytes}
        return result


def _input_label(path: Path, base: Path, labels: dict[str, str]) -> str:
    """How the manifest names an input: the URI it was fetched from, else its path relative to DIR."""
    p = Path(path)
    for local, uri in labels.items():
        lp = Path(local)
        if p == lp:
            return uri
        if lp in p.parents:
            return uri.rstrip("/") + "/" + p.relative_to(lp).as_posix()
    return _rel(p, base)


def _remove_stale_temporaries(out_dir: Path) -> None:
    """Delete the temporary files (``.<name>.<random>.tmp``) of a run that was killed mid-write. Holding the
    folder's lock, no other run can be writing them."""
    if not out_dir.is_dir():
        return
    for p in out_dir.rglob(".*.tmp"):
        if p.is_file():
            p.unlink(missing_ok=True)


def _build(opts: BuildOptions) -> BuildResult:
    t_start = time.time()
    timings: dict[str, float] = {}
    executor = make_executor(opts.executor, opts.workers, opts.ray_address, opts.quiet)
    opts.out_dir.mkdir(parents=True, exist_ok=True)
    inputs = list(opts.inputs)
    generated = False
    if not inputs:
        if not opts.recipe.sample_world:
            raise InputError(f"no INPUT given and recipe {opts.recipe.name!r} generates no sample world")
        t0 = time.perf_counter()
        inputs = generate_raw(opts, executor)
        timings["sample_world"] = time.perf_counter() - t0
        generated = True
    t0 = time.perf_counter()
    detected = detect_inputs(inputs, source_type=opts.source_type)
    # The sample world's OSM is also attached to every MCAP; ingest it once, via the attachment.
    if generated:
        detected = [d for d in detected if d.source_type != "lanelet2"]
    ingest_out = ingest(opts, detected, executor, tags_from_logs=generated)
    timings["ingest"] = time.perf_counter() - t0
    reused: dict[str, Any] = {"ingest": ingest_out["reused"]}

    warnings: list[str] = []
    for m in ingest_out["maps"]:
        warnings += [f"map {m['map_id']}: {w}" for w in m["warnings"]]
    for lg in ingest_out["logs"]:
        if lg["reject_counts"]:
            warnings.append(f"log {lg['log_id']}: quarantined rows {lg['reject_counts']}")
        if lg["partial"]:
            warnings.append(f"log {lg['log_id']}: partial input: {lg['partial_error']}")

    base = opts.out_dir
    manifest = {
        "manifest_version": MANIFEST_VERSION,
        "rotr_version": __version__,
        "recipe": opts.recipe.to_json(),
        "options": {
            "source_type": opts.source_type,
            "map_override": (_input_label(opts.map_override, base, opts.input_labels) if opts.map_override
                             else None),
            "allow_partial": opts.allow_partial,
            "licence_override": opts.licence,
            "split_overrides": dict(sorted(opts.split_overrides.items())),
        },
        "schema_versions": schema_versions(),
        "inputs": [
            {"path": _input_label(d.path, base, opts.input_labels), "source_type": d.source_type,
             "sha256": cio.sha256_file(d.path) if d.path.is_file() else _dir_digest(d.path)}
            for d in detected
        ],
        "stages": {"ingest": {"maps": ingest_out["maps"], "logs": ingest_out["logs"]}},
        "provenance": [
            {"licence": a, "provenance": b}
            for a, b in sorted({(x.get("licence", ""), x.get("provenance", ""))
                                for x in ingest_out["maps"] + ingest_out["logs"]})
        ],
    }
    manifest_path = opts.out_dir / "manifest.json"
    cio.write_json(manifest_path, manifest)
    errors: list[str] = []
    has_logs = bool(ingest_out["logs"])
    for stage in ALL_STAGES[1:]:
        if stage not in opts.stages:
            continue
        if not has_logs:
            warnings.append(f"no logs were ingested (maps only): the {stage} stage was skipped")
            continue
        t0 = time.perf_counter()
        res = run_stage(opts.out_dir, stage, executor, split_overrides=opts.split_overrides, quiet=opts.quiet)
        timings[stage] = time.perf_counter() - t0
        if "reused" in res:
            reused[stage] = res["reused"]
        warnings += res.get("warnings", [])
        errors += res.get("errors", [])
    manifest = cio.read_json(manifest_path)
    run = {
        "started_unix_s": t_start,
        "wall_s": time.time() - t_start,
        "stage_wall_s": timings,
        "reused_tasks": reused,
        "workers": executor.workers,
        "executor": opts.executor,
        "host": {"platform": platform.platform(), "python": sys.version.split()[0], "machine": platform.machine()},
        "packages": _package_versions(),
        "argv": sys.argv,
        "warnings": warnings,
        "errors": errors,
    }
    cio.write_json(opts.out_dir / "run.json", run)
    return BuildResult(manifest_path, manifest, run, warnings, errors)


def schema_versions() -> dict[str, int]:
    from rotr_data.stages.events import EVENTS
    from rotr_data.stages.split import REGISTRY

    return {
        **{name: spec.version for name, spec in sorted(ALL_TABLES.items())},
        EVENTS.name: EVENTS.version,
        REGISTRY.name: REGISTRY.version,
        "log_meta": LOG_META_VERSION,
        "map_meta": MAP_META_VERSION,
    }


def _recipe_of(dataset_dir: Path) -> Recipe:
    from rotr_data.config import recipe_from_dict

    path = dataset_dir / "manifest.json"
    if not path.exists():
        raise InputError(f"{dataset_dir}: no manifest.json; run `rotr-data build` or `rotr-data ingest` first")
    rec = dict(cio.read_json(path)["recipe"])
    ingest = rec.pop("ingest", {})
    ingest.pop("topics", None)
    return recipe_from_dict({**rec, "ingest": {k: v for k, v in ingest.items() if v is not None}},
                            where=str(path))


def run_stage(dataset_dir: Path, stage: str, executor: Executor, *, split_overrides: dict[str, Any] | None = None,
              strict: bool = False, quiet: bool = True) -> dict[str, Any]:
    """Run one of the stages after ingest on an existing dataset folder and record it in the manifest."""
    from rotr_data.canonical.store import list_logs
    from rotr_data.stages.events import EventsConfig, EventsTask, run_events_task
    from rotr_data.stages.split import SplitConfig, run_split

    dataset_dir = Path(dataset_dir)
    recipe = _recipe_of(dataset_dir)
    if stage == "events":
        cfg = EventsConfig.from_dict(recipe.events)
        # The manifest's ingest stage, not the folder listing: a rebuild into an existing DIR may leave the
        # canonical folders of logs that are no longer inputs.
        ingested = cio.read_json(dataset_dir / "manifest.json").get("stages", {}).get("ingest", {}).get("logs")
        log_ids = ([lg["log_id"] for lg in ingested] if ingested is not None
                   else [p.name for p in list_logs(dataset_dir / "canonical")])
        if not log_ids:
            raise InputError(f"{dataset_dir}: no canonical logs to mine events from")
        tasks = [EventsTask(str(dataset_dir), lg, cfg) for lg in log_ids]
        # An events task reads its canonical log and map: their output digests (from the ingest entry) key it.
        manifest = cio.read_json(dataset_dir / "manifest.json")
        keys = [task_key("events", t, dataset_dir=dataset_dir, inputs=[log_inputs_digest(manifest, t.log_id)])
                for t in tasks]
        results, n_reused = journaled_map(
            executor, run_events_task, tasks, keys, dataset_dir=dataset_dir, stage="events", desc="mine events",
            valid=lambda r: isinstance(r, dict) and (not r.get("path") or files_unchanged(dataset_dir, [r])))
        errors = sorted({r["error"] for r in results if r["error"]})
        ok = [r for r in results if not r["error"]]
        total: dict[str, int] = {}
        for r in ok:
            for k, v in r["funnel"].items():
                total[k] = total.get(k, 0) + int(v)
        funnel = {"total": dict(sorted(total.items())), "per_log": {r["log_id"]: r["funnel"] for r in ok}}
        cio.write_json(dataset_dir / "events" / "funnel.json", funnel)
        funnel_sha = cio.sha256_file(dataset_dir / "events" / "funnel.json")
        entry = {"config": cfg.to_json(), "logs": ok, "errors": errors,
                 "funnel": {"path": "events/funnel.json", "sha256": funnel_sha}}
        update_manifest(dataset_dir, "events", entry)
        if not ok:
            raise InputError(f"{dataset_dir}: no log yielded events: {'; '.join(errors)}")
        no_map = sorted(r["log_id"] for r in ok if r["funnel"].get("no_map"))
        warns = [f"log {lg}: no map, so its {funnel['per_log'][lg]['no_map']} candidate(s) that reached the "
                 "intersection test were rejected as no_map (give one with --map)" for lg in no_map]
        if not any(r["rows"] for r in ok):
            raise InputError(f"{dataset_dir}: no events found (funnel {funnel['total']})"
                             + (f"; {len(no_map)} log(s) have no map: pass --map MAP.osm" if no_map else ""))
        return {"errors": errors, "warnings": warns, "reused": n_reused}
    if stage == "split":
        manifest = cio.read_json(dataset_dir / "manifest.json")
        ev = manifest.get("stages", {}).get("events")
        if not ev:
            raise InputError(f"{dataset_dir}: run the events stage before the split stage")
        cfg = SplitConfig.from_dict({**recipe.split, **(split_overrides or {})})
        res = run_split(str(dataset_dir), cfg, [r["path"] for r in ev["logs"]])
        update_manifest(dataset_dir, "split", {k: v for k, v in res.items() if k != "warnings"})
        from rotr_data.stages.check import check_dataset

        ecfg = EventsConfig.from_dict(recipe.events)
        rep = check_dataset(dataset_dir, strict_logs=strict, window_s=ecfg.history_s + ecfg.future_s)
        if rep.errors:
            raise InputError(f"{dataset_dir}: leakage check failed: {'; '.join(rep.errors)}")
        return {"warnings": res["warnings"] + rep.warnings, "errors": []}
    if stage in ("normalize", "rasterize"):
        from rotr_data.raster.spec import RasterConfig

        cfg_r = RasterConfig.from_dict(recipe.rasterize)
        if stage == "normalize":
            from rotr_data.stages.normalize import run_normalize

            run_normalize(dataset_dir, cfg_r, executor)
        else:
            from rotr_data.stages.rasterize import run_rasterize

            counts: dict[str, int] = {}
            run_rasterize(dataset_dir, cfg_r, executor, quiet=quiet, counts=counts)
            return {"warnings": [], "errors": [], "reused": counts.get("reused", 0)}
        return {"warnings": [], "errors": []}
    if stage == "stats":
        from rotr_data.stages.stats import write_report

        write_report(dataset_dir)
        from rotr_data.stages.card import write_card

        write_card(dataset_dir)  # DIR/README.md; not a manifest output (it reads the manifest)
        update_manifest(dataset_dir, "stats", {
            "outputs": [{"path": "stats/stats.json", "sha256": cio.sha256_file(dataset_dir / "stats" / "stats.json")}]
        })
        return {"warnings": [], "errors": []}
    raise InputError(f"unknown stage {stage!r}; stages: {list(ALL_STAGES)}")


def _dir_digest(folder: Path) -> str:
    """sha256 over (relative path, file sha256) of every file in a folder, sorted."""
    import hashlib

    h = hashlib.sha256()
    for p in sorted(q for q in folder.rglob("*") if q.is_file()):
        h.update(str(p.relative_to(folder)).encode() + b"\0" + cio.sha256_file(p).encode() + b"\n")
    return h.hexdigest()
