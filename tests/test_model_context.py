"""The context inputs of the cpu recipe (rotr_model.context) and the route-prior heads (rotr_model.models)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from rotr_model import baselines as B
from rotr_model import context as C
from rotr_model.models import ModelConfig, RotrModel
from rotr_model.models.model import prior_maps, route_points

H = 128
EXTENT = 50.0
RES = EXTENT / H


def _pix(x: float, y: float) -> int:
    c = int(np.floor((x + EXTENT / 2) / RES))
    r = int(np.floor((EXTENT / 2 - y) / RES))
    return r * H + c


def _batch(vel: list[tuple[float, float]], history: list[np.ndarray] | None = None,
           others: list[tuple[int, float, float, float, float]] = (), boxes: dict[int, list[int]] | None = None,
           t: int = 6) -> dict:
    """A compact batch of len(vel) targets: others as (event, x, y, vx, vy) at t0 (4 pixels each)."""
    b = len(vel)
    layers = np.zeros((b, t + 1, H, H), np.uint8)
    for i, pix in (boxes or {}).items():
        layers[i, -1].reshape(-1)[pix] |= 1 << 5
    hx = np.zeros((b, t, 2), np.float32)
    hv = np.ones((b, t), bool)
    if history is not None:
        hx[:] = np.asarray(history, np.float32)
    idx, st, ob = [], [], []
    for i, x, y, vx, vy in others:
        for dx, dy in ((0, 0), (RES, 0), (0, RES), (RES, RES)):
            idx.append((t - 1) * H * H + _pix(x + dx, y + dy))
            st.append([vx, vy, 0, 0, 0, 0, 0])
            ob.append(i)
    return {"t0_vel": torch.tensor(vel, dtype=torch.float32), "history_xy": torch.from_numpy(hx),
            "history_valid": torch.from_numpy(hv), "layers": torch.from_numpy(layers),
            "others_index": torch.tensor(idx, dtype=torch.int64), "others_batch": torch.tensor(ob, dtype=torch.int64),
            "others_state": torch.tensor(st, dtype=torch.float32).reshape(-1, 7)}


INFO = SimpleNamespace(extent_m=EXTENT, scales=np.ones(14, np.float32))


def test_route_points_interpolate_clamp_and_differentiate() -> None:
    route = torch.zeros(1, C.ROUTE_POINTS, 2)
    route[0, :, 0] = torch.arange(C.ROUTE_POINTS) * C.ROUTE_STEP_M  # along +x ...
    route[0, 10:, 1] = (torch.arange(C.ROUTE_POINTS - 10)) * C.ROUTE_STEP_M  # ... then diagonal from 20 m
    s = torch.tensor([[3.0, 21.0, -5.0, 1000.0]], requires_grad=True)
    p = route_points(route, s)
    assert torch.allclose(p[0, 0], torch.tensor([3.0, 0.0]))
    assert torch.allclose(p[0, 1], torch.tensor([21.0, 1.0]))
    assert torch.allclose(p[0, 2], route[0, 0])  # clamped at the start
    assert torch.allclose(p[0, 3], route[0, -1])  # and at the end
    p[0, 1].sum().backward()
    assert abs(float(s.grad[0, 1]) - 2.0) < 1e-6  # d(x + y)/ds on the diagonal: (2 m + 2 m) per 2 m sample
    assert float(s.grad[0, 0]) == 0.0


def test_prior_maps_peak_at_the_route_point_and_zero_on_the_route() -> None:
    cfg = ModelConfig(head="grid", grid_cells=64, extent_m=EXTENT, future_steps=5, grid_prior=True)
    route = (torch.arange(C.ROUTE_POINTS, dtype=torch.float32)[:, None] * C.ROUTE_STEP_M
             * torch.tensor([0.0, 1.0]))[None]  # straight up (+y)
    kin = torch.tensor([[0.0, 4.0, 0.0, 0.0]])
    m = prior_maps(route, kin, cfg)
    assert m.shape == (1, 5, 2, 64, 64)
    assert float(m.max()) <= 0.0 and float(m.min()) >= -1.0
    for k in range(5):  # the point map peaks in the cell holding (0, 4·(k+1)) m
        r, c = divmod(int(m[0, k, 0].argmax()), 64)
        y = EXTENT / 2 - (r + 0.5) * EXTENT / 64
        x = -EXTENT / 2 + (c + 0.5) * EXTENT / 64
        assert abs(x) < EXTENT / 64 and abs(y - 4.0 * (k + 1)) < EXTENT / 64
    # the line map is ~0 on the route (x = 0, y > 0) and -1 far from it
    line = m[0, 0, 1]
    assert float(line[10, 31]) > -0.05 and float(line[10, 0]) == -1.0


def test_headings_from_velocity_history_and_box_axis() -> None:
    hist_disp = np.zeros((6, 2), np.float32)
    hist_disp[0] = (0.0, -3.0)  # came from 3 m below: heading +y
    box = [_pix(x, y) for x in np.arange(-1.0, 1.0, RES) for y in np.arange(-2.5, 2.5, RES)]  # long along y
    box2 = [_pix(x, y) for x in np.arange(-2.5, 2.5, RES) for y in np.arange(-0.9, 0.9, RES)]  # long along x
    b = _batch([(3.0, 4.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)],
               history=[np.zeros((6, 2)), hist_disp, np.zeros((6, 2)), np.zeros((6, 2))],
               boxes={2: box, 3: box2})
    u, known = C.headings(b, INFO)
    assert np.allclose(u[0], (0.6, 0.8)) and known[0] == 1
    assert np.allclose(u[1], (0.0, 1.0)) and known[1] == 1
    assert abs(abs(u[2, 1]) - 1.0) < 1e-6 and known[2] == 0  # box axis, sign unknown
    assert abs(abs(u[3, 0]) - 1.0) < 1e-6 and known[3] == 0


def test_lead_features_find_the_vehicle_ahead_in_the_corridor() -> None:
    scales = np.ones(14, np.float32)
    scales[7:9] = 2.0  # the batch holds normalized states: 2.5 · 2 = 5 m/s
    info = SimpleNamespace(extent_m=EXTENT, scales=scales)
    others = [(0, 20.0, 0.0, 2.5, 0.0),   # ahead, 20 m, 5 m/s
              (0, 10.0, 5.0, 0.0, 0.0),   # beside the corridor: ignored as a lead
              (0, -10.0, 0.0, 0.0, 0.0),  # behind
              (1, 5.0, 5.0, 0.0, 0.0)]    # event 1: nothing in its corridor
    b = _batch([(10.0, 0.0), (10.0, 0.0)], others=others)
    u, _ = C.headings(b, info)
    f = C.lead_features(b, info, u)
    assert f.shape == (2, C.LEAD_FEATURES)
    assert f[0, 0] == 1 and abs(f[0, 1] * C.LEAD_RANGE_M - 20.0) < RES
    assert abs(f[0, 2] - 0.5) < 1e-6 and abs(f[0, 5] - 0.5) < 1e-6  # lead 5 m/s, closing 5 m/s
    assert f[0, 3] == 1 and abs(f[0, 4] * C.LEAD_RANGE_M - 10.0) < 2 * RES
    assert f[1, 0] == 0 and f[1, 1] == 1 and f[1, 3] == 0
    assert f[0, 6] > f[1, 6] > 0  # pixels within 15 m: 8 against 4


def test_route_residual_with_zero_offsets_is_the_route_at_constant_speed() -> None:
    cfg = ModelConfig(head="gaussian", widths=(4, 8, 8, 16, 16), depths=(1, 1, 1, 1, 1), latent=32, size_px=128,
                      residual="route", kinematics=True, context=True, channels=("target", "other", "dynamic",
                                                                                  "road"))
    model = RotrModel(cfg).eval()
    with torch.no_grad():
        model.arc.weight.zero_()
        model.arc.bias.zero_()
        model.gauss.fc.weight.zero_()
        model.gauss.fc.bias.zero_()
    x = torch.rand(2, 6, 20, 128, 128)
    route = torch.zeros(2, C.ROUTE_POINTS, 2)
    route[:, :, 1] = torch.arange(C.ROUTE_POINTS) * C.ROUTE_STEP_M
    kin = torch.tensor([[3.0, 4.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])  # 5 m/s; standing
    ctx = {"feat": torch.zeros(2, C.CONTEXT_FEATURES), "route_xy": route}
    mu = model.predict(x, kin=kin, ctx=ctx)["mu"][:, 0]
    assert torch.allclose(mu[0, :, 1], 5.0 * torch.arange(1, 6, dtype=torch.float32), atol=1e-5)
    assert torch.allclose(mu[0, :, 0], torch.zeros(5), atol=1e-5)
    assert torch.allclose(mu[1], torch.zeros(5, 2), atol=1e-6)
    # the context MLP reaches the output
    ctx2 = {"feat": torch.ones(2, C.CONTEXT_FEATURES), "route_xy": route}
    with torch.no_grad():
        model.gauss.fc.weight.normal_()
    assert not torch.allclose(model.predict(x, kin=kin, ctx=ctx)["mu"], model.predict(x, kin=kin, ctx=ctx2)["mu"])


# ------------------------------------------------------------------ on a built dataset (the tiny sample world)
@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from conftest import tiny_world_copy

    return tiny_world_copy(tmp_path_factory, "ctx")  # a copy: a test here moves its maps away and back


def test_route_prior_is_the_rules_path_and_beats_the_heading_ray(dataset: Path) -> None:
    from rotr_data.canonical import read_map
    from rotr_model.data import open_dataset

    src = open_dataset(dataset)
    cfg = ModelConfig.from_dataset(src.info, size="tiny", residual="route", context=True)
    prior = C.RoutePrior(dataset)
    errs_route, errs_ray, matched = [], [], 0
    checked = 0
    for split in ("train", "val", "test"):
        for b in src.batches(split, 64):
            ctx = C.context_inputs(src, b, cfg, "cpu", priors={str(dataset): prior})
            route = ctx["route_xy"].numpy()
            feat = ctx["feat"].numpy()
            fut = b["future_xy"].numpy().astype(np.float64)
            ok = b["future_valid"].numpy().all(1)
            vel = b["t0_vel"].numpy().astype(np.float64)
            m = b["map_from_raster"].numpy()
            for i in np.flatnonzero(ok & (np.hypot(vel[:, 0], vel[:, 1]) >= 0.5)):
                steps = np.diff(np.vstack([[0.0, 0.0], fut[i]]), axis=0)
                s_true = np.cumsum(np.hypot(steps[:, 0], steps[:, 1]))
                p = route_points(torch.from_numpy(route[i:i + 1]).double(), torch.from_numpy(s_true[None]))[0]
                errs_route.append(float(np.hypot(*(p[-1].numpy() - fut[i, -1]))))
                u = vel[i] / np.hypot(*vel[i])
                errs_ray.append(float(np.hypot(*(u * s_true[-1] - fut[i, -1]))))
                matched += int(feat[i, C.LEAD_FEATURES] == 1)
                if feat[i, C.LEAD_FEATURES] == 1 and checked < 20:  # the same path as the Rules baseline's
                    r, t = m[i, :2, :2], m[i, :2, 2]
                    vm = read_map(dataset / "canonical" / "maps" / b["map_id"][i])
                    g = B.lane_graph(vm.lanes, vm.road_lines, vm.traffic_light_lanes)
                    v_map = r @ vel[i]
                    # the path starts at the target and its join depends on the t0 speed
                    path, s0, _ = B.rules_path(g, t.copy(), float(np.arctan2(v_map[1], v_map[0])),
                                               C.ROUTE_LENGTH_M + 5.0, speed=float(np.hypot(*vel[i])))
                    want = (B.interp_path(path, s0 + np.arange(C.ROUTE_POINTS) * C.ROUTE_STEP_M) - t) @ r
                    assert np.allclose(route[i], want, atol=1e-3)
                    checked += 1
    assert checked > 0 and matched > 0.5 * len(errs_route)
    # with the true speed, the lane path ends nearer the truth than the straight heading ray
    assert np.mean(errs_route) < 0.8 * np.mean(errs_ray), (np.mean(errs_route), np.mean(errs_ray))


def test_context_respects_the_groups(dataset: Path) -> None:
    from rotr_model.data import open_dataset

    src = open_dataset(dataset)
    b = next(iter(src.batches("train", 64)))
    for chans, lead_on, route_on in ((("target",), False, False), (("target", "other"), True, False),
                                     (("target", "other", "dynamic", "road"), True, True)):
        cfg = ModelConfig.from_dataset(src.info, size="tiny", residual="route", context=True, channels=chans)
        ctx = C.context_inputs(src, b, cfg, "cpu")
        f = ctx["feat"].numpy()
        assert (np.abs(f[:, :C.LEAD_FEATURES]).sum() > 0) == lead_on
        assert (np.abs(f[:, C.LEAD_FEATURES:]).sum() > 0) == route_on
        if not route_on:  # the heading ray: straight lines through the origin
            r = ctx["route_xy"].numpy()
            cross = r[:, 1:, 0] * r[:, -1:, 1] - r[:, 1:, 1] * r[:, -1:, 0]
            assert np.abs(cross).max() < 1e-3


def test_untrained_route_model_is_the_rules_baseline(dataset: Path) -> None:
    """The route residual's offsets start at zero: before training, a model given every group predicts what
    rotr_model.baselines.rules predicts (for moving targets; stopped ones follow their box axis instead)."""
    from rotr_model.data import dense_input, kinematics, open_dataset, steps_s
    from rotr_model.evaluate import collect_truth

    src = open_dataset(dataset)
    cfg = ModelConfig.from_dataset(src.info, size="tiny", residual="route", context=True, kinematics=True)
    model = RotrModel(cfg).eval()
    errs = []
    for split in ("train", "val", "test"):
        mus = []
        for b in src.batches(split, 64):
            ctx = C.context_inputs(src, b, cfg, "cpu")
            mus.append(model.predict(dense_input(src, b, cfg, "cpu"), kin=kinematics(b, "cpu"), ctx=ctx)["mu"][:, 0])
        if not mus:
            continue
        mu = torch.cat(mus).numpy().astype(np.float64)
        truth = collect_truth(src, split)
        rules = B.rules(truth, dataset, steps_s(src.info))
        moving = np.hypot(*truth.t0_vel.T) >= 0.5
        errs.append(np.hypot(*(mu[moving] - rules[moving]).transpose(2, 0, 1)).ravel())
    err = np.concatenate(errs)
    assert len(err) >= 5 * 10
    # the same path, resampled every ROUTE_STEP_M: chords cut the curves by at most a few decimetres (the join
    # from an off-centre start onto the lane, ≥ 5 m long, bends more sharply than the lanes do)
    assert np.median(err) < 1e-3 and err.max() < 0.5, np.sort(err)[-10:]


def test_stored_route_prior_equals_the_per_event_one(dataset: Path) -> None:
    """The route prior columns the rasterize stage stores (shard schema v2) give context inputs identical, bit for
    bit, to those computed event by event from the canonical maps (``RoutePrior``, the path of v1 shards), for
    every channel grouping (with and without the road or the light states) and through the mirror and rotation
    augmentations; with the columns, no canonical map is read."""
    import shutil

    from rotr_data.shards import ROUTE_KEYS
    from rotr_model.data import open_dataset, rotate_xy

    src = open_dataset(dataset)
    assert set(ROUTE_KEYS) <= set(src.info.columns)
    tmp = dataset.parent / "maps-away"
    checked = 0
    for chans in (("target", "other", "dynamic", "road"), ("target", "other", "road"), ("target", "other")):
        cfg = ModelConfig.from_dataset(src.info, size="tiny", residual="route", context=True, channels=chans)
        for split in ("train", "val", "test"):
            for b in src.batches(split, 16):
                assert all(k in b for k in ROUTE_KEYS)
                old = C.context_inputs(src, {k: v for k, v in b.items() if k not in ROUTE_KEYS}, cfg, "cpu",
                                       priors={})
                shutil.move(dataset / "canonical" / "maps", tmp)  # the stored path reads no map
                try:
                    new = C.context_inputs(src, b, cfg, "cpu", priors={})
                finally:
                    shutil.move(tmp, dataset / "canonical" / "maps")
                assert old.keys() == new.keys()
                for k in old:
                    assert torch.equal(old[k], new[k]), (chans, split, k)
                targets = {"future_xy": b["future_xy"], "future_cell": b["future_cell"]}
                x = torch.zeros(len(b["event_id"]), 1, 20, 4, 4)
                mo, mn = C.mirror_x(x, targets, None, 4, old)[3], C.mirror_x(x, targets, None, 4, new)[3]
                assert torch.equal(mo["route_xy"], mn["route_xy"]) and torch.equal(mo["feat"], mn["feat"])
                assert torch.equal(rotate_xy(old["route_xy"], 1), rotate_xy(new["route_xy"], 1))
                checked += len(b["event_id"])
    assert checked > 0
    # the stored path is the one that matched lanes (not all rays)
    b = next(iter(src.batches("train", 64)))
    assert (b["route_feat"][:, 0] == 1).any()


def test_batched_route_prior_equals_the_per_event_one_on_every_branch(dataset: Path) -> None:
    """``route_prior_batch`` (the joins and resampling of many events as padded arrays) gives, bit for bit, what
    ``route_prior_one`` gives event by event, in one batch mixing every branch: targets on a centreline and
    aligned with it (the lane's own vertices), off it at angles up to the join's clip, a heading sign unknown,
    no lane near, standing and fast (joins of every length), each light state."""
    from rotr_data.canonical import read_map
    from rotr_data.routing.prior import route_prior_batch, route_prior_one

    mdir = next(p for p in sorted((dataset / "canonical" / "maps").iterdir()) if (p / "map.json").is_file())
    vm = read_map(mdir)
    graph = B.lane_graph(vm.lanes, vm.road_lines, vm.traffic_light_lanes)
    rng = np.random.default_rng(3)
    seg = graph.seg_b - graph.seg_a
    long = np.flatnonzero(np.hypot(seg[:, 0], seg[:, 1]) > 2.0)
    ms, us, known, speed, tl = [], [], [], [], []
    for j, k in enumerate(rng.choice(long, 60)):
        psi = float(np.arctan2(seg[k, 1], seg[k, 0]))
        p = 0.5 * (graph.seg_a[k] + graph.seg_b[k])
        aligned = j % 4 == 0
        if not aligned:
            p = p + rng.normal(scale=1.0, size=2)
            psi += float(rng.uniform(-0.9, 0.9))
        if j % 7 == 3:
            p = p + 500.0  # no lane near
        rot = 0.0 if aligned else float(rng.uniform(-np.pi, np.pi))  # the raster frame's rotation
        m = np.eye(3)
        m[:2, :2] = [[np.cos(rot), -np.sin(rot)], [np.sin(rot), np.cos(rot)]]
        m[:2, 2] = p
        ms.append(m)
        us.append(m[:2, :2].T @ [np.cos(psi), np.sin(psi)] if not aligned else np.array([np.cos(psi), np.sin(psi)]))
        known.append(float(j % 5 != 1))
        speed.append(float((0.0, 0.3, 4.0, 12.0, 30.0)[j % 5]))
        tl.append(("", "stop", "go", "yield")[j % 4 if j % 3 else 1])
    m_a, u_a, k_a, v_a = np.stack(ms), np.stack(us), np.array(known), np.array(speed)
    xy, feat, halt = route_prior_batch(graph, m_a, u_a, k_a, v_a, tl)
    fresh = B.LaneGraph(**{f: getattr(graph, f) for f in ("ids", "lines", "successors", "stops", "seg_a", "seg_b",
                                                         "seg_lane", "seg_s")})  # an empty memo
    for i in range(len(ms)):
        want = route_prior_one(fresh, m_a[i], u_a[i], bool(k_a[i]), float(v_a[i]), tl[i])
        assert np.array_equal(xy[i], want[0]) and np.array_equal(feat[i], want[1]), i
        assert np.array_equal(halt[i], want[2]), i
    # every branch was taken: matched and not, on the centreline and aligned (offset exactly 0), stop lines
    assert 0 < int(feat[:, 0].sum()) < len(ms)
    on_lane = [B.rules_route(fresh, m_a[i, :2, 2].copy(), float(np.arctan2(u_a[i, 1], u_a[i, 0])), 85.0,
                             speed=float(v_a[i])) for i in range(0, len(ms), 4)]
    assert any(r is not None and r.offset_m == 0.0 for r in on_lane)
    assert (feat[:, 1] < 1).any()
