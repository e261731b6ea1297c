"""Every script in examples/ runs to the end on the tiny world (ROTR_EXAMPLE_QUICK=1), so none rots."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _run(name: str, *args: object) -> str:
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}  # a local Ray instance, never a cluster
    env.update({"ROTR_EXAMPLE_QUICK": "1", "ROTR_EXAMPLE_STEPS": "3"})
    res = subprocess.run([sys.executable, str(EXAMPLES / name), *map(str, args)], capture_output=True, text=True,
                         env=env, timeout=900)
    assert res.returncode == 0, f"{name}: {res.stdout[-2000:]}\n{res.stderr[-3000:]}"
    return res.stdout


def test_every_example_is_tested() -> None:
    tested = {"sample_city.py", "own_mcap.py", "read_numpy_jax.py", "ray_train.py", "ray_s3.py"}
    assert {p.name for p in EXAMPLES.glob("*.py") if not p.name.startswith("_")} == tested


def test_sample_city(tmp_path: Path) -> None:
    out = _run("sample_city.py", tmp_path)
    assert "L2 at 1 s" in out and "rules" in out and (tmp_path / "event.png").is_file()


def test_own_mcap(tmp_path: Path) -> None:
    out = _run("own_mcap.py", tmp_path)
    assert "events per split" in out and (tmp_path / "dataset" / "manifest.json").is_file()


def test_read_numpy_jax(tiny_world: Path) -> None:
    assert "'dense': (8, 6, 20, 128, 128)" in _run("read_numpy_jax.py", tiny_world)


def test_ray_train(tiny_world: Path) -> None:
    pytest.importorskip("ray.train")
    assert "trained 3 steps per worker" in _run("ray_train.py", tiny_world, "--steps", "3")


def test_ray_s3() -> None:
    pytest.importorskip("moto.server")
    pytest.importorskip("ray.data")
    assert "one per shard record batch" in _run("ray_s3.py")
