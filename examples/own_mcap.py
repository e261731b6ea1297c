"""Ingest your own MCAP bag: here one made by the sample-world tooling (an Autoware-style ROS 2 recording).

    python examples/own_mcap.py [OUT] [BAG.mcap]   # without BAG: a short sample-world drive is recorded first

A bag needs the Autoware topics (objects, traffic lights, the ego's odometry) and its map: a Lanelet2 map
next to it or ``--map`` (the README's Sources section).
"""

# %% A bag to ingest
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import QUICK, rotr

out = Path(sys.argv[1] if len(sys.argv) > 1 else "own_mcap").absolute()
if len(sys.argv) > 2:
    bag = Path(sys.argv[2]).absolute()
else:  # one generated network, one ego: a few minutes of driving recorded as MCAP
    rotr("rotr-data", "sample-world", out / "raw", "--duration", "3m" if QUICK else "10m", "--networks", "1",
         "--egos", "1", "--no-helsinki")
    bag = sorted((out / "raw" / "logs").glob("*.mcap"))[0]
print(f"bag: {bag} ({bag.stat().st_size / 1e6:.1f} MB)")

# %% What the bag holds (topics and message counts), read with the mcap library
from mcap.reader import make_reader

with open(bag, "rb") as fh:
    summary = make_reader(fh).get_summary()
for ch in summary.channels.values():
    print(f"  {ch.topic:60s} {summary.statistics.channel_message_counts.get(ch.id, 0):6d} messages")

# %% Ingest it alone (canonical tables), then the whole build: events, split, rasters
rotr("rotr-data", "ingest", "autoware-mcap", bag, "--out", out / "canonical", "-q")
rotr("rotr-data", "build", bag, "--out", out / "dataset", "-q", "--val-fraction", "0.2")

# %% The events it gave
from rotr_data.shards import read_dataset_info

info = read_dataset_info(out / "dataset")
print("events per split:", info.split_sizes)
