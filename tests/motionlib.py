"""Generated inputs for the motion-dataset adapter tests: a Lanelet2 crossing map and a straight drive."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyproj


def crossing_osm(path: Path, *, origin: tuple[float, float] = (0.0, 0.0), local_xy: bool = False,
                 half_len_m: float = 60.0, half_width_m: float = 1.75) -> Path:
    """A Lanelet2 map of two one-lane roads crossing at (0, 0): lanelet 100 runs west -> east along y = 0,
    lanelet 200 south -> north along x = 0. Node lat/lon are the UTM inverse about ``origin`` (as INTERACTION
    maps are); with ``local_xy`` the nodes also carry ``local_x``/``local_y`` in metres."""
    zone = int((origin[1] + 180) // 6) + 1
    utm = pyproj.Proj(proj="utm", zone=zone, ellps="WGS84", south=origin[0] < 0)
    e0, n0 = utm(origin[1], origin[0])
    L, w = half_len_m, half_width_m
    pts = {
        1: (-L, w), 2: (L, w), 3: (-L, -w), 4: (L, -w),  # road A: left (north) and right (south) bounds
        5: (-w, -L), 6: (-w, L), 7: (w, -L), 8: (w, L),  # road B: left (west) and right (east) bounds
    }
    nodes = []
    for nid, (x, y) in pts.items():
        lon, lat = utm(e0 + x, n0 + y, inverse=True)
        tags = f'<tag k="local_x" v="{x}"/><tag k="local_y" v="{y}"/>' if local_xy else ""
        nodes.append(f'<node id="{nid}" lat="{lat:.11f}" lon="{lon:.11f}">{tags}</node>')
    ways = [(10, (1, 2), "line_thin", "solid"), (11, (3, 4), "line_thin", "solid"),
            (12, (5, 6), "line_thin", "solid"), (13, (7, 8), "line_thin", "solid")]
    way_xml = [f'<way id="{wid}">' + "".join(f'<nd ref="{n}"/>' for n in nds)
               + f'<tag k="type" v="{t}"/><tag k="subtype" v="{st}"/></way>' for wid, nds, t, st in ways]
    rels = [(100, 10, 11), (200, 12, 13)]
    rel_xml = [f'<relation id="{rid}"><member type="way" ref="{left}" role="left"/>'
               f'<member type="way" ref="{right}" role="right"/><tag k="type" v="lanelet"/>'
               '<tag k="subtype" v="road"/><tag k="location" v="urban"/><tag k="one_way" v="yes"/>'
               '<tag k="region" v="de"/></relation>' for rid, left, right in rels]
    path.write_text('<?xml version="1.0"?>\n<osm version="0.6" generator="rotr-tests">\n'
                    + "\n".join(nodes + way_xml + rel_xml) + "\n</osm>\n")
    return path


def straight_drive(n: int = 100, dt_s: float = 0.1, x0_m: float = -40.0, speed_mps: float = 8.0
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t_s, x_m, y_m)`` of a vehicle driving east along y = 0 through the crossing."""
    t = (np.arange(n) + 1) * dt_s
    return t, x0_m + speed_mps * (t - t[0]), np.zeros(n)


def reference_fit(
    t_ns: np.ndarray, xy: np.ndarray, group: np.ndarray, *, k: int = 3, causal: bool = True
) -> dict[str, np.ndarray]:
    """Reference for rotr_data.adapters.kinematics.smoothed_derivatives: the same fit by per-row normal
    equations (einsum + numpy.linalg.inv), written independently of the moment-based solver.

    Args:
        t_ns: ``(N,)`` int64 timestamps, ns.
        xy: ``(N, 2)`` float64 positions, m.
        group: ``(N,)`` integer group (track) codes. Rows must be sorted by (group, time), times strictly
            increasing within a group.
        k: half window, samples; the centred window has ``W = min(2k + 1, group size)`` samples, the causal
            one ``W = min(4k + 3, samples up to the row)``, ending at the row.
        causal: one-sided windows ending at each row.

    Returns:
        Dict of ``(N,)`` float64 arrays: ``vx, vy`` (m/s), ``ax, ay`` (m/s^2) and covariance entries
        ``vel_xx, vel_xy, vel_yy`` (m^2/s^2), ``acc_xx, acc_xy, acc_yy`` (m^2/s^4). Values that the window
        cannot determine are NaN (see the module docstring).
    """
    n = len(t_ns)
    nan = np.full(n, np.nan)
    out = {key: nan.copy() for key in ("vx", "vy", "ax", "ay", "vel_xx", "vel_xy", "vel_yy",
                                          "acc_xx", "acc_xy", "acc_yy")}
    if n == 0:
        return out
    idx = np.arange(n)
    starts = np.r_[0, np.flatnonzero(group[1:] != group[:-1]) + 1]
    ends = np.r_[starts[1:], n]
    run = ends - starts
    gid = np.repeat(np.arange(len(starts)), run)
    s, e = starts[gid], ends[gid]
    size = 4 * k + 3 if causal else 2 * k + 1
    if causal:
        w = np.minimum(size, idx - s + 1)  # samples in each row's window, the row last
        lo = idx - w + 1
    else:
        w = np.minimum(size, e - s)
        lo = np.clip(idx - k, s, e - w)
    offs = np.arange(size)
    win = lo[:, None] + offs[None, :]  # (N, W)
    valid = offs[None, :] < w[:, None]
    win = np.where(valid, win, idx[:, None])
    tau = (t_ns[win] - t_ns[:, None]).astype(np.float64) * 1e-9
    # Scale tau to [-1, 1] per window so the normal equations stay well conditioned.
    h = np.where(valid, np.abs(tau), 0.0).max(axis=1)
    h = np.where(h > 0, h, 1.0)
    u = tau / h[:, None]
    vm = valid.astype(np.float64)
    X = xy[win]  # (N, W, 2)

    for deg in (1, 2):
        rows = np.flatnonzero((w >= 2) & (np.minimum(w - 1, 2) == deg))
        if len(rows) == 0:
            continue
        U = np.stack([u[rows] ** j for j in range(deg + 1)], axis=2) * vm[rows][:, :, None]  # (R, W, d+1)
        ata = np.einsum("rwi,rwj->rij", U, U)
        atb = np.einsum("rwi,rwc->ric", U, X[rows] * vm[rows][:, :, None])
        inv = np.linalg.inv(ata)
        coef = np.einsum("rij,rjc->ric", inv, atb)  # (R, d+1, 2)
        hr = h[rows]
        out["vx"][rows], out["vy"][rows] = coef[:, 1, 0] / hr, coef[:, 1, 1] / hr
        resid = (X[rows] - np.einsum("rwi,ric->rwc", U, coef)) * vm[rows][:, :, None]
        dof = w[rows] - (deg + 1)
        ok = dof > 0
        with np.errstate(invalid="ignore", divide="ignore"):
            sxx = np.where(ok, (resid[:, :, 0] ** 2).sum(1) / np.maximum(dof, 1), np.nan)
            sxy = np.where(ok, (resid[:, :, 0] * resid[:, :, 1]).sum(1) / np.maximum(dof, 1), np.nan)
            syy = np.where(ok, (resid[:, :, 1] ** 2).sum(1) / np.maximum(dof, 1), np.nan)
        g1 = inv[:, 1, 1] / hr**2
        out["vel_xx"][rows], out["vel_xy"][rows], out["vel_yy"][rows] = sxx * g1, sxy * g1, syy * g1
        if deg == 2:
            out["ax"][rows], out["ay"][rows] = 2 * coef[:, 2, 0] / hr**2, 2 * coef[:, 2, 1] / hr**2
            g2 = 4 * inv[:, 2, 2] / hr**4
            out["acc_xx"][rows], out["acc_xy"][rows], out["acc_yy"][rows] = sxx * g2, sxy * g2, syy * g2
    return out
