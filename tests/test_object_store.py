"""Builds whose inputs and output are s3:// URIs, against a local S3 server (moto's, started and stopped here):
the published dataset equals a local build byte for byte, manifest.json is written last, a rerun uploads only
what changed and deletes what the build no longer has, a wiped staging folder is refilled from the bucket (the
split registry with it, so intersections keep their splits), and
shards are read from the bucket with range reads."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.fs as pafs
import pytest
from test_build import tree_bytes

from rotr_data import storage
from rotr_data.canonical.io import read_json
from rotr_data.sampleworld.generate import SampleWorldConfig, generate_sample_world
from rotr_data.shards import Shard, ShardRef

moto_server = pytest.importorskip("moto.server", reason="moto[server] (a test dependency) is not installed")

# 5 min of six egos: about 30 events (19 in train), enough for several shards and batches; ~4 s to build.
RAW = dict(seed=0, duration_s=360.0, helsinki=False, generated_networks=1, generated_iterations=(25, 25),
           egos_per_network=6, warmup_s=60.0)
BUCKET = "rotr-test"


@pytest.fixture(scope="module")
def s3(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    logging.getLogger("werkzeug").setLevel(logging.ERROR)  # one line per HTTP request otherwise
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    env = {"AWS_ENDPOINT_URL": f"http://{host}:{port}", "AWS_ACCESS_KEY_ID": "test", "AWS_SECRET_ACCESS_KEY": "test",
           "AWS_DEFAULT_REGION": "us-east-1", "AWS_EC2_METADATA_DISABLED": "true",
           "ROTR_STAGE_DIR": str(tmp_path_factory.mktemp("stage"))}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    fs = pafs.S3FileSystem(endpoint_override=f"http://{host}:{port}", access_key="test", secret_key="test",
                           region="us-east-1", allow_bucket_creation=True)
    fs.create_dir(BUCKET)
    try:
        yield fs, env
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        server.stop()


@pytest.fixture(scope="module")
def raw_logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    out = tmp_path_factory.mktemp("raw")
    generate_sample_world(out, SampleWorldConfig(**RAW), workers=1, progress=False)
    return sorted((out / "logs").glob("*.mcap"))


def _run(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "rotr_data", *args], capture_output=True, text=True, timeout=600,
                          env={**os.environ, **env})


def _build(inputs: list[str], out: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    res = _run(["build", *inputs, "--out", out, "-q", "-j", "1", "--val-fraction", "0.2"], env)
    assert res.returncode == 0, res.stderr[-3000:]
    return res


def _remote_tree(fs: pafs.FileSystem, prefix: str) -> dict[str, bytes]:
    infos = fs.get_file_info(pafs.FileSelector(prefix, recursive=True))
    out = {}
    for f in infos:
        if f.type == pafs.FileType.File:
            with fs.open_input_stream(f.path) as fh:
                out[f.path[len(prefix) + 1:]] = fh.read()
    return out


def _data_files(tree: dict[str, bytes]) -> dict[str, bytes]:
    """Files whose bytes a build must reproduce (run.json holds timings; the README and report name folders)."""
    return {k: v for k, v in tree.items() if not k.startswith(("run.json", "raw/"))}


@pytest.fixture(scope="module")
def local_build(raw_logs: list[Path], s3, tmp_path_factory: pytest.TempPathFactory) -> Path:  # type: ignore[no-untyped-def]
    out = tmp_path_factory.mktemp("local") / "ds"
    _build([str(p) for p in raw_logs], str(out), s3[1])
    return out


@pytest.fixture(scope="module")
def published(raw_logs: list[Path], s3, local_build: Path) -> str:  # type: ignore[no-untyped-def]
    _fs, env = s3
    uri = f"s3://{BUCKET}/datasets/ds"
    res = _build([str(p) for p in raw_logs], uri, env)
    assert f"published s3://{BUCKET}/datasets/ds" in res.stdout
    return uri


def test_s3_output_equals_local_build(published: str, local_build: Path, s3) -> None:  # type: ignore[no-untyped-def]
    fs, _env = s3
    remote = _remote_tree(fs, f"{BUCKET}/datasets/ds")
    local = {k: v for k, v in tree_bytes(local_build).items() if not k.startswith((".rotr", ".journal"))}
    assert "manifest.json" in remote and any(k.startswith("shards/") for k in remote)
    assert not any(k.startswith((".journal", ".rotr")) for k in remote), "lock/journal/staging records published"
    assert sorted(_data_files(remote)) == sorted(_data_files(local))
    diff = [k for k in _data_files(local) if remote[k] != local[k]]
    # Inputs are the same local files, so even manifest.json (input paths, hashes) is identical.
    assert not diff, f"published objects differ from the local build: {diff[:5]}"


def test_s3_inputs_are_fetched_and_named_by_uri(raw_logs: list[Path], s3, local_build: Path) -> None:  # type: ignore[no-untyped-def]
    fs, env = s3
    for p in raw_logs:
        with fs.open_output_stream(f"{BUCKET}/raw/{p.name}") as fh:
            fh.write(p.read_bytes())
    uri = f"s3://{BUCKET}/datasets/from-s3"
    _build([f"s3://{BUCKET}/raw/"], uri, env)
    m = read_json(storage.staging_dir(uri, "out") / "manifest.json")
    assert [x["path"] for x in m["inputs"]] == [f"s3://{BUCKET}/raw/{p.name}" for p in raw_logs]
    lm = read_json(local_build / "manifest.json")
    assert [x["sha256"] for x in m["inputs"]] == [x["sha256"] for x in lm["inputs"]]
    remote = _remote_tree(fs, f"{BUCKET}/datasets/from-s3")
    local = tree_bytes(local_build)
    shards = [k for k in local if k.startswith("shards/")]
    assert shards and all(remote[k] == local[k] for k in shards), "shards built from s3 inputs differ"
    # A second run downloads nothing: every object's size and mtime match the staged copy.
    got = storage.fetch(f"s3://{BUCKET}/raw/")
    assert (got.fetched, got.skipped) == (0, len(raw_logs))


def test_rerun_uploads_changes_only_and_deletes_stale(published: str, raw_logs: list[Path], s3) -> None:  # type: ignore[no-untyped-def]
    fs, env = s3
    with fs.open_output_stream(f"{BUCKET}/datasets/ds/shards/train/stale-99999.arrow") as fh:
        fh.write(b"left over from an older build")
    res = _build([str(p) for p in raw_logs], published, env)
    line = next(x for x in res.stdout.splitlines() if x.startswith("published"))
    uploaded = int(line.split(": ")[1].split(" object")[0])
    assert "1 stale deleted" in line
    # manifest.json always; run.json (timings) and the report change too; the shards and tables do not.
    assert 1 <= uploaded <= 6, line
    assert fs.get_file_info(f"{BUCKET}/datasets/ds/shards/train/stale-99999.arrow").type == pafs.FileType.NotFound


def test_wiped_staging_is_refilled_from_the_bucket(published: str, raw_logs: list[Path], s3) -> None:  # type: ignore[no-untyped-def]
    fs, env = s3
    before = _data_files(_remote_tree(fs, f"{BUCKET}/datasets/ds"))
    staging = storage.staging_dir(published, "out")
    shutil.rmtree(staging)
    pulled = storage.pull(published, staging)
    assert pulled == len(_remote_tree(fs, f"{BUCKET}/datasets/ds"))
    assert (staging / "splits").is_dir(), "the split registry must come back with the dataset"
    shutil.rmtree(staging)
    _build([str(p) for p in raw_logs], published, env)
    after = _data_files(_remote_tree(fs, f"{BUCKET}/datasets/ds"))
    # The journal stays on the machine that built it, so here the split runs again, against the pulled registry:
    # the same assignment, and a report (and its manifest entry) that counts the registry entries it reused.
    report = json.loads(after["splits/report.json"])
    assert report["reused_registry_entries"] > 0
    for k in ("splits/report.json", "manifest.json"):
        before.pop(k), after.pop(k)
    assert after == before


def test_manifest_is_published_last(tmp_path: Path, s3, monkeypatch: pytest.MonkeyPatch) -> None:  # type: ignore[no-untyped-def]
    for rel in ("manifest.json", "a.parquet", "shards/train/train-00000.arrow", ".journal/x.json", ".rotr.lock"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_bytes(rel.encode())
    order: list[str] = []
    real = storage._put

    def spy(fs, local, remote, uri):  # type: ignore[no-untyped-def]
        order.append(Path(local).relative_to(tmp_path).as_posix())
        return real(fs, local, remote, uri)

    monkeypatch.setattr(storage, "_put", spy)
    res = storage.publish(tmp_path, f"s3://{BUCKET}/order")
    assert order[-1] == "manifest.json" and sorted(order) == ["a.parquet", "manifest.json",
                                                            "shards/train/train-00000.arrow"]
    assert res.uploaded == 3
    order.clear()
    (tmp_path / "manifest.json").write_bytes(b"new")
    res = storage.publish(tmp_path, f"s3://{BUCKET}/order")
    assert order == ["manifest.json"] and res.unchanged == 2


def test_shards_are_read_with_range_reads(published: str, local_build: Path, s3) -> None:  # type: ignore[no-untyped-def]
    from rotr_data.loaders import ShardSet

    fs, _env = s3
    local = ShardSet(local_build, "train")
    remote = ShardSet(published, "train", verify=True)
    assert len(remote) == len(local) > 0
    for i in (0, len(local) - 1):
        a, b = local.sample(i), remote.sample(i)
        assert a.keys() == b.keys()
        for k in a:
            assert np.array_equal(np.asarray(a[k]), np.asarray(b[k])), k
    # A shard of many small record batches: one row costs the footer and one batch, not the object.
    table = pa.concat_tables([pa.ipc.open_file(pa.memory_map(str(r.path))).read_all() for r in local.refs])
    assert table.num_rows >= 6
    sink = pa.BufferOutputStream()
    with pa.ipc.new_file(sink, table.schema) as w:
        w.write_table(table, max_chunksize=2)
    blob = sink.getvalue().to_pybytes()
    with fs.open_output_stream(f"{BUCKET}/small-batches.arrow") as fh:
        fh.write(blob)
    uri = f"s3://{BUCKET}/small-batches.arrow"
    sh = Shard(ShardRef(uri, hashlib.sha256(blob).hexdigest(), table.num_rows), local.info.columns, verify=False)
    assert sh.file is not None and len(sh.batches) >= 3
    row = table.num_rows - 1
    b, i = sh.locate(row)
    v = sh.views(b)
    assert v["event_id"][i] == table.column("event_id")[row].as_py()
    assert sh.file.bytes_read < 0.6 * len(blob), (sh.file.bytes_read, len(blob))
    # A wrong row count in the manifest is a named error, not a misread row.
    with pytest.raises(Exception, match=r"record batches|rows"):
        Shard(ShardRef(uri, "", table.num_rows + 50), local.info.columns, verify=False)


def test_bad_uris_are_one_error_line(s3, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    _fs, env = s3
    res = _run(["build", "--out", "ftp://host/x"], env)
    assert res.returncode == 2 and "unsupported URI scheme" in res.stderr and "Traceback" not in res.stderr
    res = _run(["build", f"s3://{BUCKET}/no-such-prefix/", "--out", str(tmp_path / "o"), "-q"], env)
    assert res.returncode != 0 and "error:" in res.stderr and "no such object or prefix" in res.stderr
    assert "Traceback" not in res.stderr
    res = _run(["build", "s3://no-such-bucket-x/raw/", "--out", str(tmp_path / "o2"), "-q"], env)
    assert res.returncode != 0 and "error:" in res.stderr and "Traceback" not in res.stderr, res.stderr[-2000:]
