"""Build a dataset on a Ray cluster straight into S3, then read its shards in place with Ray Data.

    python examples/ray_s3.py [s3://BUCKET/PREFIX]

With a URI, the AWS settings of the environment are used (AWS_ENDPOINT_URL, AWS_ACCESS_KEY_ID, ...; any
S3-compatible store). Without one, a local S3 server (moto, ``pip install 'moto[server]'``) stands in for the
bucket. ``RAY_ADDRESS=HOST:6379`` joins a running cluster (every node with rotr installed); otherwise a local
Ray instance runs the build's tasks. ROTR_EXAMPLE_QUICK=1: the tiny sample world.
"""

# %% The bucket: yours, or a local S3 server
from __future__ import annotations

import logging
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import QUICK, rotr

if len(sys.argv) > 1:
    uri = sys.argv[1].rstrip("/")
else:
    import pyarrow.fs as pafs
    from moto.server import ThreadedMotoServer

    logging.getLogger("werkzeug").setLevel(logging.ERROR)
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    os.environ.update({"AWS_ENDPOINT_URL": f"http://{host}:{port}", "AWS_ACCESS_KEY_ID": "example",
                       "AWS_SECRET_ACCESS_KEY": "example", "AWS_DEFAULT_REGION": "us-east-1",
                       "AWS_EC2_METADATA_DISABLED": "true",
                       # the build's local staging copy: a fresh folder for a bucket that lives only this run
                       "ROTR_STAGE_DIR": tempfile.mkdtemp(prefix="rotr_stage_")})
    pafs.S3FileSystem(endpoint_override=f"http://{host}:{port}", allow_bucket_creation=True).create_dir("rotr")
    uri = "s3://rotr/datasets/city"
print(f"dataset: {uri}")

# %% Build on Ray: every stage's partition tasks run as Ray tasks; the result is published to the bucket
ray_args = ["--ray-address", os.environ["RAY_ADDRESS"]] if os.environ.get("RAY_ADDRESS") else ["-j", "2"]
rotr("rotr-data", "build", "--recipe", "sample_world_tiny" if QUICK else "sample_world", "--out", uri,
     "--executor", "ray", *ray_args, "-q")

# %% Read the train shards from the bucket with Ray Data (range reads, nothing downloaded first)
import ray

from rotr_data.ray import iter_torch_batches, read_shards

ray.init(address=os.environ.get("RAY_ADDRESS") or None, num_cpus=None if os.environ.get("RAY_ADDRESS") else 2,
         include_dashboard=False, log_to_driver=False)
ds = read_shards(uri, "train")
print(f"{ds.count()} train events in {ds.materialize().num_blocks()} blocks (one per shard record batch)")
batch = next(iter(iter_torch_batches(ds, uri, batch_size=8)))
print({k: tuple(v.shape) for k, v in batch.items() if hasattr(v, "shape")})
ray.shutdown()
