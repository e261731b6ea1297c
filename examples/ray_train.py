"""Train the Gaussian model with Ray Train's TorchTrainer, two workers, on shards read by Ray Data.

    python examples/ray_train.py DATASET [--steps 20] [--workers 2]

DATASET: a rasterized dataset folder or URI (``examples/sample_city.py`` builds one). Each worker reads its
share of the train split through ``rotr_data.ray.read_shards`` and ``iter_torch_batches`` (the compact
batches of the torch loader) and takes the training step of ``rotr-model train``
(``rotr_model.train.batch_loss``) under DistributedDataParallel (gloo on CPU). Needs ``rotr[ray]``
(``ray[data,train]``) and torch.
"""

# %% Arguments
from __future__ import annotations

import argparse
import os
import tempfile

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("dataset")
parser.add_argument("--steps", type=int, default=int(os.environ.get("ROTR_EXAMPLE_STEPS", "20")),
                    help="training steps per worker (env ROTR_EXAMPLE_STEPS)")
parser.add_argument("--workers", type=int, default=2)
parser.add_argument("--batch-size", type=int, default=8)
args = parser.parse_args()

# %% A local Ray instance (or RAY_ADDRESS's cluster) and the train split as a Ray dataset
import ray
import ray.train
import torch
from ray.train import ScalingConfig
from ray.train.torch import TorchTrainer, prepare_model

from rotr_data.ray import iter_torch_batches, read_shards

ray.init(num_cpus=None if os.environ.get("RAY_ADDRESS") else 2, include_dashboard=False)
train_ds = read_shards(args.dataset, "train")
print(f"train split: {train_ds.count()} events")


# %% The per-worker loop: rotr-model train's loss on DDP
def train_loop(config: dict) -> None:
    from rotr_model.data import open_dataset
    from rotr_model.models import ModelConfig, RotrModel
    from rotr_model.train import batch_loss

    torch.manual_seed(0)
    torch.set_num_threads(1)
    source = open_dataset(config["dataset"])
    model = RotrModel(ModelConfig.from_dataset(source.info, size="tiny", head="gaussian"))
    ddp = prepare_model(model)  # DistributedDataParallel over the workers
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    shard = ray.train.get_dataset_shard("train")
    step, losses = 0, []
    while step < config["steps"]:
        for batch in iter_torch_batches(shard, source.info, batch_size=config["batch_size"], drop_last=True):
            loss, _, _ = batch_loss(model, source, batch, torch.device("cpu"), forward=ddp)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
            step += 1
            if step >= config["steps"]:
                break
    metrics = {"steps": step, "first_loss": losses[0], "last_loss": losses[-1]}
    if ray.train.get_context().get_world_rank() == 0:  # Ray Train keeps rank 0's checkpoint and its metrics
        with tempfile.TemporaryDirectory() as d:
            torch.save({"model_config": model.cfg.to_json(), "state_dict": model.state_dict()},
                       os.path.join(d, "model.pt"))
            ray.train.report(metrics, checkpoint=ray.train.Checkpoint.from_directory(d))
    else:
        ray.train.report(metrics)


# %% Two workers of half a CPU each, so Ray Data's read tasks keep a CPU on a 2-CPU instance
with tempfile.TemporaryDirectory() as storage:
    trainer = TorchTrainer(
        train_loop,
        train_loop_config={"dataset": args.dataset, "steps": args.steps, "batch_size": args.batch_size},
        scaling_config=ScalingConfig(num_workers=args.workers, resources_per_worker={"CPU": 0.5}),
        run_config=ray.train.RunConfig(storage_path=storage, name="rotr_gaussian"),
        datasets={"train": train_ds},
    )
    result = trainer.fit()
    print(f"checkpoint: {result.checkpoint.path}/model.pt")
print(f"trained {result.metrics['steps']} steps per worker: loss {result.metrics['first_loss']:.3f} -> "
      f"{result.metrics['last_loss']:.3f}")
ray.shutdown()
