"""Decode benchmark: generic ``mcap_ros2`` decoder vs rotr's vectorized CDR codec on the same MCAP.

Writes a bench file of ``--messages`` TrackedObjects messages (50 objects each, 1..4 classifications,
polygon footprints on 30 % of objects, string frame ids), reads the raw payloads once, then times

* generic: ``mcap_ros2.decoder.DecoderFactory`` on every payload (a sample of ``--generic-sample``
  messages when that is smaller, since it is slow), and
* rotr: :func:`rotr_data.ros2.cdr.decode_batch` + binding to :class:`ObjectsBatch` over all payloads,

checks every field of the sampled messages is identical, and prints msgs/s for both and the ratio.

    python bench/bench_decode.py --messages 2000
    python bench/bench_decode.py --smoke             # seconds: 20 messages of 5 objects
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import smoke
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory

from rotr_data.ros2 import autoware as aw
from rotr_data.ros2.cdr import decode_batch
from rotr_data.ros2.mcapio import scan_mcap
from rotr_data.ros2.synthetic import random_objects_frame
from rotr_data.ros2.writer import AutowareMcapWriter


def _compare(msg: object, batch: aw.ObjectsBatch, i: int) -> None:
    """Assert generic-decoded message ``msg`` equals message ``i`` of ``batch`` in every field."""
    f = batch.frame(i)
    assert msg.header.frame_id == f.frame_id
    assert msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec == f.stamp_ns
    assert len(msg.objects) == len(f)
    for k, o in enumerate(msg.objects):
        assert bytes(o.object_id.uuid) == f.uuid[k].tobytes()
        assert np.float32(o.existence_probability) == f.existence_prob[k]
        cl = o.classification
        a, b = f.class_offsets[k], f.class_offsets[k + 1]
        assert [c.label for c in cl] == [aw.AUTOWARE_LABELS.index(aw.AUTOWARE_LABELS[x]) for x in f.class_label[a:b]]
        assert np.array_equal(np.array([c.probability for c in cl], dtype=np.float32), f.class_prob[a:b])
        km = o.kinematics
        pw = km.pose_with_covariance
        assert np.array_equal([pw.pose.position.x, pw.pose.position.y, pw.pose.position.z], f.position[k])
        q = pw.pose.orientation
        assert np.array_equal([q.x, q.y, q.z, q.w], f.orientation[k])
        assert np.array_equal(np.array(pw.covariance).reshape(6, 6), f.pose_cov[k])
        assert km.orientation_availability == f.orientation_availability[k]
        for w, lin, ang in (
            (km.twist_with_covariance.twist, f.twist_linear, f.twist_angular),
            (km.acceleration_with_covariance.accel, f.accel_linear, f.accel_angular),
        ):
            assert np.array_equal([w.linear.x, w.linear.y, w.linear.z], lin[k])
            assert np.array_equal([w.angular.x, w.angular.y, w.angular.z], ang[k])
        assert np.array_equal(np.array(km.twist_with_covariance.covariance).reshape(6, 6), f.twist_cov[k])
        assert np.array_equal(np.array(km.acceleration_with_covariance.covariance).reshape(6, 6), f.accel_cov[k])
        assert bool(km.is_stationary) == bool(f.is_stationary[k])
        sh = o.shape
        assert sh.type == f.shape_type[k]
        pts = np.array([[p.x, p.y, p.z] for p in sh.footprint.points], dtype=np.float32).reshape(-1, 3)
        assert np.array_equal(pts, f.footprint[f.footprint_offsets[k] : f.footprint_offsets[k + 1]])
        assert np.array_equal([sh.dimensions.x, sh.dimensions.y, sh.dimensions.z], f.dimensions[k])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--messages", type=int, default=2000)
    ap.add_argument("--objects", type=int, default=50)
    ap.add_argument("--generic-sample", type=int, default=0, help="decode only this many with the generic decoder")
    ap.add_argument("--legacy", action="store_true", help="write the legacy autoware_auto_perception_msgs schemas")
    smoke.add_smoke(ap)
    args = ap.parse_args()
    if args.smoke:
        args.messages, args.objects = min(args.messages, 20), min(args.objects, 5)

    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        t0 = time.perf_counter()
        frame_ids = ["map", "map_frame", "base_link/odom"]
        with AutowareMcapWriter(path, legacy=args.legacy) as w:
            w.write_objects_batch([
                random_objects_frame(rng, 1_000_000_000 + i * 100_000_000, args.objects, max_classes=4,
                                     polygon_share=0.3, frame_id=frame_ids[i % 3])
                for i in range(args.messages)
            ])
        t_write = time.perf_counter() - t0
        scan = scan_mcap(path.read_bytes())
        ch = next(c for c in scan.channels.values() if "objects" in c.topic)
        sch = scan.schemas[ch.schema_id]
        payloads = [d for c, _, d in scan.messages if c == ch.id]
        print(f"file {path.stat().st_size / 1e6:.1f} MB, {len(payloads)} msgs x {args.objects} objects, "
              f"write (generate+encode+zstd) {t_write:.2f} s")

        # rotr first: the generic decoder leaves millions of live Python objects behind, whose GC
        # traversals would otherwise be billed to whatever runs after it. Median of 3 runs.
        codec = aw.make_codec("objects", sch.name, sch.data.decode())
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            parts = []
            for s in range(0, len(payloads), 512):
                lvl, good = decode_batch(codec.plan, payloads[s : s + 512])
                assert good.all()
                parts.append(codec.to_batch(lvl)[0])
            batch = aw.ObjectsBatch.concat(parts)
            times.append(time.perf_counter() - t0)
        t_fast = float(np.median(times))

        n_gen = args.generic_sample or len(payloads)
        schema = Schema(id=sch.id, name=sch.name, encoding=sch.encoding, data=sch.data)
        dec = DecoderFactory().decoder_for("cdr", schema)
        assert dec is not None
        t0 = time.perf_counter()
        generic = [dec(p) for p in payloads[:n_gen]]
        t_gen = time.perf_counter() - t0

        for i, m in enumerate(generic):
            _compare(m, batch, i)
        g_rate, f_rate = n_gen / t_gen, len(payloads) / t_fast
        print(f"generic mcap_ros2: {g_rate:10.0f} msgs/s ({n_gen} msgs in {t_gen:.2f} s)")
        print(f"rotr vectorized:   {f_rate:10.0f} msgs/s ({len(payloads)} msgs in {t_fast:.3f} s)")
        print(f"ratio {f_rate / g_rate:.1f}x; values identical on {n_gen} messages (all fields)")


if __name__ == "__main__":
    main()
