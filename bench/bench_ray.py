"""Ray executor on a 2-node Ray cluster on this machine: tasks per second, and build-time scaling 2 nodes vs 1.

    python bench/bench_ray.py [--work /tmp/rotr_bench_ray] [--recipe sample_world] [--port 6391] [--no-local]
    python bench/bench_ray.py --smoke --data DIR --work /tmp/ray_smoke   # the tiny world's raw logs (DIR/raw),
                                                                        # 20 trivial tasks

1. Generates the recipe's sample world once into WORK/raw (reused when WORK/raw/world.json exists).
2. Starts a Ray head node (``ray start --head --block --num-cpus 1``) on 127.0.0.1, and later a second node
   (``ray start --address 127.0.0.1:PORT --block --num-cpus 1``). Both are this script's child processes and
   are stopped by it (SIGTERM to each ``ray start --block``, which takes its Ray processes down with it); no
   other Ray process on the machine is touched. Every Ray listener is on 127.0.0.1 (``ray start`` is run with
   its 127.0.0.1 kept as given, see RAY_START_ON_LOOPBACK).
3. With 1 node, then with 2 nodes: times 400 trivial tasks through ``RayExecutor.map`` (tasks per second of
   the executor itself) and ``rotr-data build WORK/raw/logs/*.mcap --executor ray --ray-address
   127.0.0.1:PORT`` (stage tasks per second: maps + 4 per log, i.e. ingest, events, normalize, rasterize), and
   prints the ratio. Logs whose network's map the map adapter rejects are left out (printed).
4. Unless ``--no-local``: the same build with the local process pool (``--workers 2``) as a reference, and a
   check that all builds wrote byte-identical folders (run.json, PNGs and the build journal aside).

Both nodes share this machine's cores (and, on a shared machine, its load), so the 2-node figure says how
the executor spreads tasks over nodes, not what two separate machines would give.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

import smoke  # noqa: E402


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


# `ray start` as the CLI runs it, except that a node address of 127.0.0.1 is kept as given: Ray otherwise swaps
# it for the machine's outward address (and then listens on every interface). Loopback-only for this bench.
RAY_START_ON_LOOPBACK = """
import sys
import ray._private.services as services
services.resolve_ip_for_localhost = lambda host: host
from ray.scripts.scripts import main
sys.argv[0] = "ray"
main()
"""


def start_node(args: list[str], log: Path, cwd: Path, worker_ports: tuple[int, int]) -> subprocess.Popen[bytes]:
    """``ray start --block ...`` as a child in its own session (so it can be stopped by its process group).
    Every port is on 127.0.0.1 and chosen free; each node gets its own worker port range."""
    ports = free_ports(6)
    cmd = [sys.executable, "-c", RAY_START_ON_LOOPBACK, "start", "--block", "--node-ip-address", "127.0.0.1",
           "--num-cpus", "1",
           "--object-store-memory", str(200 * 1024 * 1024), "--disable-usage-stats",
           "--node-manager-port", str(ports[0]), "--object-manager-port", str(ports[1]),
           "--metrics-export-port", str(ports[2]), "--runtime-env-agent-port", str(ports[3]),
           "--dashboard-agent-listen-port", str(ports[4]), "--dashboard-agent-grpc-port", str(ports[5]),
           "--min-worker-port", str(worker_ports[0]), "--max-worker-port", str(worker_ports[1]), *args]
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    env.pop("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", None)  # a second node needs Ray's multi-node mode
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
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:  # gone early: no need to wait the whole grace period
            time.sleep(0.1)
            os.killpg(proc.pid, 0)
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


def tasks_per_second(address: str, n: int, cpu_work: int = 20_000_000) -> tuple[float, float]:
    """Trivial tasks per second through RayExecutor.map on the running cluster (after a warm-up), and the
    wall time of 8 CPU-bound tasks (``sum(range(cpu_work))`` each; 2e7: about 0.3 s of one idle core)."""
    import ray

    from rotr_data.executor import RayExecutor

    ex = RayExecutor(address=address, quiet=True)
    try:
        ex.map(abs, list(range(-20, 0)), desc="warm-up")
        t0 = time.perf_counter()
        out = ex.map(abs, list(range(-n, 0)), desc="noop")
        dt = time.perf_counter() - t0
        assert out == list(range(n, 0, -1))
        t0 = time.perf_counter()
        ex.map(sum, [range(cpu_work)] * 8, desc="cpu")
        cpu_s = time.perf_counter() - t0
    finally:
        ray.shutdown()  # disconnects this driver; the cluster keeps running
    return n / dt, cpu_s


def usable_logs(raw: Path) -> list[Path]:
    """The logs of RAW whose network's map ingests. Some generated networks of the sample city currently give
    Lanelet2 maps that the map adapter rejects (a self-intersecting intersection area): their logs are left
    out, and said so, rather than failing the whole bench."""
    from rotr_data.adapters.lanelet2_osm import ingest_lanelet2
    from rotr_data.errors import RotrError

    logs = sorted((raw / "logs").glob("*.mcap"))
    bad: dict[str, str] = {}
    for osm in sorted((raw / "maps").glob("*.osm")):
        try:
            ingest_lanelet2(osm, map_id=osm.stem)
        except RotrError as exc:
            bad[osm.stem] = str(exc).split(": ", 1)[-1]
    for name, why in bad.items():
        print(f"  left out network {name} ({sum(1 for p in logs if p.stem.startswith(name + '_'))} logs): {why}")
    return [p for p in logs if not any(p.stem.startswith(name + "_") for name in bad)]


def build(inputs: list[Path], out: Path, cwd: Path, extra: list[str]) -> float:
    if out.exists():
        shutil.rmtree(out)
    cmd = [sys.executable, "-m", "rotr_data", "build", *map(str, inputs), "--out", str(out), "--quiet", *extra]
    t0 = time.perf_counter()
    res = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"error: {' '.join(cmd)} failed ({res.returncode}):\n{res.stderr[-3000:]}")
    return dt


def stage_tasks(out: Path) -> int:
    from rotr_data.manifest import read_manifest

    ing = read_manifest(out).stages.ingest
    return len(ing.maps) + 4 * len(ing.logs)


def tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != "run.json" and p.suffix != ".png"
            and ".journal" not in p.relative_to(root).parts}  # the journal is a task cache (keys hold mtimes)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", "--out", type=Path, default=Path("/tmp/rotr_bench_ray"),
                    help="work folder: the generated world (WORK/raw), the builds and the Ray logs")
    ap.add_argument("--recipe", default="sample_world", help="the sample world to generate into WORK/raw")
    ap.add_argument("--data", type=Path, default=None,
                    help="a built sample-world dataset whose raw/ logs are the input (instead of generating WORK/raw)")
    ap.add_argument("--port", type=int, default=6391, help="GCS port of the head node (127.0.0.1)")
    ap.add_argument("--worker-ports", type=int, default=31000,
                    help="First port of the workers' ranges (node i: 500 ports from here + 500 i)")
    ap.add_argument("--noop-tasks", type=int, default=400)
    ap.add_argument("--no-local", action="store_true", help="Skip the local-pool reference build.")
    smoke.add_smoke(ap)
    a = ap.parse_args()
    if a.smoke:
        a.noop_tasks, a.recipe = min(a.noop_tasks, 20), "sample_world_tiny"
    # Drivers (this process and the builds it starts) connect to 127.0.0.1 as given: in Ray's single-machine
    # mode it is not swapped for the machine's outward address.
    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    work = a.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    # Ray (>= 2.5x) starts clusters with token authentication on, and `ray start` wants the token to exist: one
    # fresh token for this bench's private cluster, which its nodes, this driver and the builds it starts (all
    # inheriting this environment) read from the file RAY_AUTH_TOKEN_PATH names.
    token = work / "ray_auth_token"
    token.unlink(missing_ok=True)
    fd = os.open(token, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(secrets.token_hex(32))
    os.environ["RAY_AUTH_TOKEN_PATH"] = str(token)
    raw = work / "raw"
    if a.data is not None:
        raw = a.data.resolve() / "raw"
        if not (raw / "world.json").is_file():
            smoke.fail(f"{a.data}: no raw/world.json (not a sample-world build)")
    from rotr_data.config import load_recipe
    from rotr_data.sampleworld.generate import SampleWorldConfig, generate_sample_world

    if not (raw / "world.json").exists():
        t0 = time.perf_counter()
        cfg = SampleWorldConfig.from_dict(load_recipe(a.recipe).sample_world or {})
        generate_sample_world(raw, cfg, workers=2, progress=False)
        print(f"generated the {a.recipe} sample world into {raw} in {time.perf_counter() - t0:.1f} s")
    inputs = usable_logs(raw)
    if a.smoke:
        inputs = inputs[:1]
    print(f"input: {len(inputs)} logs of {raw}; machine: {os.cpu_count()} cores, load average "
          f"{', '.join(f'{x:.1f}' for x in os.getloadavg())}")
    if a.smoke and not port_is_free(a.port):  # a smoke run takes any free port (e.g. beside a full run)
        a.port = free_ports(1)[0]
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
            tps, cpu_s = tasks_per_second(address, a.noop_tasks, 200_000 if a.smoke else 20_000_000)
            results[f"ray{n_nodes}"] = {"noop_tps": tps, "cpu_s": cpu_s}
            line = f"{n_nodes} node(s): {tps:7.1f} trivial tasks/s; 8 CPU-bound tasks {cpu_s:5.2f} s"
            if a.smoke and n_nodes == 1:  # one build is the same code path; the 2-node one also spreads tasks
                print(line + "; build: on 2 nodes only (smoke)")
                continue
            out = work / f"out_ray{n_nodes}"
            wall = build(inputs, out, work, ["--executor", "ray", "--ray-address", address])
            n_tasks = stage_tasks(out)
            results[f"ray{n_nodes}"].update(build_s=wall, tasks=n_tasks)
            stages = json.loads((out / "run.json").read_text())["stage_wall_s"]
            print(line + f"; build {wall:6.1f} s, {n_tasks} stage tasks, {n_tasks / wall:.2f} stage tasks/s; stages "
                  + ", ".join(f"{k} {v:.1f}" for k, v in stages.items()))
    finally:
        for p in reversed(nodes):
            stop_node(p)
        shutil.rmtree(tmp, ignore_errors=True)
    r1, r2 = results["ray1"], results["ray2"]
    build_ratio = (f"build {r1['build_s'] / r2['build_s']:.2f}x faster ({r1['build_s']:.1f} s -> {r2['build_s']:.1f} s)"
                   if "build_s" in r1 else "build on 2 nodes only")
    print(f"scaling, 2 nodes vs 1 node: {build_ratio}; trivial tasks/s {r2['noop_tps'] / r1['noop_tps']:.2f}x; "
          f"CPU-bound tasks {r1['cpu_s'] / r2['cpu_s']:.2f}x")
    if not a.no_local:
        wall = build(inputs, work / "out_local", work, ["--workers", "2"])
        print(f"reference: local process pool, 2 workers: build {wall:.1f} s "
              f"(Ray 2 nodes / local: {r2['build_s'] / wall:.2f}x the time)")
        ref = tree(work / "out_local")
        names = [f"out_{k}" for k, r in results.items() if "build_s" in r]
        for name in names:
            other = tree(work / name)
            diff = sorted(k for k in set(ref) | set(other) if ref.get(k) != other.get(k))
            if diff:
                raise SystemExit(f"error: {name} differs from the local build in {diff[:5]}")
        print(f"all {len(names) + 1} builds wrote byte-identical folders (run.json, PNGs and the journal aside)")


if __name__ == "__main__":
    main()
    # Every figure is printed and every node stopped; skip the interpreter's teardown, where Ray's core worker,
    # after this driver's several ray.init / ray.shutdown cycles, now and then dies of SIGSEGV (exit -11).
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)
