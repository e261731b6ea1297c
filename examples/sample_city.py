"""Build the sample city, look at an event, train a Gaussian model for 2 minutes, compare it to the baselines.

    python examples/sample_city.py [OUT]          # OUT: a work folder (default: ./sample_city)
    ROTR_EXAMPLE_QUICK=1 python examples/sample_city.py OUT   # CI: the tiny world, a few training steps
"""

# %% Where, and how big
from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import QUICK, rotr

out = Path(sys.argv[1] if len(sys.argv) > 1 else "sample_city").absolute()
data = out / "city"
recipe = "sample_world_tiny" if QUICK else "sample_world"

# %% Build the dataset: simulate the city, ingest its logs, cut events, split, normalize, rasterize into shards
rotr("rotr-data", "build", "--recipe", recipe, "--out", data, "-q")

# %% Look at one event: the scene and its 20 channels x 6 frames
from rotr_data.loaders import ShardSet

rows = ShardSet(data, "test")
event = rows.sample(0)
print(f"event {event['event_id']}: {event['object_class']} {event['maneuver']} at {event['intersection_id']}")
rotr("rotr-data", "show", data, event["event_id"], "-o", out / "event.png", "--grid", out / "event_grid.png")

# %% Train the paper's Gaussian model on the CPU recipe for 2 minutes (a few steps with ROTR_EXAMPLE_QUICK)
budget = (["--epochs", "1", "--max-batches", "3", "--size", "tiny"] if QUICK
          else ["--epochs", "100", "--max-seconds", "120"])
rotr("rotr-model", "train", data, "--model", "gaussian", "--preset", "cpu", *budget, "--out", out / "gaussian",
     "--quiet", "--overwrite")

# %% Evaluate it on the test split against the baselines (constant velocity, linear, the Rules of the road)
results = {}
for name, args in [("gaussian", ["--checkpoint", out / "gaussian" / "best.pt"]),
                   *[(b, ["--baseline", b]) for b in ("cv", "linear", "rules")]]:
    rotr("rotr-model", "eval", data, *args, "--out", out / f"eval_{name}", "--boot", "10", "--quiet", "--overwrite")
    results[name] = json.loads((out / f"eval_{name}" / "metrics.json").read_text())["metrics"]
print("method     L2 at 1 s / 2 s / 5 s (m)")
for name, m in results.items():
    print(f"{name:10s} {m['l2_1s']['value']:.2f} / {m['l2_2s']['value']:.2f} / {m['l2_5s']['value']:.2f}")
