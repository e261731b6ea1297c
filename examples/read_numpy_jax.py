"""Read the shards without torch: numpy batches (and JAX arrays when JAX is installed).

    python examples/read_numpy_jax.py DATASET

DATASET: a rasterized dataset folder or URI (``examples/sample_city.py`` builds one).
"""

# %% Numpy batches: the compact keys plus the dense (B, T, 20, H, W) float32 tensor
from __future__ import annotations

import sys

import numpy as np

from rotr_data.loaders import ShardSet, iter_batches

dataset = sys.argv[1]
for batch in iter_batches(dataset, "train", batch_size=8, shuffle=True, seed=0):
    print({k: v.shape for k, v in batch.items() if isinstance(v, np.ndarray)})
    break

# %% Row by row: one compact sample, densified on demand
from rotr_data.loaders import collate_numpy, densify_numpy

rows = ShardSet(dataset, "val")
sample = rows.sample(0)
dense = densify_numpy(collate_numpy([sample]))
print(f"val row 0: {sample['event_id']}, dense {dense.shape}, target at +{len(sample['future_xy'])} steps: "
      f"{sample['future_xy'][-1]} m")

# %% JAX: the same batches as device arrays (skipped when JAX is not installed)
try:
    import jax.numpy as jnp
except ImportError:
    print("jax is not installed: numpy only")
else:
    x = jnp.asarray(batch["dense"])
    y = jnp.asarray(batch["future_xy"])
    reach_m = float(jnp.linalg.norm(y[:, -1], axis=-1).mean())
    print(f"jax: dense {x.shape} on {x.devices()}, mean displacement at the last step {reach_m:.2f} m")
