"""Hugging Face ``datasets`` views of the shards, and Hub-ready exports of a dataset.

* :func:`to_hf` gives one split of a built dataset as a ``datasets.Dataset`` over the shards themselves: each
  shard is memory-mapped (checked against its sha256 first) and the Arrow table wraps those buffers, so nothing
  is copied or re-encoded; a ``with_transform`` decoder turns a row's tensor bytes into numpy arrays.
  (``datasets.Dataset.from_file`` cannot open the shards: it reads the Arrow IPC *stream* format and the shards
  are IPC *files*.)
* :func:`export_hf` (``rotr-data export-hf DIR OUT``) writes a folder the Hub serves as it is: one Parquet
  file per shard under ``data/`` (the same columns and bytes), ``rotr_shard.json`` (the column description
  the decoder reads) and the dataset card ``README.md`` with the YAML header the Hub reads (licence, task,
  size category, a config with one entry per split). It needs pyarrow only.
* :func:`decoder` gives the decoder of an exported folder or Hub repository, for rows that
  ``datasets.load_dataset`` read from it (:data:`CARD_USAGE`).

The decoder is generic over the tensor columns the shard metadata (``rotr.shard``) describes: each has a
dtype, a shape (-1: variable) and an encoding (``raw`` or ``zstd``). A decoded row equals
:meth:`rotr_data.loaders.ShardSet.sample` of that row: integer tensors widened to int64 as it gives them and,
with ``normalize``, the state columns divided by the manifest's scales (:data:`NORMALIZED_COLUMNS`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import zstandard

from rotr_data import __version__, safepath
from rotr_data.canonical.io import atomic_write_bytes, publish_file, read_json
from rotr_data.errors import InputError
from rotr_data.manifest import Manifest, read_manifest
from rotr_data.reporting.card import CITATION, _licences, _table
from rotr_data.shards import SHARD_VERSION, STRING_COLUMNS, Shard, read_dataset_info

COLUMNS_FILE = "rotr_shard.json"
"""The exported folder's description of the tensor columns (what :func:`decoder` reads)."""

DATA_DIR = "data"
CARD_NAME = "README.md"

NORMALIZED_COLUMNS: dict[str, tuple[int, int]] = {"target_state": (0, 7), "others_state": (7, 14)}
"""Tensor columns whose last axis is divided by ``scales[a:b]`` of the manifest when normalizing (as
:class:`~rotr_data.loaders.ShardSet` does)."""

CARD_USAGE = ('ds = load_dataset("{src}", split="train").with_transform(rotr_data.hf.decoder("{src}"))'
              "  # rows: numpy arrays")
"""The decode helper's one-line usage, as the exported card shows it (``{src}``: the folder or Hub repo id)."""

TASK_CATEGORIES = ("time-series-forecasting", "robotics")
TAGS = ("autonomous-driving", "motion-forecasting", "behavior-prediction", "rasterized", "rotr")

# Hub licence ids of the SPDX-like heads of rotr's licence tags ("CC BY-NC-SA 4.0 (…)" -> cc-by-nc-sa-4.0).
_HUB_LICENCES = {
    "cc0-1.0", "cc-by-4.0", "cc-by-sa-4.0", "cc-by-nc-4.0", "cc-by-nc-sa-4.0", "cc-by-nc-nd-4.0", "cc-by-nd-4.0",
    "cc-by-3.0", "cc-by-sa-3.0", "cc-by-nc-3.0", "cc-by-nc-sa-3.0", "cc-by-nc-nd-3.0", "apache-2.0", "mit",
    "bsd-3-clause", "bsd-2-clause", "pddl", "odc-by", "odbl", "cdla-permissive-2.0", "unknown",
}
_HUB_ALIASES = {"odbl-1.0": "odbl", "odc-by-1.0": "odc-by", "pddl-1.0": "pddl"}
_SIZE_BOUNDS = ((1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K"), (1_000_000, "100K<n<1M"),
                (10_000_000, "1M<n<10M"), (100_000_000, "10M<n<100M"), (1_000_000_000, "100M<n<1B"))
_SPLIT_ORDER = ("train", "val", "test")


# ----------------------------------------------------------------------------------------------- decoding
class Decoder:
    """Batch transform for ``Dataset.with_transform``: tensor columns' bytes -> numpy arrays, one per row.

    ``columns``: the ``columns`` entry of the shard metadata (name -> dtype, shape, encoding); ``scales``: the
    manifest's 14 normalization divisors, or None for physical values. Columns it does not describe (strings,
    ``t0_ns``) pass through. Picklable, so ``datasets`` can fingerprint it and send it to workers.
    """

    def __init__(self, columns: dict[str, dict[str, Any]], scales: Sequence[float] | None = None) -> None:
        self.columns = {n: {"dtype": str(c["dtype"]), "shape": [int(x) for x in c["shape"]],
                            "encoding": str(c.get("encoding", "raw"))} for n, c in columns.items()}
        self.scales = None if scales is None else [float(x) for x in scales]
        self._dctx: zstandard.ZstdDecompressor | None = None

    def __getstate__(self) -> dict[str, Any]:
        return {"columns": self.columns, "scales": self.scales, "_dctx": None}

    def decode(self, name: str, raw: bytes) -> np.ndarray:
        """One value of tensor column ``name`` (its stored bytes) as ShardSet gives it."""
        col = self.columns[name]
        dtype, shape = np.dtype(col["dtype"]), col["shape"]
        if col["encoding"] == "zstd":
            if self._dctx is None:
                self._dctx = zstandard.ZstdDecompressor()
            nbytes = math.prod(shape) * dtype.itemsize
            try:
                raw = self._dctx.decompress(raw, max_output_size=nbytes)
            except zstandard.ZstdError as exc:
                raise InputError(f"column {name}: corrupt zstd payload: {exc}") from None
        elif col["encoding"] != "raw":
            raise InputError(f"column {name}: unknown encoding {col['encoding']!r} (rotr reads raw, zstd)")
        if len(raw) % dtype.itemsize:
            raise InputError(f"column {name}: {len(raw)} bytes is not a whole number of {dtype} values")
        try:
            arr = np.frombuffer(raw, dtype).reshape(shape)
        except ValueError as exc:
            raise InputError(f"column {name}: {len(raw)} bytes do not fit shape {shape} of {dtype}: {exc}") from None
        # The loaders' convention: signed indices as int64 (what torch indexing takes), writable arrays.
        arr = arr.astype(np.int64) if arr.dtype.kind == "i" and arr.dtype.itemsize < 8 else arr.copy()
        span = NORMALIZED_COLUMNS.get(name)
        if self.scales is not None and span is not None:
            inv = (1.0 / np.asarray(self.scales[span[0]:span[1]], np.float32)).astype(np.float32)
            arr = arr * inv
        return arr

    def __call__(self, batch: dict[str, list[Any]]) -> dict[str, list[Any]]:
        out: dict[str, list[Any]] = {}
        for name, values in batch.items():
            if name in self.columns:
                out[name] = [self.decode(name, v) for v in values]
            elif name == "t0_ns":
                out[name] = [np.int64(v) for v in values]
            else:
                out[name] = list(values)
        return out


def _import_datasets() -> Any:
    try:
        import datasets  # local: datasets is optional
    except ImportError:
        raise InputError("the Hugging Face datasets package is not installed; pip install 'rotr[hf]'") from None
    return datasets


def to_hf(dataset_dir: Path | str, split: str = "train", *, normalize: bool = False, streaming: bool = False,
          verify: bool = True) -> Any:
    """Split ``split`` of the dataset at ``dataset_dir`` as a ``datasets.Dataset`` (an ``IterableDataset`` with
    ``streaming``) whose rows decode to numpy arrays, equal to ``ShardSet(dataset_dir, split,
    normalize=normalize).sample(i)``: ``layers`` (1+T, H, W) uint8, ``target_state`` (T, 7) float32,
    ``future_xy`` (F, 2) float32 m, ``others_index`` (N,) int64 … (:mod:`rotr_data.loaders`).

    The table wraps the memory-mapped shards (each checked against the manifest's sha256 when ``verify``), so
    nothing is copied; the decoding is a ``with_transform`` and runs on the rows read. (Sending the dataset to
    other processes, as ``map(num_proc=…)`` does, pickles the table's bytes: a copy per worker.)
    """
    datasets = _import_datasets()
    from datasets.table import InMemoryTable  # local: datasets is optional

    info = read_dataset_info(dataset_dir)
    if split not in info.shards:
        raise InputError(f"{dataset_dir}: split {split!r} has no shards; splits: {sorted(info.shards)}")
    refs = info.shards[split]
    tables, meta = [], None
    for ref in refs:
        sh = Shard(ref, info.columns, verify=verify)
        meta = sh.meta
        tables.append(pa.Table.from_batches([sh.batch(b) for b in range(len(sh.batches))],
                                            schema=sh._reader.schema))
    if not tables:
        raise InputError(f"{dataset_dir}: split {split!r} has no shards")
    table = pa.concat_tables(tables)  # chunks of the memory maps: no copy
    # The fingerprint names the shards' contents; hashing the table itself would read every byte of it.
    fp = hashlib.sha256(json.dumps([split, [r.sha256 for r in refs]]).encode()).hexdigest()[:16]
    ds = datasets.Dataset(InMemoryTable(table), split=datasets.NamedSplit(split), fingerprint=fp)
    dec = Decoder(meta["columns"], info.scales.tolist() if normalize else None)  # type: ignore[index]
    if streaming:
        return ds.to_iterable_dataset(num_shards=min(len(refs), len(ds)) or 1).map(dec, batched=True)
    return ds.with_transform(dec)


def decoder(source: Path | str, *, normalize: bool = False) -> Decoder:
    """The :class:`Decoder` of an exported folder (a path) or of a Hub dataset repository (``owner/name``),
    read from its ``rotr_shard.json``, for ``load_dataset(source).with_transform(decoder(source))``."""
    p = Path(source)
    if p.is_dir():
        path = p / COLUMNS_FILE
        if not path.is_file():
            raise InputError(f"{path}: missing; {p} is not a folder written by `rotr-data export-hf`")
    else:
        try:
            from huggingface_hub import hf_hub_download  # local: huggingface_hub is optional
        except ImportError:
            raise InputError(f"{source}: not a folder, and huggingface_hub (to read a Hub repository) is not "
                             "installed; pip install 'rotr[hf]'") from None
        path = Path(hf_hub_download(str(source), COLUMNS_FILE, repo_type="dataset"))
    doc = read_json(path)
    try:
        return Decoder(doc["columns"], doc["scales"] if normalize else None)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: not a rotr column description ({type(exc).__name__}: {exc})") from None


# ------------------------------------------------------------------------------------------------ export
def hub_licence(licence: str) -> str:
    """The Hub licence id of a rotr licence tag ("CC BY-NC-SA 4.0 (…)" -> ``cc-by-nc-sa-4.0``), ``other`` when
    the Hub has none for it, ``unknown`` when it is unknown or unstated."""
    head = licence.split("(")[0].split(";")[0].strip().lower()
    if not head or "unknown" in head:
        return "unknown"
    slug = re.sub(r"[\s_]+", "-", head)
    slug = _HUB_ALIASES.get(slug, slug)
    return slug if slug in _HUB_LICENCES else "other"


def size_category(rows: int) -> str:
    for bound, name in _SIZE_BOUNDS:
        if rows < bound:
            return name
    return "n>1B"


def _file_name(split: str, k: int, n: int) -> str:
    return f"{split}-{k:05d}-of-{n:05d}.parquet"


def _write_parquet(shard: Shard, path: Path) -> None:
    """The shard's record batches as one Parquet file (a row group per record batch), atomically."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        schema = shard._reader.schema
        # The zstd-framed columns would gain nothing from a second compression.
        comp = {f.name: ("none" if shard.columns.get(f.name, {}).get("encoding") == "zstd" else "zstd")
                for f in schema}
        with pq.ParquetWriter(tmp, schema, compression=comp) as w:
            for b in range(len(shard.batches)):
                w.write_batch(shard.batch(b))
        publish_file(tmp, path)
    finally:
        if os.path.lexists(tmp):
            os.unlink(tmp)


def _check_out(dataset_dir: Path, out_dir: Path) -> None:
    d, o = Path(os.path.abspath(dataset_dir)), Path(os.path.abspath(out_dir))
    if o == d or d in o.parents:
        raise InputError(f"{out_dir}: inside the dataset folder {dataset_dir}; choose a folder outside it")
    if o in d.parents:
        raise InputError(f"{out_dir}: holds the dataset folder {dataset_dir}; choose a folder outside it")
    if os.path.lexists(o) and not o.is_dir():
        raise InputError(f"{out_dir}: exists and is not a folder")
    if o.is_dir() and any(o.iterdir()) and not os.path.lexists(o / COLUMNS_FILE):
        raise InputError(f"{out_dir}: not empty and not written by `rotr-data export-hf` (no {COLUMNS_FILE}); "
                         "choose an empty or new folder")


def export_hf(dataset_dir: Path | str, out_dir: Path | str, *, splits: Sequence[str] | None = None,
              verify: bool = True) -> dict[str, Any]:
    """Write the Hub-ready folder ``out_dir`` from the dataset at ``dataset_dir`` (module docstring). Each file
    is written atomically, never through a link inside ``out_dir``; Parquet files of an earlier export that
    this one does not write are removed, so the ``data/<split>-*`` globs read exactly this export.
    Returns the counts per split and the files written (relative to ``out_dir``)."""
    dataset_dir, out = Path(dataset_dir), Path(out_dir)
    info = read_dataset_info(dataset_dir)
    chosen = list(splits) if splits else [s for s in _SPLIT_ORDER if s in info.shards] + sorted(
        s for s in info.shards if s not in _SPLIT_ORDER)
    unknown = [s for s in chosen if s not in info.shards]
    if unknown:
        raise InputError(f"{dataset_dir}: no shards of split(s) {', '.join(unknown)}; splits: {sorted(info.shards)}")
    _check_out(dataset_dir, out)
    safepath.ensure_dir(out / DATA_DIR, out)
    safepath.check_tree(out)  # no link anywhere inside: an earlier folder's files are rewritten or removed
    written: list[str] = []
    rows: dict[str, int] = {}
    meta: dict[str, Any] | None = None
    for s in chosen:
        refs = [r for r in info.shards[s] if r.rows > 0]
        rows[s] = sum(r.rows for r in refs)
        for k, ref in enumerate(refs):
            sh = Shard(ref, info.columns, verify=verify)
            meta = meta or sh.meta
            rel = f"{DATA_DIR}/{_file_name(s, k, len(refs))}"
            _write_parquet(sh, safepath.check_inside(out / rel, out))
            written.append(rel)
    if meta is None:
        raise InputError(f"{dataset_dir}: the chosen splits hold no rows; nothing to export")
    keep = set(written)
    for p in sorted((out / DATA_DIR).iterdir()):
        if p.name.endswith(".parquet") and f"{DATA_DIR}/{p.name}" not in keep:
            safepath.remove_file(p, out)
    manifest = read_manifest(dataset_dir)
    doc = {"rotr_version": __version__, "shard_schema_version": meta.get("version", SHARD_VERSION),
           "string_columns": list(STRING_COLUMNS), "columns": meta["columns"], "scales": info.scales.tolist(),
           "normalized_columns": {k: list(v) for k, v in NORMALIZED_COLUMNS.items()},
           "shard_meta": meta, "splits": rows}
    atomic_write_bytes(safepath.check_inside(out / COLUMNS_FILE, out),
                       (json.dumps(doc, indent=1, sort_keys=True) + "\n").encode())
    card = render_hf_card(manifest, doc, {s: [w for w in written if w.split("/")[1].startswith(f"{s}-")]
                                          for s in rows})
    atomic_write_bytes(safepath.check_inside(out / CARD_NAME, out), card.encode())
    return {"out": out, "rows": rows, "files": [*written, COLUMNS_FILE, CARD_NAME]}


def _yaml_str(s: str) -> str:
    return json.dumps(s, ensure_ascii=False)  # a JSON string is a valid YAML scalar, quoted


def card_header(manifest: Manifest, rows: dict[str, int]) -> dict[str, Any]:
    """The card's YAML header as a dict (keys the Hub reads)."""

    lic = _licences(manifest)
    ids: list[str] = []
    for r in lic:  # most restrictive first
        i = hub_licence(r["licence"])
        if i not in ids:
            ids.append(i)
    ids = ids or ["unknown"]
    head: dict[str, Any] = {"license": ids[0] if len(ids) == 1 else ids}
    if "other" in ids:
        others = [r["licence"] for r in lic if hub_licence(r["licence"]) == "other"]
        head["license_name"] = re.sub(r"[^a-z0-9]+", "-", others[0].split("(")[0].lower()).strip("-") or "other"
        head["license_link"] = "README.md#sources-and-licences"
    head["pretty_name"] = f"rotr {manifest.recipe.name or 'dataset'}"
    head["task_categories"] = list(TASK_CATEGORIES)
    head["tags"] = list(TAGS)
    head["size_categories"] = [size_category(sum(rows.values()))]
    head["configs"] = [{"config_name": "default", "default": True,
                        "data_files": [{"split": s, "path": f"{DATA_DIR}/{s}-*.parquet"} for s in rows]}]
    return head


def _yaml(head: dict[str, Any]) -> list[str]:
    """A small YAML writer for the header's shapes (scalars, lists of scalars, the configs list)."""
    lines = []
    for k, v in head.items():
        if isinstance(v, list) and v and isinstance(v[0], dict):
            lines.append(f"{k}:")
            for cfg in v:
                first = True
                for ck, cv in cfg.items():
                    lead = "- " if first else "  "
                    first = False
                    if isinstance(cv, list):
                        lines.append(f"{lead}{ck}:")
                        for item in cv:
                            lines.append(f"  - split: {_yaml_str(item['split'])}")
                            lines.append(f"    path: {_yaml_str(item['path'])}")
                    else:
                        lines.append(f"{lead}{ck}: {json.dumps(cv)}")
        elif isinstance(v, list):
            lines.append(f"{k}:")
            lines += [f"- {_yaml_str(x)}" for x in v]
        else:
            lines.append(f"{k}: {_yaml_str(v)}")
    return lines


def render_hf_card(manifest: Manifest, doc: dict[str, Any], files: dict[str, list[str]]) -> str:
    """The exported ``README.md``: the YAML header, what the rows hold, the one-line usage, licences, citation."""

    rows = doc["splits"]
    recipe = manifest.recipe.name or "rotr"
    ras = manifest.stages.entry_json("rasterize") or {}
    t = ras.get("tensor", {})
    lines = ["---", *_yaml(card_header(manifest, rows)), "---", "",
             f"# `{recipe}`: a Rules-of-the-Road behaviour-prediction dataset", "",
             f"Exported by rotr {doc['rotr_version']} (`rotr-data export-hf`) from a dataset built with the recipe "
             f"`{recipe}`. Each row is one **event**: {t.get('history_frames', '?')} history frames of a target "
             "vehicle near an intersection rasterized around it (the input) and its future positions at t0 + "
             f"{', '.join(f'{x:g}' for x in t.get('future_offsets_s', []))} s (the label), as in \"Rules of the Road: "
             "Predicting Driving Behavior with a Convolutional Model of Semantic Interactions\" (Hong, Sapp, Philbin, "
             "CVPR 2019). Train, validation and test events come from disjoint intersections.", "",
             "## Usage", "", "```python", "import rotr_data.hf  # pip install 'rotr[hf]'",
             "from datasets import load_dataset", CARD_USAGE.format(src="THIS_REPO_OR_FOLDER"), "```", "",
             "Without the decoder every tensor column is opaque bytes: its dtype, shape (-1: variable) and encoding "
             f"(`raw` little-endian, or one `zstd` frame per row) are in `{COLUMNS_FILE}` and below. Values are "
             "physical (m, m/s, rad); `decoder(..., normalize=True)` divides the state columns by the training "
             f"split's scales (`scales` in `{COLUMNS_FILE}`).", "",
             "## Splits", ""]
    lines += _table(["split", "events", "files"], [[s, f"{n:,}", str(len(files.get(s, [])))] for s, n in rows.items()])
    lines += ["", "## Columns", "", f"Strings: {', '.join(f'`{c}`' for c in doc['string_columns'])}; `t0_ns` int64 "
              f"(prediction time, ns). Tensors (shard schema v{doc['shard_schema_version']}):", ""]
    lines += _table(["column", "dtype", "shape", "encoding", "meaning"],
                    [[n, str(c["dtype"]), str(c["shape"]), str(c.get("encoding", "raw")), str(c.get("doc", ""))]
                     for n, c in sorted(doc["columns"].items())])
    lines += ["", "## Sources and licences", ""]
    lic = _licences(manifest)
    if lic:
        lines += [f"**The most restrictive terms bind the whole dataset: {lic[0]['licence']}.**", ""]
        lines += _table(["licence", "provenance", "maps", "logs"],
                        [[r["licence"], r["provenance"], str(len(r["maps"])), str(len(r["logs"]))] for r in lic])
    else:
        lines.append("No sources were recorded.")
    lines += ["", "Every row carries its source's licence tag (`licence` column).", "",
              "## Citation", "", "```bibtex", CITATION, "```", ""]
    return "\n".join(lines)


__all__ = ["CARD_USAGE", "COLUMNS_FILE", "Decoder", "decoder", "export_hf", "hub_licence", "size_category",
           "to_hf"]
