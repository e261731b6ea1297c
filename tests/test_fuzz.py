"""Fuzzers, one per reader of untrusted input (hypothesis).

Each :class:`Reader` pairs a strategy that builds *plausible* inputs (valid structures, then mutated:
flipped bytes, cuts, spliced garbage, wrong types, dangling references) with the reader's entry point.
The contract: a reader either accepts the input or raises one of the project's own error types
(``rotr_data.errors.RotrError``, ``rotr_model.errors.UserError``); anything else escaping is a crash.

* CI runs the quick profile (:data:`CI_CASES` per reader; the suite stays well under a minute).
* ``python bench/fuzz.py`` runs the long profile (>= 10,000 cases per reader) and reports cases and
  crashes per reader.

To add a reader (e.g. a new source adapter), write a ``_strategy_x`` and a ``_target_x`` and register a
:class:`Reader` in :data:`READERS`; the CI test and the bench pick it up.
"""

from __future__ import annotations

import json
import os
import random
import struct
import tempfile
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import mcapbuild as mb
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rotr_data.errors import RotrError
from rotr_model.errors import UserError

CI_CASES = int(os.environ.get("ROTR_FUZZ_CASES", "150"))
PROJECT_ERRORS: tuple[type[BaseException], ...] = (RotrError, UserError)


@dataclass
class Reader:
    """A fuzz target: ``target(value)`` runs the reader on one generated input."""

    name: str
    strategy: Callable[[], st.SearchStrategy]
    target: Callable[[Any], None]
    doc: str
    cases: int = 0
    refused: dict[str, int] = field(default_factory=dict)

    def run(self, value: Any) -> None:
        self.cases += 1
        try:
            self.target(value)
        except PROJECT_ERRORS as exc:
            self.refused[type(exc).__name__] = self.refused.get(type(exc).__name__, 0) + 1


_LOCAL = threading.local()


def workdir() -> Path:
    """A scratch folder reused by the cases of this process (files are overwritten per case)."""
    d = getattr(_LOCAL, "dir", None)
    if d is None:
        d = Path(tempfile.mkdtemp(prefix="rotr-fuzz-"))
        _LOCAL.dir = d
    return d


# --------------------------------------------------------------------------------------- mutations
def _mutate(data: bytes, ops: list[tuple[int, int, int]]) -> bytes:
    """Apply (kind, position, value) edits: 0 flip a byte, 1 cut, 2 insert a byte, 3 write a u32, 4 delete."""
    b = bytearray(data)
    for kind, pos, val in ops:
        if not b:
            break
        p = pos % len(b)
        if kind == 0:
            b[p] ^= (val % 255) + 1
        elif kind == 1:
            del b[p:]
        elif kind == 2:
            b.insert(p, val % 256)
        elif kind == 3:
            b[p:p + 4] = struct.pack("<I", val % (1 << 32))
        else:
            del b[p:p + 1 + val % 16]
    return bytes(b)


def mutations(max_ops: int = 4) -> st.SearchStrategy:
    return st.lists(st.tuples(st.integers(0, 4), st.integers(0, 1 << 30), st.integers(0, (1 << 32) - 1)),
                    max_size=max_ops)


# --------------------------------------------------------------------------------------------- MCAP
@cache
def _autoware_pieces() -> tuple[list[bytes], list[tuple[int, str, str, bytes]], list[tuple[int, int, str]],
                                list[tuple[int, int, bytes]]]:
    """Schemas, channels and a few real CDR messages of every Autoware topic (from the project's writer)."""
    from rotr_data.ros2.mcapio import scan_mcap
    from rotr_data.ros2.synthetic import random_objects_frame, random_odometry_frame, random_signals_frame
    from rotr_data.ros2.writer import AutowareMcapWriter

    rng = np.random.default_rng(0)
    p = workdir() / "base.mcap"
    with AutowareMcapWriter(p, metadata={"log_id": "f", "map_id": "m"}) as w:
        for i in range(6):
            t = 10**9 + i * 10**8
            w.write_objects(random_objects_frame(rng, t, 3))
            w.write_signals(random_signals_frame(rng, t, 2))
            w.write_odometry(random_odometry_frame(rng, t))
    scan = scan_mcap(p.read_bytes())
    schemas = [(s.id, s.name, s.encoding, s.data) for s in scan.schemas.values()]
    channels = [(c.id, c.schema_id, c.topic) for c in scan.channels.values()]
    return [], schemas, channels, list(scan.messages)


@st.composite
def _strategy_mcap(draw: st.DrawFn) -> bytes:
    _, schemas, channels, messages = _autoware_pieces()
    out = [mb.MAGIC, mb.header()]
    for s in schemas:
        out.append(mb.schema(*s))
    for c in channels:
        out.append(mb.channel(*c))
    out.append(mb.metadata("rotr.log", {"log_id": draw(st.sampled_from(["a", "b/c", ""])), "map_id": "m"}))
    msgs = draw(st.lists(st.sampled_from(messages), max_size=12))
    n_chunks = draw(st.integers(0, 3))
    per = max(1, len(msgs) // max(n_chunks, 1))
    counts: dict[int, int] = {}
    for k in range(0, len(msgs), per):
        part = msgs[k:k + per]
        recs = b"".join(mb.message(c, t, d) for c, t, d in part)
        comp = draw(st.sampled_from(["zstd", "lz4", "", "bogus"]))
        crc = draw(st.sampled_from([None, None, 0, 12345]))
        out.append(mb.chunk(recs, compression=comp, start=part[0][1], end=part[-1][1], crc=crc))
        offs: dict[int, list[tuple[int, int]]] = {}
        o = 0
        for c, t, d in part:
            offs.setdefault(c, []).append((t, o))
            o += 9 + 22 + len(d)
            counts[c] = counts.get(c, 0) + 1
        for c, entries in sorted(offs.items()):
            out.append(mb.message_index(c, entries))
    if draw(st.booleans()):
        out.append(mb.attachment("town.osm", b"<osm version='0.6'/>", crc=draw(st.sampled_from([None, 0, 7]))))
    out.append(mb.data_end())
    if draw(st.booleans()):
        out.append(mb.statistics(counts))
    out.append(mb.footer())
    out.append(mb.MAGIC)
    return _mutate(b"".join(out), draw(mutations()))


def _target_mcap(data: bytes) -> None:
    from rotr_data.adapters.autoware_mcap import extract_mcap_map
    from rotr_data.ros2.mcapio import scan_mcap
    from rotr_data.ros2.reader import read_autoware_mcap

    scan = scan_mcap(data)  # must never raise
    assert isinstance(scan.messages, list)
    p = workdir() / "case.mcap"
    p.write_bytes(data)
    extract_mcap_map(p, workdir() / "maps")
    read_autoware_mcap(p, allow_partial=True, require=())


# ---------------------------------------------------------------------------------------------- CDR
@cache
def _codecs() -> dict[tuple[str, bool], Any]:
    from rotr_data.ros2 import autoware as aw

    return {(k, legacy): aw.make_codec(k, *aw.layout_schemas(legacy)[k]) for k in ("objects", "signals", "odometry")
            for legacy in (False, True)}


@st.composite
def _strategy_cdr(draw: st.DrawFn) -> tuple[str, bool, list[bytes], str | None]:
    from rotr_data.ros2 import autoware as aw
    from rotr_data.ros2.cdr import encode_batch
    from rotr_data.ros2.synthetic import random_objects_frame, random_odometry_frame, random_signals_frame

    kind = draw(st.sampled_from(["objects", "signals", "odometry"]))
    legacy = draw(st.booleans())
    codec = _codecs()[(kind, legacy)]
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    n = draw(st.integers(1, 4))
    if kind == "objects":
        frames = [random_objects_frame(rng, i, int(rng.integers(0, 4))) for i in range(n)]
        batch = aw.ObjectsBatch.from_frames(frames)
    elif kind == "signals":
        frames = [random_signals_frame(rng, i, int(rng.integers(0, 3))) for i in range(n)]
        batch = aw.SignalsBatch.from_frames(frames)
    else:
        frames = [random_odometry_frame(rng, i) for i in range(n)]
        batch = aw.OdometryBatch.from_frames(frames)
    payloads = encode_batch(codec.plan, codec.to_level(batch))
    payloads = [_mutate(p, draw(mutations(3))) for p in payloads]
    payloads += draw(st.lists(st.binary(max_size=64), max_size=2))
    schema_text = None
    if draw(st.integers(0, 3)) == 0:  # sometimes fuzz the embedded .msg definition instead
        text = aw.layout_schemas(legacy)[kind][1]
        schema_text = _mutate(text.encode(), draw(mutations(3))).decode("utf-8", "replace")
    return kind, legacy, payloads, schema_text


def _target_cdr(value: tuple[str, bool, list[bytes], str | None]) -> None:
    from rotr_data.ros2 import autoware as aw
    from rotr_data.ros2.cdr import decode_batch

    kind, legacy, payloads, schema_text = value
    if schema_text is not None:
        name = aw.layout_schemas(legacy)[kind][0]
        codec = aw.make_codec(kind, name, schema_text, source="fuzz")  # InputError when it makes no sense
    else:
        codec = _codecs()[(kind, legacy)]
    lvl, good = decode_batch(codec.plan, payloads)  # bad messages are flagged, never raised
    assert good.shape == (len(payloads),)
    codec.to_batch(lvl)


# ------------------------------------------------------------------------------------------ OSM XML
def _osm_doc(rng: random.Random, n_lanes: int, local_xy: bool, light: bool) -> str:
    """A small, valid Lanelet2 map: ``n_lanes`` lanelets in a row (+ a crossing one), optional light."""
    nodes, ways, rels = [], [], []
    nid = [0]

    def node(x: float, y: float) -> int:
        nid[0] += 1
        lat, lon = 49.0 + y / 111_000.0, 8.4 + x / 73_000.0
        tags = f'<tag k="local_x" v="{x:.3f}"/><tag k="local_y" v="{y:.3f}"/>' if local_xy else ""
        nodes.append(f'<node id="{nid[0]}" lat="{lat:.9f}" lon="{lon:.9f}">{tags}<tag k="ele" v="0"/></node>')
        return nid[0]

    wid = [1000]

    def way(ids: list[int], tags: str) -> int:
        wid[0] += 1
        ways.append(f'<way id="{wid[0]}">' + "".join(f'<nd ref="{i}"/>' for i in ids) + tags + "</way>")
        return wid[0]

    rid = [5000]
    lanes = []
    line = '<tag k="type" v="line_thin"/><tag k="subtype" v="solid"/>'
    for k in range(n_lanes):
        x0, x1 = 20.0 * k, 20.0 * (k + 1)
        left = way([node(x0, 3.5), node(x1, 3.5)], line)
        right = way([node(x0, 0.0), node(x1, 0.0)], line)
        rid[0] += 1
        lanes.append(rid[0])
        turn = '<tag k="turn_direction" v="straight"/>' if k == n_lanes - 1 else ""
        rels.append(f'<relation id="{rid[0]}"><member type="way" ref="{left}" role="left"/>'
                    f'<member type="way" ref="{right}" role="right"/><tag k="type" v="lanelet"/>'
                    f'<tag k="subtype" v="road"/>{turn}</relation>')
    cx = 20.0 * (n_lanes - 1) + 10
    left = way([node(cx - 1.75, -10), node(cx - 1.75, 13)], line)
    right = way([node(cx + 1.75, -10), node(cx + 1.75, 13)], line)
    rid[0] += 1
    rels.append(f'<relation id="{rid[0]}"><member type="way" ref="{left}" role="left"/>'
                f'<member type="way" ref="{right}" role="right"/><tag k="type" v="lanelet"/>'
                '<tag k="subtype" v="road"/><tag k="turn_direction" v="left"/></relation>')
    if light:
        tl = way([node(cx - 12, 5), node(cx - 12, 6)], '<tag k="type" v="traffic_light"/>')
        stop = way([node(cx - 12, 0), node(cx - 12, 3.5)], '<tag k="type" v="stop_line"/>')
        rid[0] += 1
        rels.append(f'<relation id="{rid[0]}"><member type="way" ref="{tl}" role="refers"/>'
                    f'<member type="way" ref="{stop}" role="ref_line"/><tag k="type" v="regulatory_element"/>'
                    '<tag k="subtype" v="traffic_light"/></relation>')
    return ("<?xml version='1.0' encoding='UTF-8'?>\n<osm version=\"0.6\">\n" + "\n".join(nodes + ways + rels)
            + "\n</osm>\n")


@st.composite
def _strategy_osm(draw: st.DrawFn) -> bytes:
    rng = random.Random(draw(st.integers(0, 2**31)))
    text = _osm_doc(rng, draw(st.integers(1, 3)), draw(st.booleans()), draw(st.booleans()))
    # Structure-aware edits: point references at missing ids, break numbers, drop tags; then bytes.
    edits = draw(st.lists(st.sampled_from(["ref", "num", "tag", "close", "member", "none"]), max_size=3))
    for e in edits:
        if e == "ref":
            text = text.replace('ref="1"', 'ref="999999"', 1)
        elif e == "num":
            text = text.replace('v="3.500"', 'v="nan"', 1).replace('lat="49.0', 'lat="x49.0', 1)
        elif e == "tag":
            text = text.replace('<tag k="type" v="lanelet"/>', "", 1)
        elif e == "close":
            text = text.replace("</relation>", "", 1)
        elif e == "member":
            text = text.replace('role="left"', 'role="middle"', 1)
    return _mutate(text.encode(), draw(mutations(2)))


def _target_osm(data: bytes) -> None:
    from rotr_data.adapters.lanelet2_osm import ingest_lanelet2

    p = workdir() / "case.osm"
    p.write_bytes(data)
    ingest_lanelet2(p, map_id="fuzz")


# --------------------------------------------------------------------------------------- shard rows
_SHARD_BASE: dict[str, Path] = {}


def set_shard_dataset(dataset_dir: Path) -> None:
    """The rasterized dataset whose first train shard and manifest the shard fuzzer mutates."""
    _SHARD_BASE["dir"] = Path(dataset_dir)


@cache
def _shard_base() -> tuple[bytes, bytes, str]:
    d = _SHARD_BASE["dir"]
    manifest = json.loads((d / "manifest.json").read_text())
    ref = manifest["stages"]["rasterize"]["shards"]["train"][0]
    return (d / ref["path"]).read_bytes(), (d / "manifest.json").read_bytes(), ref["path"]


@st.composite
def _strategy_shard(draw: st.DrawFn) -> tuple[bytes, bytes, bool]:
    shard, manifest, _ = _shard_base()
    where = draw(st.sampled_from(["shard", "shard", "manifest", "both"]))
    if where in ("shard", "both"):
        shard = _mutate(shard, draw(mutations(3)))
    if where in ("manifest", "both"):
        if draw(st.booleans()):
            manifest = _mutate(manifest, draw(mutations(2)))
        else:  # structure-aware: drop or retype one key of the rasterize entry
            doc = json.loads(manifest)
            ras = doc["stages"]["rasterize"]
            keys = sorted(ras) + ["tensor." + k for k in sorted(ras["tensor"])] + ["normalize"]
            key = draw(st.sampled_from(keys))
            value = draw(st.sampled_from([None, "x", -1, [], {}]))
            if key == "normalize":
                doc["stages"]["normalize"]["scales"] = value
            elif key.startswith("tensor."):
                ras["tensor"][key[7:]] = value
            else:
                ras[key] = value
            manifest = json.dumps(doc).encode()
    return shard, manifest, draw(st.booleans())


def _target_shard(value: tuple[bytes, bytes, bool]) -> None:
    from rotr_data.loaders import ShardSet, collate_numpy, densify_numpy

    shard, manifest, verify = value
    _, _, rel = _shard_base()
    d = workdir() / "ds"
    (d / rel).parent.mkdir(parents=True, exist_ok=True)
    (d / rel).write_bytes(shard)
    (d / "manifest.json").write_bytes(manifest)
    ss = ShardSet(d, "train", verify=verify)
    for i in range(min(len(ss), 3)):
        densify_numpy(collate_numpy([ss.sample(i)]))


# ---------------------------------------------------------------------------------- predictions
_FUTURE_STEPS = 5
_EVENTS = ["e0", "e1", "e2"]


@st.composite
def _strategy_predictions(draw: st.DrawFn) -> bytes:
    """A valid predictions table for some events, then 0-3 defects (bad cells, duplicates, dropped rows or
    columns, retyped columns, odd schema versions) and sometimes byte damage."""
    import io

    import pyarrow as pa
    import pyarrow.parquet as pq

    k = draw(st.integers(1, 3))
    events = draw(st.lists(st.sampled_from(_EVENTS), min_size=1, max_size=3, unique=True))
    probs = np.full(k, 1.0 / k)
    rows: dict[str, list[Any]] = {c: [] for c in ("event_id", "mode", "prob", "step", "x", "y", "sigma_x",
                                                  "sigma_y", "rho")}
    sig = draw(st.booleans())
    for e in events:
        for m in range(k):
            for step in range(1, _FUTURE_STEPS + 1):
                for c, v in zip(rows, (e, m, float(probs[m]), step, 1.0 * step, 0.5 * m, 1.0 if sig else None,
                                       1.0 if sig else None, 0.0 if sig else None)):
                    rows[c].append(v)
    n = len(rows["event_id"])
    bad_values = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.none(), st.integers(-3, 2**40),
                           st.sampled_from([-0.5, 1.5, 0.0, "e9", ""]))
    for op in draw(st.lists(st.sampled_from(["cell", "cell", "dup", "drop_row", "drop_col", "retype"]),
                            max_size=3)):
        col = draw(st.sampled_from(sorted(rows)))
        i = draw(st.integers(0, max(n - 1, 0)))
        if not rows[col] or not n:
            continue
        if op == "cell":
            v = draw(bad_values)
            rows[col][i] = v if isinstance(v, str) == (col == "event_id") or v is None else rows[col][i]
            if col != "event_id" and not isinstance(v, str):
                rows[col][i] = v if not (col in ("mode", "step") and isinstance(v, float)) else rows[col][i]
        elif op == "dup":
            for c in rows:
                rows[c].append(rows[c][i] if draw(st.booleans()) or c == "event_id" else rows[c][(i + 1) % n])
            n += 1
        elif op == "drop_row":
            for c in rows:
                del rows[c][i]
            n -= 1
        elif op == "drop_col":
            rows.pop(col)
        else:
            rows[col] = [str(v) for v in rows[col]]
    types = {"event_id": pa.string(), "mode": pa.int64(), "step": pa.int64()}
    cols = {}
    for c, vals in rows.items():
        typ = pa.string() if vals and all(isinstance(v, str) or v is None for v in vals) else types.get(c, pa.float64())
        try:
            cols[c] = pa.array(vals, typ)
        except (pa.ArrowInvalid, pa.ArrowTypeError, OverflowError):
            cols[c] = pa.array([str(v) for v in vals], pa.string())
    buf = io.BytesIO()
    meta = {b"rotr.schema_version": draw(st.sampled_from([b"1"] * 6 + [b"2", b"x"]))}
    pq.write_table(pa.table(cols).replace_schema_metadata(meta), buf)
    return _mutate(buf.getvalue(), draw(mutations(1))) if draw(st.integers(0, 7)) == 0 else buf.getvalue()


def _target_predictions(data: bytes) -> None:
    from rotr_model import predictions as P

    p = workdir() / "case.parquet"
    p.write_bytes(data)
    tab = P.read_predictions(p)
    P.validate_predictions(tab, _EVENTS, _FUTURE_STEPS, source=str(p), allow_missing=True)


# ------------------------------------------------------------------------------------ recipe YAML
_SCALARS = st.one_of(st.none(), st.booleans(), st.integers(-10, 10**6), st.floats(allow_nan=True),
                     st.sampled_from(["no", "yes", "map", "heading", "all", "m/1", "1h", ""]), st.text(max_size=5))
_VALUES = st.recursive(_SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                          st.dictionaries(st.text(max_size=4), inner, max_size=3)),
                       max_leaves=6)
_FIELDS = {
    "events": ["history_s", "history_hz", "future_s", "future_hz", "window_s", "tolerance_s", "interpolate",
               "max_gap_s", "targets_per_window", "radius_m", "turn_deg", "uturn_deg", "bogus"],
    "split": ["seed", "cap", "test_fraction", "val_fraction", "tolerance", "group_by", "test_intersections"],
    "rasterize": ["size_px", "extent_m", "align", "grid_cells", "grid_forward_offset_m", "zstd_level", "tile_m"],
    "ingest": ["allow_partial", "map_origin_lat_lon", "map_frame_id", "topics"],
}


_VALID = {
    "events": {"history_s": 2.5, "history_hz": 2, "future_s": 5.0, "future_hz": 1.0, "window_s": 7.5,
               "tolerance_s": 0.05, "interpolate": False, "max_gap_s": 0.25, "targets_per_window": "one",
               "radius_m": 20, "turn_deg": 30.0, "uturn_deg": 150.0},
    "split": {"seed": 3, "cap": 100, "test_fraction": 0.2, "val_fraction": 0.1, "tolerance": 0.05,
              "group_by": "log", "test_intersections": ["m/1"]},
    "rasterize": {"size_px": 64, "extent_m": 40.0, "align": "heading", "grid_cells": 32,
                  "grid_forward_offset_m": 5.0, "zstd_level": 5, "tile_m": 100.0},
    "ingest": {"allow_partial": True, "map_origin_lat_lon": [49.0, 8.4], "map_frame_id": "depot",
               "topics": {"objects": "/o"}},
}


@st.composite
def _strategy_recipe(draw: st.DrawFn) -> str:
    """A valid recipe with some sections, then 0-3 wrong values / unknown keys / dropped required keys, and
    sometimes damaged YAML text."""
    import yaml

    doc: dict[str, Any] = {"recipe_version": 1, "name": "r", "licence": "x"}
    if draw(st.booleans()):
        doc["source_type"] = draw(st.sampled_from(["autoware-mcap", "lanelet2", "av2-sensor", None]))
    for section, fields in _VALID.items():
        if draw(st.booleans()):
            keys = draw(st.lists(st.sampled_from(sorted(fields)), max_size=4, unique=True))
            doc[section] = {k: fields[k] for k in keys}
    for op in draw(st.lists(st.sampled_from(["value", "value", "unknown", "drop", "section"]), max_size=3)):
        section = draw(st.sampled_from(sorted(_FIELDS)))
        if op == "value":
            doc.setdefault(section, {})
            if isinstance(doc[section], dict):
                doc[section][draw(st.sampled_from(_FIELDS[section]))] = draw(_VALUES)
        elif op == "unknown":
            doc[draw(st.text(max_size=4))] = draw(_VALUES)
        elif op == "drop":
            doc.pop(draw(st.sampled_from(["name", "licence", "recipe_version"])), None)
        else:
            doc[section] = draw(_SCALARS)
    text = yaml.safe_dump(doc, allow_unicode=True)
    if draw(st.integers(0, 5)) == 0:
        text = _mutate(text.encode(), draw(mutations(2))).decode("utf-8", "replace")
    return text


def _target_recipe(text: str) -> None:
    from rotr_data.config import load_recipe

    p = workdir() / "case.yaml"
    p.write_text(text, encoding="utf-8")
    load_recipe(p)


# ------------------------------------------------------------------------ TFRecord + WOMD Scenario protos
@st.composite
def _strategy_tfrecord(draw: st.DrawFn) -> bytes:
    """1-3 framed records of small Scenario protos (tracks with states), then byte edits (framing, CRCs and
    the protobuf wire format all get hit)."""
    from rotr_data.formats.tfrecord import encode_record
    from rotr_data.formats.womd import scenario_pb2

    rng = random.Random(draw(st.integers(0, 2**31)))
    out = b""
    for k in range(draw(st.integers(1, 3))):
        sc = scenario_pb2.Scenario(scenario_id=f"s{k}", timestamps_seconds=[0.1 * i for i in range(4)],
                                   current_time_index=1, sdc_track_index=0)
        for t in range(rng.randint(1, 3)):
            tr = sc.tracks.add(id=t, object_type=rng.randint(0, 4))
            for _ in range(4):
                tr.states.add(center_x=rng.uniform(-50, 50), center_y=rng.uniform(-50, 50), length=4.5,
                              width=1.9, height=1.5, heading=rng.uniform(-7, 7), velocity_x=rng.uniform(0, 9),
                              valid=rng.random() < 0.9)
        out += encode_record(sc.SerializeToString())
    return _mutate(out, draw(mutations(3)))


def _target_tfrecord(data: bytes) -> None:
    from rotr_data.formats.tfrecord import iter_records
    from rotr_data.formats.womd import parse_scenario

    p = workdir() / "case.tfrecord"
    p.write_bytes(data)
    for rec in iter_records(p):
        parse_scenario(bytes(rec.data), where=f"{p} record {rec.index}")


# ------------------------------------------------------------------------------- ScenarioNet pickles
@st.composite
def _strategy_pickle(draw: st.DrawFn) -> bytes:
    """A ScenarioNet-like dict of numpy arrays pickled with protocol 2-5, sometimes carrying a forbidden
    global, then byte edits."""
    import pickle

    rng = np.random.default_rng(draw(st.integers(0, 2**31)))
    doc: dict[str, Any] = {"id": "s", "length": 3, "metadata": {"dataset": "nuscenes", "ts": rng.random(3)},
                           "tracks": {"a": {"type": "VEHICLE", "state": {"position": rng.random((3, 3)),
                                                                         "valid": rng.random(3) > 0.2}}}}
    if draw(st.integers(0, 4)) == 0:
        doc["evil"] = draw(st.sampled_from([print, len, range(2), complex(1, 2), frozenset({1})]))
    data = pickle.dumps(doc, protocol=draw(st.integers(2, 5)))
    return _mutate(data, draw(mutations(3)))


def _target_pickle(data: bytes) -> None:
    from rotr_data.formats.safe_pickle import loads

    loads(data, source="fuzz.pkl")


# ------------------------------------------------------------------------------------- l5kit zarr
@cache
def _zarr_base() -> dict[str, bytes]:
    """Every file of a small generated l5kit store (tests/test_lyft_adapter.py's builder), by relative path."""
    from test_lyft_adapter import make_store

    root = workdir() / "zarr_base"
    make_store(root, chunk=30, n_frames=60)
    return {str(f.relative_to(root)): f.read_bytes() for f in sorted(root.rglob("*")) if f.is_file()}


@st.composite
def _strategy_zarr(draw: st.DrawFn) -> dict[str, bytes | None]:
    """The base store with 1-3 of its files (chunks, .zarray/.zattrs JSON, meta.json) edited or removed."""
    files = dict(_zarr_base())
    for name in draw(st.lists(st.sampled_from(sorted(files)), min_size=1, max_size=3, unique=True)):
        if draw(st.integers(0, 4)) == 0:
            files[name] = None
        else:
            files[name] = _mutate(files[name] or b"", draw(mutations(3)))
    return files


def _target_zarr(files: dict[str, bytes | None]) -> None:
    import shutil

    from rotr_data.adapters.lyft_l5 import iter_lyft_l5

    root = workdir() / "zarr_case"
    shutil.rmtree(root, ignore_errors=True)
    for name, data in files.items():
        if data is not None:
            (root / name).parent.mkdir(parents=True, exist_ok=True)
            (root / name).write_bytes(data)
    list(iter_lyft_l5(root / "gen.zarr"))


READERS: dict[str, Reader] = {r.name: r for r in (
    Reader("mcap", _strategy_mcap, _target_mcap, "MCAP records and chunks (scanner, map extraction, reader)"),
    Reader("cdr", _strategy_cdr, _target_cdr, "CDR codec (batch decoder and .msg schema parser)"),
    Reader("osm", _strategy_osm, _target_osm, "Lanelet2 OSM XML (adapter)"),
    Reader("shard", _strategy_shard, _target_shard, "shard rows and the manifest's rasterize entry (loaders)"),
    Reader("predictions", _strategy_predictions, _target_predictions, "predictions Parquet (reader, validator)"),
    Reader("recipe", _strategy_recipe, _target_recipe, "recipe YAML (strict config models)"),
    Reader("tfrecord", _strategy_tfrecord, _target_tfrecord, "TFRecord framing and WOMD Scenario protos"),
    Reader("pickle", _strategy_pickle, _target_pickle, "ScenarioNet pickles (restricted unpickler)"),
    Reader("zarr", _strategy_zarr, _target_zarr, "l5kit zarr stores: chunks, array metadata, meta.json"),
)}


def run_reader(reader: Reader, cases: int, *, derandomize: bool) -> None:
    """Run ``cases`` hypothesis examples of ``reader``; a crash raises (with hypothesis' minimal example)."""

    @settings(max_examples=cases, deadline=None, database=None, derandomize=derandomize,
              suppress_health_check=list(HealthCheck), print_blob=True)
    @given(reader.strategy())
    def fuzz(value: Any) -> None:
        reader.run(value)

    fuzz()


@pytest.fixture(scope="module")
def shard_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from test_shards import tiny_raster

    d = tiny_raster(tmp_path_factory)
    set_shard_dataset(d)
    return d


@pytest.mark.parametrize("name", list(READERS))
def test_fuzz_quick_profile(name: str, shard_dataset: Path) -> None:
    reader = READERS[name]
    before = reader.cases
    run_reader(reader, CI_CASES, derandomize=True)
    assert reader.cases - before >= min(CI_CASES, 50)
