"""The shard format: column descriptions, the Arrow schema and its versioned doc (``rotr_data.shards``)."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from rotr_data.canonical.spec import FieldSpec, TableSpec

SHARD_VERSION = 2
READ_VERSIONS = (1, 2)
"""Shard schema versions this rotr reads. v2 added the route prior columns (:func:`route_columns`); a v1 shard
(without them) is read as it is, and ``rotr_model`` computes the route prior from the canonical maps for it."""
META_KEY = b"rotr.shard"

ROUTE_POINTS = 41
"""Points of the stored route prior (``route_xy``), every ``ROUTE_STEP_M`` of arc length from the target."""
ROUTE_STEP_M = 2.0
ROUTE_FEATURES = 8
"""Route features per event (``route_feat``; their meaning: ``rotr_model.context``)."""

README_SNIPPET = '''\
import json, numpy as np, pyarrow as pa
table = pa.ipc.open_file(pa.memory_map(SHARD_PATH)).read_all()
meta = json.loads(table.schema.metadata[b"rotr.shard"])
def get(name, row):
    col, raw = meta["columns"][name], table[name][row].as_py()
    if col["encoding"] == "zstd":
        raw = pa.decompress(raw, int(np.prod(col["shape"])), codec="zstd", asbytes=True)
    return np.frombuffer(raw, col["dtype"]).reshape(col["shape"])
layers, future_xy = get("layers", 0), get("future_xy", 0)  # (1+T, H, W) uint8, (F, 2) float32 m
'''
"""Load row 0 of a shard with pyarrow + numpy only (``SHARD_PATH`` is the shard's path)."""

STRING_COLUMNS = ("event_id", "split", "intersection_id", "map_id", "log_id", "track_id", "object_class",
                  "maneuver", "licence")


def tensor_columns(t: int, f: int, h: int, w: int) -> dict[str, dict[str, Any]]:
    """dtype / shape / encoding of every tensor column for T history frames, F future steps, H x W pixels."""
    return {
        "layers": {"dtype": "uint8", "shape": [1 + t, h, w], "encoding": "zstd",
                   "doc": "layer 0: road palette index; 1..T: dynamic bit fields (light | other << 2 | target << 5)"},
        "target_state": {"dtype": "<f4", "shape": [t, 7], "encoding": "raw", "doc": "target state E_i per frame"},
        "target_pix": {"dtype": "<i4", "shape": [t], "encoding": "raw", "doc": "flat r*W+c of the target, -1 none"},
        "others_index": {"dtype": "<i4", "shape": [-1], "encoding": "raw", "doc": "flat t*H*W+r*W+c, sorted"},
        "others_state": {"dtype": "<f4", "shape": [-1, 7], "encoding": "raw", "doc": "summed E_-i per pixel"},
        "future_xy": {"dtype": "<f4", "shape": [f, 2], "encoding": "raw", "doc": "m, raster frame"},
        "future_valid": {"dtype": "|b1", "shape": [f], "encoding": "raw", "doc": "future step known"},
        "future_cell": {"dtype": "<i4", "shape": [f], "encoding": "raw", "doc": "flat grid cell, -1 outside"},
        "history_xy": {"dtype": "<f4", "shape": [t, 2], "encoding": "raw", "doc": "m, raster frame"},
        "history_valid": {"dtype": "|b1", "shape": [t], "encoding": "raw", "doc": "history frame known"},
        "t0_vel": {"dtype": "<f4", "shape": [2], "encoding": "raw", "doc": "m/s, raster frame"},
        "t0_acc": {"dtype": "<f4", "shape": [2], "encoding": "raw", "doc": "m/s^2, raster frame"},
        "map_from_raster": {"dtype": "<f8", "shape": [3, 3], "encoding": "raw", "doc": "homogeneous, m"},
        **route_columns(),
    }


def route_columns() -> dict[str, dict[str, Any]]:
    """The route prior columns (schema v2; ``rotr_data.raster.route``): the Rules baseline's lane path of the
    target as a model given the road sees it, computed at rasterize time from the canonical map and the event's
    ``tl_state``. A model without the road uses the ray along the heading instead (built from the kinematics at
    load time), and one without the dynamic group drops the light terms (``rotr_model.context``)."""
    return {
        "route_xy": {"dtype": "<f4", "shape": [ROUTE_POINTS, 2], "encoding": "raw",
                     "doc": f"m, raster frame: the Rules lane path every {ROUTE_STEP_M:g} m of arc length from the "
                            "target (row 0: the origin); the ray along the heading where no lane matches"},
        "route_feat": {"dtype": "<f4", "shape": [ROUTE_FEATURES], "encoding": "raw",
                       "doc": "matched, stop-line distance / 50 m (1: none), red light, stop sign, green/yellow "
                              "light, sin of the lane's heading change at 15 m and 30 m, 1 - cos at 30 m"},
        "route_halt_m": {"dtype": "<f8", "shape": [2], "encoding": "raw",
                         "doc": "m along route_xy to the stop line where the Rules follower halts: a red light, "
                                "a stop sign (inf: none)"},
    }


ROUTE_KEYS = tuple(route_columns())
"""Names of the route prior columns (present in v2 shards only)."""


def _nbytes(col: dict[str, Any]) -> int:
    return int(np.prod(col["shape"])) * np.dtype(col["dtype"]).itemsize


def shard_schema(columns: dict[str, dict[str, Any]]) -> pa.Schema:
    fields = [pa.field(n, pa.string(), nullable=False) for n in STRING_COLUMNS]
    fields.append(pa.field("t0_ns", pa.int64(), nullable=False))
    for name in sorted(columns):  # sorted: the JSON metadata is written with sorted keys
        col = columns[name]
        var = -1 in col["shape"] or col["encoding"] != "raw"
        fields.append(pa.field(name, pa.binary() if var else pa.binary(_nbytes(col)), nullable=False))
    return pa.schema(fields)


_DOCS = {
    "event_id": "Event id (events.parquet)", "split": "train, val or test", "intersection_id": "map_id/id",
    "map_id": "Map id", "log_id": "Log id", "track_id": "Target track id", "object_class": "Target class at t0",
    "maneuver": "Maneuver label", "licence": "Licence tag of the source log",
}
SHARD_SPEC = TableSpec(
    name="shard",
    version=SHARD_VERSION,
    description=("Rasterized events: Arrow IPC file, one row per event; tensor columns are raw little-endian "
                 "bytes (layers: one zstd frame per row); dtype/shape/encoding per column in metadata rotr.shard. "
                 "v2 added the route prior columns route_xy, route_feat and route_halt_m (v1 shards are still read: "
                 "rotr-model then computes the route prior from the canonical maps; re-run `rotr-data rasterize` "
                 "to add them)"),
    sort_by=("log_id", "t0_ns", "track_id"),
    fields=tuple(
        [FieldSpec(n, pa.string(), "", _DOCS[n]) for n in STRING_COLUMNS]
        + [FieldSpec("t0_ns", pa.int64(), "ns", "Prediction time")]
        + [FieldSpec(f.name, f.type, "", _c[f.name]["doc"] + f" ({_c[f.name]['dtype']} {_c[f.name]['shape']}, "
                     f"{_c[f.name]['encoding']})")
           for _c in [tensor_columns(6, 5, 128, 128)] for f in list(shard_schema(_c))[len(STRING_COLUMNS) + 1:]]
    ),
)
"""Versioned doc of the shard table (default geometry: T=6, F=5, 128 px); exported to ``schemas/``."""



def sha256_path(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(1 << 22):
            h.update(block)
    return h.hexdigest()
