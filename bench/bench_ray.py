"""Ray executor on a 2-node Ray cluster on this machine: tasks per second, and build-time scaling 2 nodes vs 1.

    python bench/bench_ray.py [--work /tmp/rotr_bench_ray] [--recipe sample_world] [--port 6391] [--no-local]

1. Generates the recipe's sample world once into WORK/raw (reused when WORK/raw/world.json exists).
2. Starts a Ray head node (``ray start --head --block --num-cpus 1``) on 127.0.0.1, and later a second node
   (``ray start --address 127.0.0.1:PORT --block --num-cpus 1``). Both are this script's child processes and
   are stopped by it (SIGTERM to each ``ray start --block``, which takes its Ray processes down with it); no
   other Ray process on the machine is touched.
3. With 1 node, then with 2 nodes: times 400 trivial tasks through ``RayExecutor.map`` (tasks per second of
   the executor itself) and ``rotr-data build WORK/raw --executor ray --ray-address 127.0.0.1:PORT`` (stage
   tasks per second: maps + 4 per log, i.e. ingest, events, normalize, rasterize), and prints the ratio.
4. Unless ``--no-local``: the same build with the local process pool (``--workers 2``) as a reference, and a
   check that all builds wrote byte-identical folders (run.json and PNGs aside).

Both nodes share this machine's cores (and, on a shared machine, its load), so the 2-node figure says how
the executor spreads tasks over nodes, not what two separate machines would give.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def free_ports(n: int) -> list[int]:
    """``n`` distinct TCP ports that are free on 127.0.0.1 now."""
    socks, ports = [], []
    for _ in range(n):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        socks.append(s)
        ports.append(s.getsockname()[1])
    for s in socks:
        s.close()
    return ports


def port_is_free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def ray_exe() -> str:
    exe = Path(sys.executable).with_name("ray")
    return str(exe) if exe.exists() else "ray"


def start_node(args: list[str], log: Path, cwd: Path, worker_ports: tuple[int, int]) -> subprocess.Popen[bytes]:
    """``ray start --block ...`` as a child in its own session (so it can be stopped by its process group).
    Every port is on 127.0.0.1 and chosen free; each node gets its own worker port range."""
    ports = free_ports(6)
    cmd = [ray_exe(), "start", "--block", "--node-ip-address", "127.0.0.1", "--num-cpus", "1",
           "--object-store-memory", str(200 * 1024 * 1024), "--disable-usage-stats",
           "--node-manager-port", str(ports[0]), "--object-manager-port", str(ports[1]),
           "--metrics-export-port", str(ports[2]), "--runtime-env-agent-port", str(ports[3]),
           "--dashboard-agent-listen-port", str(ports[4]), "--dashboard-agent-grpc-port", str(ports[5]),
           "--min-worker-port", str(worker_ports[0]), "--max-worker-port", str(worker_ports[1]), *args]
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    fh = log.open("wb")
    return subprocess.Popen(cmd, cwd=cwd, stdout=fh, stderr=subprocess.STDOUT, env=env, start_new_session=True)


def stop_node(proc: subprocess.Popen[bytes]) -> None:
    """SIGTERM to the ``ray start --block`` process (it stops its Ray processes), then to its group."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=60)
    try:  # anything of that node still alive: it is in the session this script created for it
        os.killpg(proc.pid, signal.SIGTERM)
        time.sleep(2)
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def wait_for_cpus(address: str, cpus: int, nodes: list[subprocess.Popen[bytes]], logs: list[Path],
                  timeout_s: float = 180) -> None:
    """Wait until the cluster has ``cpus`` CPUs (fails early when a node process died)."""
    import ray

    host, port = address.rsplit(":", 1)
    deadline = time.monotonic() + timeout_s
    while True:
        for p, log in zip(nodes, logs):
            if p.poll() is not None:
                raise SystemExit(f"error: a Ray node exited ({p.returncode}); last lines of {log}:\n"
                                 + "\n".join(log.read_text(errors="replace").splitlines()[-15:]))
        with socket.socket() as s:
            listening = s.connect_ex((host, int(port))) == 0
        if listening:
            ray.init(address=address, include_dashboard=False, log_to_driver=False, logging_level="error")
            try:
                have = int(ray.cluster_resources().get("CPU", 0))
                alive = sum(1 for n in ray.nodes() if n.get("Alive"))
            finally:
                ray.shutdown()
            if have >= cpus:
                print(f"  cluster at {address}: {alive} node(s), {have} CPU(s)")
                return
        if time.monotonic() > deadline:
            raise SystemExit(f"error: the Ray cluster at {address} did not reach {cpus} CPUs in {timeout_s} s")
        time.sleep(2)


def tasks_per_second(address: str, n: int) -> float:
    """Trivial tasks through RayExecutor.map on the running cluster (after a warm-up)."""
    import ray

    from rotr_data.executor import RayExecutor

    ex = RayExecutor(address=address, quiet=True)
    try:
        ex.map(abs, list(range(-20, 0)), desc="warm-up")
        t0 = time.perf_counter()
        out = ex.map(abs, list(range(-n, 0)), desc="noop")
        dt = time.perf_counter() - t0
        assert out == list(range(n, 0, -1))
    finally:
        ray.shutdown()  # disconnects this driver; the cluster keeps running
    return n / dt


def build(raw: Path, out: Path, cwd: Path, extra: list[str]) -> float:
    if out.exists():
        shutil.rmtree(out)
    cmd = [sys.executable, "-m", "rotr_data", "build", str(raw), "--out", str(out), "--quiet", *extra]
    t0 = time.perf_counter()
    res = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"error: {' '.join(cmd)} failed ({res.returncode}):\n{res.stderr[-3000:]}")
    return dt


def stage_tasks(out: Path) -> int:
    man = json.loads((out / "manifest.json").read_text())
    ing = man["stages"]["ingest"]
    return len(ing["maps"]) + 4 * len(ing["logs"])


def tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != "run.json" and p.suffix != ".png"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, default=Path("/tmp/rotr_bench_ray"))
    ap.add_argument("--recipe", default="sample_world")
    ap.add_argument("--port", type=int, default=6391, help="GCS port of the head node (127.0.0.1)")
    ap.add_argument("--worker-ports", type=int, default=31000,
                    help="First port of the workers' ranges (node i: 500 ports from here + 500 i)")
    ap.add_argument("--noop-tasks", type=int, default=400)
    ap.add_argument("--no-local", action="store_true", help="Skip the local-pool reference build.")
    a = ap.parse_args()
    # Keep the cluster on the loopback interface: without this Ray swaps 127.0.0.1 for the machine's address
    # and listens on every interface. Inherited by the nodes and the build drivers started below.
    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    work = a.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    raw = work / "raw"
    from rotr_data.config import load_recipe
    from rotr_data.sampleworld.generate import SampleWorldConfig, generate_sample_world

    if not (raw / "world.json").exists():
        t0 = time.perf_counter()
        cfg = SampleWorldConfig.from_dict(load_recipe(a.recipe).sample_world or {})
        generate_sample_world(raw, cfg, workers=2, progress=False)
        print(f"generated the {a.recipe} sample world into {raw} in {time.perf_counter() - t0:.1f} s")
    n_logs = len(list((raw / "logs").glob("*.mcap")))
    print(f"input: {raw} ({n_logs} logs); machine: {os.cpu_count()} cores, load average "
          f"{', '.join(f'{x:.1f}' for x in os.getloadavg())}")
    if not port_is_free(a.port):
        raise SystemExit(f"error: port {a.port} on 127.0.0.1 is in use; pass --port")
    address = f"127.0.0.1:{a.port}"
    tmp = Path(f"/tmp/rotr_ray_{os.getpid()}")  # short: Ray's unix sockets live under it
    nodes: list[subprocess.Popen[bytes]] = []
    results: dict[str, dict[str, float]] = {}
    try:
        nodes.append(start_node(["--head", "--port", str(a.port), "--include-dashboard", "false",
                                 "--temp-dir", str(tmp)],
                                work / "ray_head.log", work, (a.worker_ports, a.worker_ports + 499)))
        logs = [work / "ray_head.log", work / "ray_worker.log"]
        wait_for_cpus(address, 1, nodes, logs)
        for n_nodes in (1, 2):
            if n_nodes == 2:
                nodes.append(start_node(["--address", address], work / "ray_worker.log", work,
                                        (a.worker_ports + 500, a.worker_ports + 999)))
                wait_for_cpus(address, 2, nodes, logs)
            tps = tasks_per_second(address, a.noop_tasks)
            out = work / f"out_ray{n_nodes}"
            wall = build(raw, out, work, ["--executor", "ray", "--ray-address", address])
            n_tasks = stage_tasks(out)
            results[f"ray{n_nodes}"] = {"noop_tps": tps, "build_s": wall, "tasks": n_tasks}
            print(f"{n_nodes} node(s): {tps:7.1f} trivial tasks/s; build {wall:6.1f} s, {n_tasks} stage tasks, "
                  f"{n_tasks / wall:.2f} stage tasks/s")
    finally:
        for p in reversed(nodes):
            stop_node(p)
        shutil.rmtree(tmp, ignore_errors=True)
    r1, r2 = results["ray1"], results["ray2"]
    print(f"scaling, 2 nodes vs 1 node: build {r1['build_s'] / r2['build_s']:.2f}x faster "
          f"({r1['build_s']:.1f} s -> {r2['build_s']:.1f} s); trivial tasks/s {r2['noop_tps'] / r1['noop_tps']:.2f}x")
    if not a.no_local:
        wall = build(raw, work / "out_local", work, ["--workers", "2"])
        print(f"reference: local process pool, 2 workers: build {wall:.1f} s "
              f"(Ray 2 nodes / local: {r2['build_s'] / wall:.2f}x the time)")
        ref = tree(work / "out_local")
        for name in ("out_ray1", "out_ray2"):
            other = tree(work / name)
            diff = sorted(k for k in set(ref) | set(other) if ref.get(k) != other.get(k))
            if diff:
                raise SystemExit(f"error: {name} differs from the local build in {diff[:5]}")
        print("all three builds wrote byte-identical folders (run.json and PNGs aside)")


if __name__ == "__main__":
    main()
