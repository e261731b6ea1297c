"""The traffic-light signal reaches the model: the state governing the target's own path is readable from D.

Builds a 30 min sample world and, for every event with a ``tl_state`` at its own signalized intersection ahead
(``bench/bench_light.py``), reads the t0 light colour of D along the target's true path through the junction
(``rotr_data.raster.spec.light_probe_path`` / ``light_along_path``). At least 95 % must equal tl_state.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from rotr_data.raster.spec import LIGHT_CODES, RasterConfig, light_along_path, light_probe_path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
import bench_light  # noqa: E402


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("light")
    recipe = yaml.safe_load((ROOT / "pipelines" / "sample_world.yaml").read_text())
    recipe["name"] = "sample_world_light_test"
    recipe["sample_world"]["duration_s"] = 1800
    (out / "recipe.yaml").write_text(yaml.safe_dump(recipe, sort_keys=False))
    subprocess.run([sys.executable, "-m", "rotr_data", "build", "--recipe", str(out / "recipe.yaml"), "--out",
                    str(out / "ds"), "-j", "2", "-q"], check=True, capture_output=True)
    return out / "ds"


def test_tl_state_readable_along_the_path(world: Path) -> None:
    pairs = [p for split in ("train", "val", "test") for p in bench_light.from_shards(world, split)]
    assert len(pairs) >= 60, f"too few events with a light to judge: {len(pairs)}"
    states = {s for s, _ in pairs}
    assert {"go", "stop"} <= states
    share = np.mean([a == b for a, b in pairs])
    per = {s: np.mean([a == b for a, b in pairs if a == s]) for s in states}
    assert share >= 0.95, (share, per)
    for s in ("go", "stop"):  # neither colour may win by painting over the other
        assert per[s] >= 0.9, per


def test_old_encoding_hides_green(world: Path) -> None:
    """Control: the same reading on the lane polygons painted most-restrictive-on-top (the encoding before the
    strips) loses green, so the test above can fail."""
    pairs = [p for split in ("train", "val", "test") for p in bench_light.from_render(
        world, split, {"light_mask": "lane", "light_order": "restrictive_on_top"})]
    go = [b for a, b in pairs if a == "go"]
    assert np.mean([b == "go" for b in go]) < 0.95


def test_probe_and_reading_rules() -> None:
    codes = np.zeros((128, 128), np.uint8)
    # a stop strip across the path at x in [5, 7] m, then the own green connection from x = 8 m
    res = 50 / 128
    c = lambda x: int(np.floor((x + 25) / res))  # noqa: E731
    codes[60:68, c(5):c(7)] = LIGHT_CODES.index("stop")
    codes[60:68, c(8):c(20)] = LIGHT_CODES.index("go")
    path = light_probe_path(np.array([[10.0, 0.0], [20.0, 0.0]]), np.array([True, True]), np.array([10.0, 0.0]))
    assert light_along_path(codes, path, 50.0, rule="first") == LIGHT_CODES.index("stop")
    assert light_along_path(codes, path, 50.0, rule="majority") == LIGHT_CODES.index("go")
    # a stationary target looks along its box axis, 25 m
    p = light_probe_path(np.zeros((5, 2)), np.ones(5, bool), np.zeros(2), np.array([1.0, 0.0]))
    assert p.tolist() == [[0.0, 0.0], [25.0, 0.0]]
    assert light_along_path(codes, p, 50.0) == LIGHT_CODES.index("stop")
    assert light_along_path(np.zeros_like(codes), p, 50.0) == 0


def test_config_validation() -> None:
    from rotr_data.errors import ConfigError

    assert RasterConfig().light_mask == "strip" and RasterConfig().light_order == "permissive_on_top"
    for kw in ({"light_mask": "x"}, {"light_strip_m": 0}, {"light_order": "x"}, {"light_entry_m": -1}):
        with pytest.raises(ConfigError, match=r"rasterize\.light"):
            RasterConfig(**kw)
