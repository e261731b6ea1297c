"""CDR codec: round trips for both layouts, equality with mcap_ros2's generic decoder, schema errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory

from rotr_data.errors import InputError
from rotr_data.ros2 import autoware as aw
from rotr_data.ros2.cdr import compile_plan, decode_batch, encode_batch
from rotr_data.ros2.mcapio import scan_mcap
from rotr_data.ros2.synthetic import random_objects_frame, random_odometry_frame, random_signals_frame
from rotr_data.ros2.writer import AutowareMcapWriter

BATCH = {"objects": aw.ObjectsBatch, "signals": aw.SignalsBatch, "odometry": aw.OdometryBatch}


def _frames(kind: str, rng: np.random.Generator, n: int, kmax: int) -> list:
    if kind == "objects":
        return [random_objects_frame(rng, 10**9 * i + 17, int(rng.integers(0, kmax + 1)), frame_id=f"f{i % 3}")
                for i in range(n)]
    if kind == "signals":
        return [random_signals_frame(rng, 10**9 * i, int(rng.integers(0, kmax + 1))) for i in range(n)]
    return [random_odometry_frame(rng, 10**9 * i) for i in range(n)]


def _assert_batches_equal(a: object, b: object) -> None:
    for name in a.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, list):
            assert x == y, name
        else:
            assert np.array_equal(np.asarray(x), np.asarray(y)), name


@pytest.mark.parametrize("legacy", [False, True])
@pytest.mark.parametrize("kind", ["objects", "signals", "odometry"])
@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(0, 12), kmax=st.integers(0, 7))
def test_round_trip(legacy: bool, kind: str, seed: int, n: int, kmax: int) -> None:
    codec = aw.make_codec(kind, *aw.layout_schemas(legacy)[kind])
    batch = BATCH[kind].from_frames(_frames(kind, np.random.default_rng(seed), n, kmax))
    payloads = encode_batch(codec.plan, codec.to_level(batch))
    lvl, good = decode_batch(codec.plan, payloads)
    assert good.all()
    out = codec.to_batch(lvl)
    _assert_batches_equal(batch, out[0] if kind == "objects" else out)


@pytest.mark.parametrize("legacy", [False, True])
def test_matches_generic_decoder(tmp_path: Path, legacy: bool) -> None:
    rng = np.random.default_rng(3)
    path = tmp_path / "x.mcap"
    frames = {k: _frames(k, rng, 25, 6) for k in BATCH}
    with AutowareMcapWriter(path, legacy=legacy) as w:
        w.write_objects_batch(frames["objects"])
        w.write_signals_batch(frames["signals"])
        w.write_odometry_batch(frames["odometry"])
    scan = scan_mcap(path.read_bytes())
    for ch in scan.channels.values():
        sch = scan.schemas[ch.schema_id]
        dec = DecoderFactory().decoder_for("cdr", Schema(id=sch.id, name=sch.name, encoding=sch.encoding,
                                                         data=sch.data))
        payloads = [d for c, _, d in scan.messages if c == ch.id]
        generic = [dec(p) for p in payloads]
        kind = next(k for k in BATCH if k[:4] in ch.topic or (k == "signals" and "traffic" in ch.topic)
                    or (k == "odometry" and "kinematic" in ch.topic))
        codec = aw.make_codec(kind, sch.name, sch.data.decode())
        lvl, good = decode_batch(codec.plan, payloads)
        assert good.all()
        if kind == "objects":
            b, raw = codec.to_batch(lvl)
            j = 0
            for i, m in enumerate(generic):
                assert m.header.frame_id == b.frame_id[i]
                for o in m.objects:
                    assert bytes(o.object_id.uuid) == b.uuid[j].tobytes()
                    c0, c1 = b.class_offsets[j], b.class_offsets[j + 1]
                    assert [c.label for c in o.classification] == raw[c0:c1].tolist()
                    assert np.array_equal(np.float32([c.probability for c in o.classification]), b.class_prob[c0:c1])
                    f0, f1 = b.footprint_offsets[j], b.footprint_offsets[j + 1]
                    pts = np.float32([[p.x, p.y, p.z] for p in o.shape.footprint.points]).reshape(-1, 3)
                    assert np.array_equal(pts, b.footprint[f0:f1])
                    cov = o.kinematics.acceleration_with_covariance.covariance
                    assert np.array_equal(np.reshape(cov, (6, 6)), b.accel_cov[j])
                    assert o.shape.dimensions.y == b.dimensions[j, 1]
                    assert o.kinematics.is_stationary == bool(b.is_stationary[j])
                    j += 1
            assert j == len(b.existence_prob)
        elif kind == "signals":
            b = codec.to_batch(lvl)
            groups = [g for m in generic for g in (m.traffic_light_groups if not legacy else m.signals)]
            assert [g.traffic_light_group_id if not legacy else g.map_primitive_id for g in groups] == \
                b.group_id.tolist()
            elems = [e for g in groups for e in (g.elements if not legacy else g.lights)]
            assert np.array_equal(np.float32([e.confidence for e in elems]), b.confidence)
            # Names, not numbers, must agree: decode the generic value through the schema's constants.
            lut = {v: k for k, (_, v) in codec.plan.constants_of(f"{codec.groups}.{codec.elems}").items()
                   if k in aw.TL_COLORS}
            assert [lut.get(e.color, "UNKNOWN") for e in elems] == [aw.TL_COLORS[c] for c in b.color]
        else:
            b = codec.to_batch(lvl)
            assert [m.child_frame_id for m in generic] == b.child_frame_id
            assert np.array_equal(np.array([m.twist.covariance for m in generic]).reshape(-1, 6, 6), b.twist_cov)


def test_legacy_constants_differ() -> None:
    cur = aw.make_codec("signals", *aw.layout_schemas(False)["signals"])
    old = aw.make_codec("signals", *aw.layout_schemas(True)["signals"])
    g = aw.TL_COLORS.index("GREEN")
    flashing = aw.TL_STATUSES.index("FLASHING")
    assert cur.luts["color"][1][g] == 3 and old.luts["color"][1][g] == 3
    assert cur.luts["status"][1][flashing] == 3 and old.luts["status"][1][flashing] == 17
    assert old.luts["shape"][1][aw.TL_SHAPES.index("UNKNOWN")] == 18


def test_unknown_label_maps_to_sentinel() -> None:
    codec = aw.make_codec("objects", *aw.layout_schemas(False)["objects"])
    b = aw.ObjectsBatch.from_frames(_frames("objects", np.random.default_rng(0), 3, 4))
    lvl = codec.to_level(b)
    lvl.seqs["objects"][1].seqs["classification"][1].cols["label"][:] = 42
    out, raw = codec.to_batch(decode_batch(codec.plan, encode_batch(codec.plan, lvl))[0])
    assert (out.class_label == aw.UNRECOGNISED).all() and (raw == 42).all()


def test_corrupt_message_isolated() -> None:
    codec = aw.make_codec("objects", *aw.layout_schemas(False)["objects"])
    b = aw.ObjectsBatch.from_frames(_frames("objects", np.random.default_rng(1), 8, 4))
    payloads = encode_batch(codec.plan, codec.to_level(b))
    payloads[3] = payloads[3][:40]  # cut inside the objects sequence
    payloads[5] = b"\x00\x00\x00\x00" + payloads[5][4:]  # big-endian header: unsupported
    _, good = decode_batch(codec.plan, payloads)
    assert good.tolist() == [True, True, True, False, True, False, True, True]


def test_ros2idl_schema_is_rejected(tmp_path: Path) -> None:
    from mcap.writer import Writer

    from rotr_data.ros2.reader import read_autoware_mcap

    path = tmp_path / "idl.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="t")
        sid = w.register_schema("autoware_perception_msgs/msg/TrackedObjects", "ros2idl", b"module x {};")
        cid = w.register_channel("/perception/object_recognition/tracking/objects", "cdr", sid)
        w.add_message(cid, 0, b"\x00\x01\x00\x00", 0)
        w.finish()
    with pytest.raises(InputError, match=r"idl\.mcap.*TrackedObjects.*ros2idl"):
        read_autoware_mcap(path, require=("objects",))


def test_parse_error_names_schema() -> None:
    with pytest.raises(InputError, match=r"f\.mcap.*my/msg/Bad"):
        compile_plan("my/msg/Bad", "float64 x\n!! not a field\n", source="f.mcap")
    with pytest.raises(InputError, match=r"f\.mcap.*my/msg/Bad.*my/Missing"):
        compile_plan("my/msg/Bad", "Missing m\n", source="f.mcap")
