"""rotr-data export-mcap: Foxglove SceneUpdate / FrameTransform MCAP that reads back with standard tooling."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

pytest.importorskip("foxglove_schemas_protobuf")
from mcap.reader import make_reader


@pytest.fixture(scope="session")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The 2-minute sample-world dataset; the same folder as tests/test_viz.py's, so one build per session."""
    from rotr_data.build import BuildOptions, build
    from rotr_data.config import load_recipe

    out = tmp_path_factory.getbasetemp() / "viz_tiny_dataset"
    if not (out / "events.parquet").exists():
        build(BuildOptions([], out, load_recipe("sample_world_tiny"), workers=1, quiet=True))
    return out


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "rotr_data.cli", *args], capture_output=True, text=True, timeout=120)


def _decoded(path: Path) -> dict[str, list]:
    """topic -> decoded messages, with the reference decoder if installed, else the generated classes."""
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        try:
            from mcap_protobuf.decoder import DecoderFactory
        except ImportError:
            DecoderFactory = None
        if DecoderFactory is not None:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for schema, channel, _msg, dec in reader.iter_decoded_messages():
                assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
                out.setdefault(channel.topic, []).append(dec)
        else:  # pragma: no cover
            from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
            from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

            classes = {"foxglove.SceneUpdate": SceneUpdate, "foxglove.FrameTransform": FrameTransform}
            for schema, channel, msg in make_reader(f).iter_messages():
                out.setdefault(channel.topic, []).append(classes[schema.name].FromString(msg.data))
    return out


def _schemas(path: Path) -> dict[str, str]:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}


def test_event_export_round_trips(tiny: Path, tmp_path: Path) -> None:
    table = pq.read_table(tiny / "events.parquet")
    signalled = [i for i, s in enumerate(table.column("tl_state").to_pylist()) if s]
    table = table.take([signalled[0] if signalled else 0])  # an event at a signalized junction
    ev = table.to_pydict()
    eid = ev["event_id"][0]
    out = tmp_path / "event.mcap"
    res = run_cli("export-mcap", str(tiny), eid, "-o", str(out))
    assert res.returncode == 0, res.stderr
    assert _schemas(out) == {"/map": "foxglove.SceneUpdate", "/objects": "foxglove.SceneUpdate",
                             "/target/future": "foxglove.SceneUpdate", "/lights": "foxglove.SceneUpdate",
                             "/tf": "foxglove.FrameTransform"}
    msgs = _decoded(out)
    frames = 76  # t0 - 2.5 s … t0 + 5 s at 10 Hz, both ends included
    assert len(msgs["/objects"]) == frames and len(msgs["/target/future"]) == frames
    assert len(msgs["/tf"]) == frames  # the target exists on every frame of its event window
    assert len(msgs["/map"]) == 4  # frames 0, 20, 40, 60 (every 2 s)
    first_map = msgs["/map"][0]
    ids = {e.id for e in first_map.entities}
    assert {"map/intersection", "map/crosswalk", "map/stop_line"} <= ids
    assert any(i.startswith("map/boundary") for i in ids)  # which marking kinds lie near depends on the place
    assert all(e.frame_id == "map" and e.frame_locked and e.lifetime.seconds == 0 == e.lifetime.nanos
               for e in first_map.entities)
    assert all(len(e.lines) == 1 and len(e.lines[0].points) >= 2 for e in first_map.entities)
    assert "map/centerline" in ids  # lane centrelines in the map layer
    # Lights: the first message (frame 0) and every 2 s, plus one per change; the target's light at t0 is there.
    lights = msgs["/lights"]
    assert len(lights) >= 4 and all(m.deletions[0].type == m.deletions[0].ALL for m in lights)
    from rotr_data.viz import lane_lights, load_event
    from rotr_data.viz.foxglove import LIGHT_RGBA

    ctx = load_event(tiny, eid)
    t_of = [m.entities[0].timestamp.seconds * 10**9 + m.entities[0].timestamp.nanos if m.entities else -1
            for m in lights]
    at_t0 = lights[max(i for i, t in enumerate(t_of) if t <= ev["t0_ns"][0])]
    states = {e.id.split("/", 1)[1]: e for e in at_t0.entities}
    truth = lane_lights(ctx.log, ctx.vmap, t_of[lights.index(at_t0)])
    assert states
    for st, e in states.items():
        lanes = dict((kv.key, kv.value) for kv in e.metadata)["lanes"].split(",")
        assert all(truth[lid] == st for lid in lanes)
        c = e.lines[0].color
        assert (c.r, c.g, c.b) == pytest.approx(LIGHT_RGBA[st][:3]) and e.lines[0].type == e.lines[0].LINE_LIST
        assert len(e.lines[0].points) % 2 == 0 and dict((kv.key, kv.value) for kv in e.metadata)["lanes"]
    # Objects: one cube per entity; the target red on every frame; the ego present; older entities deleted.
    target_id = f"track/{ev['track_id'][0]}"
    for m in msgs["/objects"]:
        assert len(m.deletions) == 1 and m.deletions[0].type == m.deletions[0].ALL
        assert all(len(e.cubes) == 1 for e in m.entities)
        tgt = [e for e in m.entities if e.id == target_id]
        assert len(tgt) == 1 and tgt[0].cubes[0].color.r == pytest.approx(1.0) and tgt[0].cubes[0].color.b == 0
        assert any(e.id == "ego" for e in m.entities)
    n_ent = [len(m.entities) for m in msgs["/objects"]]
    assert min(n_ent) >= 2 and max(n_ent) > 5
    # The future line ends 5 s after t0 where the target is then.
    fut = msgs["/target/future"][0].entities[0].lines[0]
    assert len(fut.points) >= 40
    tf = msgs["/tf"][25]  # frame 25 = t0
    assert tf.parent_frame_id == "map" and tf.child_frame_id == "target"
    assert tf.timestamp.seconds * 10**9 + tf.timestamp.nanos == ev["t0_ns"][0]
    assert (fut.points[0].x, fut.points[0].y) == pytest.approx((tf.translation.x, tf.translation.y))
    # Deterministic bytes.
    again = tmp_path / "again.mcap"
    assert run_cli("export-mcap", str(tiny), eid, "-o", str(again)).returncode == 0
    assert out.read_bytes() == again.read_bytes()


def test_log_export(tiny: Path, tmp_path: Path) -> None:
    from rotr_data.canonical.store import read_log
    from rotr_data.viz.foxglove import export_mcap

    log_id = sorted(p.name for p in (tiny / "canonical" / "logs").iterdir())[0]
    info = export_mcap(tiny, log_id, tmp_path / "log.mcap")
    log = read_log(tiny / "canonical" / "logs" / log_id)
    frames = (log.meta.t_end_ns - log.meta.t_start_ns) // 100_000_000 + 1
    assert info.kind == "log" and info.frames == frames
    msgs = _decoded(tmp_path / "log.mcap")
    assert set(msgs) == {"/map", "/objects", "/tf", "/lights"}
    assert len(msgs["/objects"]) == frames and len(msgs["/map"]) == -(-frames // 20)
    assert all(m.child_frame_id == "ego" for m in msgs["/tf"]) and len(msgs["/tf"]) == len(log.ego)
    # Every track row lands on exactly one frame (10 Hz logs), plus one ego cube per frame with a pose.
    cubes = sum(sum(len(e.cubes) for e in m.entities if e.id != "ego") for m in msgs["/objects"])
    assert cubes == len(log.tracks)
    assert info.object_entities == cubes + len(msgs["/tf"])
    # The whole map: one entity per painted marking type of the lanes (virtual boundaries are not painted).
    from rotr_data.canonical.store import read_map

    vmap = read_map(tiny / "canonical" / "maps" / log.meta.map_id)
    painted = {f"map/boundary_{m}" for side in ("left_marking", "right_marking")
               for m in vmap.lanes.column(side).to_pylist() if m != "virtual"}
    kinds = {e.id for e in msgs["/map"][0].entities}
    assert painted <= kinds and "map/boundary_virtual" not in kinds and "map/intersection" in kinds
    centre = next(e for e in msgs["/map"][0].entities if e.id == "map/centerline")
    assert len(centre.lines[0].points) == 2 * sum(len(c) - 1 for c in vmap.lanes.column("centerline").to_pylist())
    # /lights: every message's lanes are junction connections governed by a signal, in the observed state.
    from rotr_data.viz import lane_lights

    junction = {lid for lid, j in zip(vmap.lanes.column("lane_id").to_pylist(),
                                      vmap.lanes.column("is_intersection").to_pylist()) if j}
    for m in msgs["/lights"][:5]:
        t = m.entities[0].timestamp.seconds * 10**9 + m.entities[0].timestamp.nanos
        truth = lane_lights(log, vmap, t)
        for e in m.entities:
            lanes = dict((kv.key, kv.value) for kv in e.metadata)["lanes"].split(",")
            assert set(lanes) <= junction and all(truth[lid] == e.id.split("/", 1)[1] for lid in lanes)
