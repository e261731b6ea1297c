"""The README's "Bad inputs tried" table: each bad input through the CLI, with its exit status and first line.

    python bench/bad_inputs.py DATASET WORKDIR   # DATASET: a built tiny dataset (rotr-data build --recipe
                                                 # sample_world_tiny --out DATASET); WORKDIR is overwritten

Prints a markdown table (bad input | exit | first ``error:``/``warning:`` line, or the last output line).
"""
# ruff: noqa: E401, E402, E501, E701, E702, I001
import json, shutil, struct, subprocess, sys
from pathlib import Path
import numpy as np, pyarrow as pa, pyarrow.parquet as pq

T = Path(sys.argv[1]).resolve(); W = Path(sys.argv[2]).resolve(); shutil.rmtree(W, ignore_errors=True); W.mkdir(parents=True)
rows = []
def run(label, args, cwd=W):
    r = subprocess.run(args, capture_output=True, text=True, cwd=cwd)
    lines = [l for l in r.stderr.splitlines() if l.startswith(("error:", "warning:"))]
    first = lines[0] if lines else (r.stdout.strip().splitlines() or [""])[-1]
    first = first.replace(str(W) + "/", "")
    rows.append((label, r.returncode, first if len(first) <= 230 else first[:229] + '…'))
def rd(*a): return ["rotr-data", *a]
def rm(*a): return ["rotr-model", *a]
OSM = sorted((T / "raw").rglob("*.osm"))[0]
mcap = sorted((T / "raw/logs").glob("*.mcap"))[0]; data = mcap.read_bytes()
def recs(d):
    o = 8
    while o + 9 <= len(d):
        op, ln = struct.unpack_from("<BQ", d, o); yield o, op, ln
        if op == 2: return
        o += 9 + ln
(W / "three.mcap").write_bytes(b"\x89MC"); run("3-byte .mcap", rd("ingest", "autoware-mcap", "three.mcap", "-o", "o1", "-q"))
att0 = next(o for o, op, _ in recs(data) if op == 9)
(W / "cut.mcap").write_bytes(data[: att0 // 2]); run("MCAP cut half-way through its messages", rd("ingest", "autoware-mcap", "cut.mcap", "-o", "o2", "-q"))
run("same, `--allow-partial`", rd("ingest", "autoware-mcap", "cut.mcap", "-o", "o3", "-q", "--allow-partial"))
att = next(o for o, op, _ in recs(data) if op == 9)
(W / "cutmap.mcap").write_bytes(data[: att + 2000]); run("MCAP cut inside its attached map, `--allow-partial`", rd("ingest", "autoware-mcap", "cutmap.mcap", "-o", "o4", "-q", "--allow-partial"))
# flipped byte in an uncompressed chunk
from mcap.writer import Writer, CompressionType
from rotr_data.ros2.mcapio import scan_mcap
sc = scan_mcap(data)
for comp, name in ((CompressionType.NONE, "plain.mcap"), (CompressionType.LZ4, "lz4.mcap")):
    with open(W / name, "wb") as fh:
        w = Writer(fh, compression=comp, chunk_size=64 << 10); w.start("ros2", "t")
        ids = {s.id: w.register_schema(s.name, s.encoding, s.data) for s in sc.schemas.values()}
        cids = {c.id: w.register_channel(c.topic, c.message_encoding, ids[c.schema_id]) for c in sc.channels.values()}
        for c, t, d in sc.messages: w.add_message(cids[c], t, d, t)
        w.finish()
pl = bytearray((W / "plain.mcap").read_bytes()); o, _, ln = next(r for r in recs(bytes(pl)) if r[1] == 6); pl[o + 9 + ln - 10] ^= 0x40
(W / "flip.mcap").write_bytes(bytes(pl)); run("one flipped bit in an uncompressed chunk", rd("ingest", "autoware-mcap", "flip.mcap", "--map", str(OSM), "-o", "o5", "-q"))
run("lz4-compressed chunks", rd("ingest", "autoware-mcap", "lz4.mcap", "--map", str(OSM), "-o", "o6", "-q"))
for label, text in (("recipe `interpolate: 'no'`", "events:\n  interpolate: 'no'\n"), ("recipe `radius_m: true`", "events:\n  radius_m: true\n"),
                    ("recipe `max_gap_s: -1`", "events:\n  max_gap_s: -1\n"), ("recipe `seed: 'abc'`", "split:\n  seed: 'abc'\n"),
                    ("recipe `test_intersections: \"m/1\"`", "split:\n  test_intersections: \"m/1\"\n"), ("recipe misspelt key `histroy_s`", "events:\n  histroy_s: 2\n")):
    p = W / "r.yaml"; p.write_text("recipe_version: 1\nname: r\nlicence: x\n" + text)
    run(label, rd("build", "--recipe", str(p), "--out", "o7", str(T / "raw/logs")))
osm = OSM.read_text()
(W / "lat.osm").write_text(osm.replace(' lat="', ' lat="x', 1)); run("OSM node `lat=\"x10.0…\"` (not a number)", rd("ingest", "lanelet2", "lat.osm", "-o", "o8", "-q"))
(W / "enc.osm").write_text(osm.replace("encoding='UTF-8'", "encoding='TTF-8'", 1)); run("OSM declaring `encoding='TTF-8'`", rd("ingest", "lanelet2", "enc.osm", "-o", "o9", "-q"))
# dataset-level
D = W / "ds"; shutil.copytree(T, D, ignore=shutil.ignore_patterns("raw"))
e = pq.read_table(D / "events.parquet"); pq.write_table(e.rename_columns([c if c != "split" else "splitt" for c in e.column_names]).replace_schema_metadata(e.schema.metadata), W / "ev.parquet")
shutil.copy(D / "events.parquet", W / "ev_ok.parquet"); shutil.copy(W / "ev.parquet", D / "events.parquet")
run("events.parquet with a renamed column", rd("check", str(D))); shutil.copy(W / "ev_ok.parquet", D / "events.parquet")
m = json.loads((D / "manifest.json").read_text()); sh = D / m["stages"]["rasterize"]["shards"]["train"][0]["path"]
b = bytearray(sh.read_bytes()); b[len(b) // 2] ^= 1; sh.write_bytes(bytes(b))
run("shard with one flipped bit", rm("eval", str(D), "--baseline", "linear", "--split", "train", "--out", str(W / "e0"), "--quiet"))
shutil.copy(T / m["stages"]["rasterize"]["shards"]["train"][0]["path"], sh)
m2 = json.loads(json.dumps(m)); m2["stages"]["normalize"]["config"]["align"] = "heading"; (D / "manifest.json").write_text(json.dumps(m2))
run("scales computed in another raster frame", rm("eval", str(D), "--baseline", "linear", "--out", str(W / "e1"), "--quiet"))
(D / "manifest.json").write_text(json.dumps(m))
subprocess.run(rm("eval", str(D), "--baseline", "linear", "--split", "train", "--out", str(W / "base"), "--quiet", "--boot", "20"), capture_output=True)
g = pq.read_table(W / "base/predictions.parquet")
def pe(label, t, *extra):
    pq.write_table(t, W / "p.parquet"); run(label, rm("eval", str(D), "--predictions", str(W / "p.parquet"), "--split", "train", "--out", str(W / "pe"), "--quiet", "--boot", "20", *extra))
pe("predictions with negative probabilities", g.set_column(2, "prob", pa.array(np.full(g.num_rows, -1.0), pa.float32())))
d1 = g.slice(0, 1); d1 = d1.set_column(4, "x", pa.array([d1.column("x")[0].as_py() + 50]))
pe("predictions with a conflicting duplicate row", pa.concat_tables([g, d1]))
xs = g.column("x").to_pylist(); xs[3] = float("nan"); pe("predictions with a NaN coordinate", g.set_column(4, "x", pa.array(xs)))
first = g.column("event_id")[0].as_py(); miss = g.filter(pa.array([e != first for e in g.column("event_id").to_pylist()]))
pe("predictions missing one event", miss); pe("same, `--allow-missing`", miss, "--allow-missing")
print("| bad input | exit | first `error:`/`warning:` line (or last output line) |\n|---|---|---|")
for label, rc, line in rows:
    print(f"| {label} | {rc} | {line.replace('|', '/')} |")
