"""Executors: the factory, the Ray executor's order, errors and progress, and local vs Ray builds byte for byte.

Ray is started once for the module (a local instance with 2 CPUs) and shut down after it.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest
from test_build import tiny_build, tree_bytes

from rotr_data.canonical.io import read_json
from rotr_data.config import load_recipe
from rotr_data.errors import ConfigError, InputError
from rotr_data.executor import LocalProcessExecutor, RayExecutor, make_executor

ray = pytest.importorskip("ray", reason="ray is in the test extra: pip install -e '.[test]'")


@pytest.fixture(scope="module")
def ray_session():  # type: ignore[no-untyped-def]
    # The helpers below live in this test module, which Ray workers cannot import: ship them by value.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield ray
    finally:
        ray.shutdown()
        ray.cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


def _slow_square(x: int) -> int:
    time.sleep(0.05 * (5 - x % 5))  # later tasks finish first
    return x * x


def _fail_on_three(x: int) -> int:
    if x == 3:
        raise InputError(f"record {x}: bad input")
    return x


def _pid(x: int) -> int:
    import os

    time.sleep(0.05)
    return os.getpid()


def test_persistent_local_pool_keeps_its_workers_until_closed() -> None:
    """A persistent pool serves every call with the same worker processes (a build's stages share them);
    a plain one starts new workers per call."""
    ex = LocalProcessExecutor(2, quiet=True, persistent=True)
    try:
        first, second = ex.map(_pid, range(6), desc="a"), ex.map(_pid, range(6), desc="b")
        assert set(first) | set(second) == set(first) and len(set(first)) <= 2
    finally:
        ex.close()
    assert ex._pool is None
    assert ex.map(_pid, range(4), desc="c")  # a call after close() starts a new pool
    ex.close()
    plain = LocalProcessExecutor(2, quiet=True)
    assert not set(plain.map(_pid, range(4), desc="d")) & set(plain.map(_pid, range(4), desc="e"))


def _write_relative(name: str) -> str:
    Path(name).write_text("written by a worker")
    return str(Path.cwd())


def test_make_executor_picks_the_kind_and_rejects_bad_options() -> None:
    ex = make_executor("local", 2, None, True)
    assert isinstance(ex, LocalProcessExecutor) and ex.workers == 2
    with pytest.raises(ConfigError, match="--ray-address needs --executor ray"):
        make_executor("local", 1, "127.0.0.1:6379", True)
    with pytest.raises(ConfigError, match="unknown executor 'dask'"):
        make_executor("dask", 1, None, True)


def test_unreachable_ray_address_fails_at_once_with_one_line() -> None:
    from rotr_data.executor import _check_reachable

    with pytest.raises(ConfigError, match=r"--ray-address 127.0.0.1:1: no Ray head node answers there"):
        _check_reachable("127.0.0.1:1")
    with pytest.raises(ConfigError, match="expected HOST:PORT"):
        _check_reachable("head-node")


def test_ray_map_returns_results_in_task_order_with_progress(ray_session, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    updates: list[int] = []

    class Bar:
        def update(self, n: int) -> None:
            updates.append(n)

        def close(self) -> None:
            updates.append(-1)

    monkeypatch.setattr("rotr_data.executor.progress_bar", lambda **kw: Bar())
    ex = make_executor("ray", None, None, False)
    assert isinstance(ex, RayExecutor) and ex.workers == 2
    assert ex.map(_slow_square, list(range(10)), desc="squares") == [x * x for x in range(10)]
    assert updates == [1] * 10 + [-1]
    assert ex.map(_slow_square, [], desc="none") == []


def test_ray_caps_tasks_in_flight_on_a_cluster_address(ray_session) -> None:  # type: ignore[no-untyped-def]
    ex = RayExecutor(1, address="auto", quiet=True)  # the running session is reused
    assert ex.max_in_flight == 1 and ex.workers == 1
    assert ex.map(_slow_square, [4, 3, 2], desc="x") == [16, 9, 4]


def test_ray_reraises_user_errors_unchanged(ray_session) -> None:  # type: ignore[no-untyped-def]
    ex = make_executor("ray", None, None, True)
    with pytest.raises(InputError) as info:
        ex.map(_fail_on_three, list(range(6)), desc="fail")
    assert str(info.value) == "record 3: bad input"  # one line, no remote traceback


def test_ray_tasks_run_in_the_drivers_folder(ray_session, tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.chdir(tmp_path)
    ex = make_executor("ray", None, None, True)
    assert ex.map(_write_relative, ["a.txt", "b.txt"], desc="rel") == [str(tmp_path)] * 2
    assert (tmp_path / "a.txt").read_text() == "written by a worker" and (tmp_path / "b.txt").exists()


def test_local_and_ray_builds_are_byte_identical(ray_session, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    tiny_build(tmp_path / "local", 2)
    tiny_build(tmp_path / "ray", 2, executor="ray")
    assert read_json(tmp_path / "ray" / "run.json")["executor"] == "ray"
    a, b = tree_bytes(tmp_path / "local"), tree_bytes(tmp_path / "ray")
    assert a.keys() == b.keys()
    assert "manifest.json" in a and any(k.startswith("shards/") for k in a) and any(k.startswith("events/") for k in a)
    differing = [k for k in a if a[k] != b[k] and not k.endswith(".png")]
    assert differing == []
    # The Ray workers also run SUMO (libsumo) for the sample world: one network simulated in a Ray task gives
    # the same MCAP logs as the local build's generator.
    from rotr_data.sampleworld import generate as gen

    cfg = gen.SampleWorldConfig.from_dict(load_recipe("sample_world_tiny").sample_world or {})
    out = tmp_path / "ray_world"
    (out / "maps").mkdir(parents=True)
    (out / "logs").mkdir()
    specs = cfg.networks()
    results = make_executor("ray", None, None, True).map(
        gen._worker, [(cfg, k, spec, str(out)) for k, spec in enumerate(specs)], desc="sample city")
    assert [r.name for r in results] == [s.name for s in specs]
    logs = sorted((out / "logs").glob("*.mcap"))
    assert logs and all((tmp_path / "local" / "raw" / "logs" / p.name).read_bytes() == p.read_bytes() for p in logs)
