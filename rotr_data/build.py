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

import hashlib
import platform
import sys
import time
from dataclasses import dataclass, field, replace
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

from rotr_data import __version__, safepath, storage
from rotr_data.canonical import io as cio
from rotr_data.canonical.store import LOG_META_VERSION, MAP_META_VERSION
from rotr_data.canonical.tables import ALL_TABLES
from rotr_data.config import Recipe
from rotr_data.errors import InputError
from rotr_data.executor import Executor, LocalProcessExecutor, default_workers, make_executor
from rotr_data.journal import JOURNAL_DIR
from rotr_data.lock import output_lock
from rotr_data.manifest import (  # noqa: F401 (STALE re-exported)  # noqa: F401 (STALE re-exported)
    ALL_STAGES,
    MANIFEST_FILE,
    MANIFEST_VERSION,
    STALE,
    Manifest,
    has_manifest,
    manifest_path,
    new_manifest,
    read_manifest,
)
from rotr_data.mining.schema import EVENTS
from rotr_data.splitting.config import REGISTRY
from rotr_data.stages.base import IngestInputs, StageContext
from rotr_data.stages.ingest import RECIPE_FOR_SOURCE, SourceInput, detect_inputs  # noqa: F401 (re-exported)
from rotr_data.stages.registry import STAGES
from rotr_data.stages.runner import execute, run_registered, stage_running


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
    record: Manifest | None = None
    """The manifest, typed (``manifest`` is its JSON form)."""


def _rel(path: Path, base: Path) -> str:
    path = Path(path).resolve()
    try:
        return str(path.relative_to(base.resolve()))
    except ValueError:
        return str(path)


def generate_raw(opts: BuildOptions, executor: Executor) -> list[Path]:
    """Generate the recipe's sample world into ``DIR/raw`` (reused when already complete and identical)."""
    # The sample world imports SUMO, whose import checks that its parts are of one release: that check
    # (and SUMO's import time) belongs to the builds that generate a world, not to every command.
    from rotr_data.sampleworld.generate import SampleWorldConfig, generate_sample_world  # local: SUMO (heavy)

    cfg = SampleWorldConfig.from_dict(opts.recipe.sample_world or {})
    raw = opts.out_dir / "raw"
    # The generator and SUMO write and delete under raw/ with plain file calls: no link may be in there.
    safepath.check_tree(opts.out_dir, ("raw",))
    # Generated on this machine (its own pool): a Ray cluster's CPU count says nothing about local cores.
    with stage_running("sample_world"):
        generate_sample_world(raw, cfg, workers=min(executor.workers, default_workers()), progress=not opts.quiet)
    return [raw]


def ingest(opts: BuildOptions, inputs: list[SourceInput], executor: Executor, *,
           tags_from_logs: bool = False) -> dict[str, Any]:
    """Raw -> canonical through the registered ingest stage (plan: map tasks, then log tasks; reduce: the
    ingest entry). ``tags_from_logs`` (the generated sample world, whose networks differ in licence): each
    MCAP log and its attached map take the licence/provenance of the log's ``rotr.log`` metadata."""
    ctx = StageContext(opts.out_dir, executor, opts.recipe, quiet=opts.quiet,
                       ingest=IngestInputs(opts, inputs, tags_from_logs))
    out = execute(ctx, "ingest")
    maps_reused, logs_reused = out.batch_reused
    return {**out.entry, "reused": {"map_tasks": maps_reused, "log_tasks": logs_reused}}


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
    if out_uri is None:
        _refuse_out_inside_inputs(out_dir, inputs)
    opts = replace(opts, inputs=inputs, out_dir=out_dir, map_override=map_override, input_labels=labels)
    with output_lock(opts.out_dir):
        # Fail before the (long) build on a link in place of one of the dataset folder's outputs; each stage
        # then checks the whole tree it writes (rotr_data.stages.runner.guard_stage).
        safepath.check_paths(opts.out_dir, (JOURNAL_DIR, "raw", MANIFEST_FILE, "run.json",
                                            *(w for spec in STAGES.values() for w in spec.writes)))
        if out_uri is not None and not manifest_path(out_dir).exists():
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


def _refuse_out_inside_inputs(out_dir: Path, inputs: list[Path]) -> None:
    """An output folder inside an input folder would be searched as input by the next build (its own
    ``canonical/map_sources/*.osm`` and ``raw/`` files), so that a rerun silently changes the dataset."""
    out_real = out_dir.resolve()
    for inp in inputs:
        if not inp.is_dir():
            continue
        inp_real = inp.resolve()
        if out_real == inp_real or inp_real in out_real.parents:
            where = "is the input" if out_real == inp_real else "is inside the input"
            raise InputError(f"--out {out_dir} {where} {inp}; write the dataset elsewhere")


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
    # One local pool for every stage: the workers import the stages' dependencies once.
    executor = make_executor(opts.executor, opts.workers, opts.ray_address, opts.quiet, persistent=True)
    try:
        return _build_with(opts, executor, t_start)
    finally:
        if isinstance(executor, LocalProcessExecutor):
            executor.close()


def _build_with(opts: BuildOptions, executor: Executor, t_start: float) -> BuildResult:
    timings: dict[str, float] = {}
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

    warnings = _ingest_warnings(ingest_out)
    doc = _manifest_doc(opts, detected, ingest_out)
    mpath = new_manifest(opts.out_dir, doc, {"maps": ingest_out["maps"], "logs": ingest_out["logs"]})
    errors: list[str] = []
    has_logs = bool(ingest_out["logs"])
    for stage in ALL_STAGES[1:]:
        if stage not in opts.stages:
            continue
        if not has_logs:
            warnings.append(f"no logs were ingested (maps only): the {stage} stage was skipped")
            continue
        t0 = time.perf_counter()
        res = run_stage(opts.out_dir, stage, executor, split_overrides=opts.split_overrides, quiet=opts.quiet,
                        reuse=True)
        timings[stage] = time.perf_counter() - t0
        if "reused" in res:
            reused[stage] = res["reused"]
        warnings += res.get("warnings", [])
        errors += res.get("errors", [])
    manifest = read_manifest(opts.out_dir)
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
    return BuildResult(mpath, manifest.to_json(), run, warnings, errors, record=manifest)


def _ingest_warnings(ingest_out: dict[str, Any]) -> list[str]:
    """The ingest stage's warnings: per map, and per log its quarantined rows and partial input."""
    warnings: list[str] = []
    for m in ingest_out["maps"]:
        warnings += [f"map {m['map_id']}: {w}" for w in m["warnings"]]
    for lg in ingest_out["logs"]:
        if lg["reject_counts"]:
            warnings.append(f"log {lg['log_id']}: quarantined rows {lg['reject_counts']}")
        if lg["partial"]:
            warnings.append(f"log {lg['log_id']}: partial input: {lg['partial_error']}")
    return warnings


def _manifest_doc(opts: BuildOptions, detected: list[Any], ingest_out: dict[str, Any]) -> dict[str, Any]:
    """The manifest's build record before the stage entries: versions, recipe, options, inputs, provenance."""
    base = opts.out_dir
    doc = {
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
        "provenance": [
            {"licence": a, "provenance": b}
            for a, b in sorted({(x.get("licence", ""), x.get("provenance", ""))
                                for x in ingest_out["maps"] + ingest_out["logs"]})
        ],
    }
    return doc


def schema_versions() -> dict[str, int]:

    return {
        **{name: spec.version for name, spec in sorted(ALL_TABLES.items())},
        EVENTS.name: EVENTS.version,
        REGISTRY.name: REGISTRY.version,
        "log_meta": LOG_META_VERSION,
        "map_meta": MAP_META_VERSION,
    }


def _recipe_of(dataset_dir: Path) -> Recipe:
    if not has_manifest(dataset_dir):
        raise InputError(f"{dataset_dir}: no manifest.json; run `rotr-data build` or `rotr-data ingest` first")
    recipe: Recipe = read_manifest(dataset_dir).recipe.recipe(where=str(manifest_path(dataset_dir)))
    return recipe


def run_stage(dataset_dir: Path, stage: str, executor: Executor, *, split_overrides: dict[str, Any] | None = None,
              strict: bool = False, quiet: bool = True, reuse: bool = False) -> dict[str, Any]:
    """Run one of the stages after ingest on an existing dataset folder and record it in the manifest,
    through the stage runner (:mod:`rotr_data.stages.runner`). ``reuse``: skip the stage when its fingerprint
    and written files are unchanged since it last ran (``build`` does; a stage command runs it again)."""
    if stage not in ALL_STAGES or stage == "ingest":
        raise InputError(f"unknown stage {stage!r}; stages: {list(ALL_STAGES)}")
    dataset_dir = Path(dataset_dir)
    ctx = StageContext(dataset_dir, executor, _recipe_of(dataset_dir), quiet=quiet,
                       split_overrides=dict(split_overrides or {}), strict=strict)
    out = run_registered(ctx, stage, reuse=reuse)
    res: dict[str, Any] = {"warnings": out.warnings, "errors": out.errors}
    if stage in ("events", "rasterize", "normalize") or out.reused == "stage":
        res["reused"] = out.reused
    return res


def _dir_digest(folder: Path) -> str:
    """sha256 over (relative path, file sha256) of every file in a folder, sorted."""

    h = hashlib.sha256()
    for p in sorted(q for q in folder.rglob("*") if q.is_file()):
        h.update(str(p.relative_to(folder)).encode() + b"\0" + cio.sha256_file(p).encode() + b"\n")
    return h.hexdigest()
