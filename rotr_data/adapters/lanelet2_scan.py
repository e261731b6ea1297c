"""The XML pre-scan of a Lanelet2 OSM map (:func:`prescan`): origin candidates, ``local_x``/``local_y`` use,
``intersection_area`` ways, and the checks and repairs of dangling references that lanelet2's loader does not
make (see :mod:`rotr_data.adapters.lanelet2_osm`)."""

from __future__ import annotations

import pyexpat
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rotr_data.errors import InputError, MapError


@dataclass
class Scan:
    """What the XML pre-scan learnt: origin candidates, local_xy use and intersection_area ways."""

    mean_latlon: tuple[float, float] | None
    local_xy: bool
    intersection_areas: dict[int, list[int]] = field(default_factory=dict)
    """intersection_area way id -> node ids (closed: first == last)."""
    warnings: list[str] = field(default_factory=list)
    repaired_xml: bytes | None = None


def _tags(el: ET.Element) -> dict[str, str]:
    return {t.get("k", ""): t.get("v", "") for t in el.findall("tag")}


def _int(el: ET.Element, key: str, path: Path) -> int:
    """An integer attribute (id, ref), or MapError naming the element."""
    v = el.get(key)
    try:
        return int(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise MapError(f"{path}: {el.tag} {el.get('id', '?')!s}: attribute {key}={v!r} is not an integer") from None


def _finite(el: ET.Element, key: str, value: str | None, path: Path) -> float:
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        x = float("nan")
    if not np.isfinite(x):
        raise MapError(f"{path}: {el.tag} {el.get('id', '?')}: {key}={value!r} is not a finite number")
    return x


class _NeedsFullScanError(Exception):
    """The quick pre-scan met something that the full pre-scan must report or repair."""


def prescan(path: Path) -> Scan:
    """Parse the OSM XML, raise on unrepairable dangling references, repair the rest (see module doc).

    A map without defects (the usual case) is checked by :func:`_prescan_clean` in one expat pass and a few
    bulk checks; a map with any defect goes through :func:`_prescan_full` on the ``xml.etree`` tree, one
    element at a time, which names the first bad element and repairs what it can.
    """
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot parse OSM XML: {exc}") from None
    try:
        return _prescan_clean(data)
    except (_NeedsFullScanError, ValueError, TypeError, OverflowError, LookupError, pyexpat.ExpatError):
        pass
    try:
        tree = ET.parse(path)
    except (OSError, ET.ParseError, LookupError, ValueError) as exc:  # LookupError: unknown XML encoding
        raise InputError(f"{path}: cannot parse OSM XML: {exc}") from None
    return _prescan_full(path, tree.getroot())


_Record = list[Any]
"""One OSM element of :func:`_osm_records`: ``[kind, id, ...]``, its tags last (dict, the last value of a key wins)."""


def _osm_records(data: bytes) -> tuple[list[_Record], list[_Record], list[_Record]]:
    """The nodes ``[kind, id, lat, lon, tags]``, ways ``[kind, id, nd refs, tags]`` and relations ``[kind, id,
    members (type, ref, role), tags]`` of an OSM document, in document order, attribute values as strings (None
    when absent), from one expat pass without building a tree.

    They are what ``xml.etree`` gives for ``root.iter("node")`` etc. and their ``tag`` / ``nd`` / ``member``
    children: elements are matched anywhere by their plain name (the namespace separator makes a namespaced
    name another name, as in ``xml.etree``), children only directly below their element.
    """
    nodes: list[_Record] = []
    ways: list[_Record] = []
    rels: list[_Record] = []
    stack: list[_Record | None] = []  # per open element: its record, None for the other elements
    push, pop = stack.append, stack.pop

    def start(name: str, attrs: dict[str, str]) -> None:
        if name == "tag":
            if stack and (parent := stack[-1]) is not None:
                parent[-1][attrs.get("k", "")] = attrs.get("v", "")
            push(None)
        elif name == "nd":
            if stack and (parent := stack[-1]) is not None and parent[0] == "way":
                parent[2].append(attrs.get("ref"))
            push(None)
        elif name == "member":
            if stack and (parent := stack[-1]) is not None and parent[0] == "relation":
                parent[2].append((attrs.get("type"), attrs.get("ref"), attrs.get("role")))
            push(None)
        elif name == "node":
            rec = ["node", attrs.get("id"), attrs.get("lat"), attrs.get("lon"), {}]
            nodes.append(rec)
            push(rec)
        elif name == "way":
            rec = ["way", attrs.get("id"), [], {}]
            ways.append(rec)
            push(rec)
        elif name == "relation":
            rec = ["relation", attrs.get("id"), [], {}]
            rels.append(rec)
            push(rec)
        else:
            push(None)

    parser = pyexpat.ParserCreate(namespace_separator="}")  # xml.etree's separator
    parser.StartElementHandler = start
    parser.EndElementHandler = lambda name: pop()
    parser.Parse(data, True)
    return nodes, ways, rels


def _prescan_clean(data: bytes) -> Scan:
    """What :func:`_prescan_full` returns for a map it neither rejects nor repairs, computed from one expat pass
    (:func:`_osm_records`) and bulk checks (``map(int, ...)``, ``map(float, ...)``, set tests) instead of
    per-element checks on a tree; raises :class:`_NeedsFullScanError` (or the ``ValueError`` / ``TypeError`` of
    a bad number, or expat's error) as soon as anything would make :func:`_prescan_full` raise, warn or modify
    the tree. A document with a DTD goes to the full scan (entities and default attributes are the tree
    parser's business)."""
    if b"<!DOCTYPE" in data:
        raise _NeedsFullScanError
    node_el, way_el, rel_el = _osm_records(data)
    # int()/float() of the attribute strings, as _int/_finite do; a bad one raises here (-> the full scan).
    nodes = dict(zip(map(int, [n[1] for n in node_el]), node_el))
    ways = dict(zip(map(int, [w[1] for w in way_el]), way_el))
    rels = dict(zip(map(int, [r[1] for r in rel_el]), rel_el))
    node_list = list(nodes.values())
    lat_s = [n[2] for n in node_list]
    lon_s = [n[3] for n in node_list]
    lats = np.array(list(map(float, [v for v in lat_s if v is not None])), dtype=np.float64)
    lons = np.array(list(map(float, [v for v in lon_s if v is not None])), dtype=np.float64)
    if not (np.isfinite(lats).all() and np.isfinite(lons).all()):
        raise _NeedsFullScanError
    node_tags = [n[4] for n in node_list]
    values = [tg[k] for tg in node_tags for k in ("local_x", "local_y", "local_z", "ele") if k in tg]
    if not np.isfinite(np.array(list(map(float, values)), dtype=np.float64)).all():
        raise _NeedsFullScanError
    if (len(lats) and np.abs(lats).max() > 90) or (len(lons) and np.abs(lons).max() > 180):
        raise _NeedsFullScanError
    n_local = sum(1 for tg in node_tags if "local_x" in tg and "local_y" in tg)
    if 0 < n_local < len(nodes) or (n_local == 0 and len(lats) < len(nodes)):
        raise _NeedsFullScanError
    mean = (float(np.mean(lats)), float(np.mean(lons))) if len(lats) else None

    way_refs = {wid: list(map(int, w[2])) for wid, w in ways.items()}
    if not nodes.keys() >= {r for refs in way_refs.values() for r in refs}:
        raise _NeedsFullScanError
    pools: dict[str, dict[int, _Record]] = {"node": nodes, "way": ways, "relation": rels}
    for rel in rels.values():
        members = rel[2]
        refs = list(map(int, [m[1] for m in members]))
        if rel[3].get("type", "") == "lanelet":
            roles = [m[2] for m in members]
            for role in ("left", "right"):
                if roles.count(role) != 1:
                    raise _NeedsFullScanError
                k = roles.index(role)
                if members[k][0] != "way" or refs[k] not in ways or len(way_refs[refs[k]]) < 2:
                    raise _NeedsFullScanError
            if any(ref not in pools.get(m[0] or "", {}) for m, ref, role in zip(members, refs, roles)
                   if role not in ("left", "right")):
                raise _NeedsFullScanError
        elif any(ref not in pools.get(m[0] or "", {}) for m, ref in zip(members, refs)):
            raise _NeedsFullScanError

    areas: dict[int, list[int]] = {}
    for wid in sorted(ways):
        if ways[wid][3].get("type") != "intersection_area":
            continue
        refs = way_refs[wid]
        if len(set(refs)) < 3 or refs[0] != refs[-1]:
            raise _NeedsFullScanError
        areas[wid] = refs
    return Scan(mean_latlon=mean, local_xy=n_local > 0, intersection_areas=areas)


def _prescan_full(path: Path, root: ET.Element) -> Scan:
    """The pre-scan element by element: raises naming the first bad element, repairs and counts the rest."""
    nodes = {_int(n, "id", path): n for n in root.iter("node")}
    ways = {_int(w, "id", path): w for w in root.iter("way")}
    rels = {_int(r, "id", path): r for r in root.iter("relation")}
    warnings: list[str] = []
    modified = False

    # Numbers are checked here, naming the node, rather than failing later inside lanelet2 or numpy.
    lats = [_finite(n, "lat", n.get("lat"), path) for n in nodes.values() if n.get("lat") is not None]
    lons = [_finite(n, "lon", n.get("lon"), path) for n in nodes.values() if n.get("lon") is not None]
    for n in nodes.values():
        tags = _tags(n)
        for key in ("local_x", "local_y", "local_z", "ele"):
            if key in tags:
                _finite(n, key, tags[key], path)
    if (lats and max(abs(x) for x in lats) > 90) or (lons and max(abs(x) for x in lons) > 180):
        raise MapError(f"{path}: node latitudes/longitudes outside [-90, 90] x [-180, 180]")
    mean = (float(np.mean(lats)), float(np.mean(lons))) if lats else None
    n_local = sum(1 for n in nodes.values() if {"local_x", "local_y"} <= _tags(n).keys())
    if 0 < n_local < len(nodes):
        bad = min(i for i, n in nodes.items() if not {"local_x", "local_y"} <= _tags(n).keys())
        raise MapError(f"{path}: {n_local} of {len(nodes)} nodes have local_x/local_y, node {bad} has not")
    if n_local == 0 and len(lats) < len(nodes):
        bad = min(i for i, n in nodes.items() if n.get("lat") is None or n.get("lon") is None)
        raise MapError(f"{path}: node {bad} has no lat/lon")

    for wid in sorted(ways):
        for nd in ways[wid].findall("nd"):
            ref = _int(nd, "ref", path)
            if ref not in nodes:
                raise MapError(f"{path}: way {wid} references missing node {ref}")

    dropped: dict[str, int] = {}
    for rid in sorted(rels):
        rel = rels[rid]
        rtype = _tags(rel).get("type", "")
        if rtype == "lanelet":
            for role in ("left", "right"):
                mem = [m for m in rel.findall("member") if m.get("role") == role]
                if len(mem) != 1:
                    raise MapError(f"{path}: lanelet {rid} has {len(mem)} '{role}' members, expected 1")
                ref = _int(mem[0], "ref", path)
                if mem[0].get("type") != "way" or ref not in ways:
                    raise MapError(f"{path}: lanelet {rid}: {role} way {ref} is missing")
                if len(ways[ref].findall("nd")) < 2:
                    raise MapError(f"{path}: lanelet {rid}: {role} way {ref} has fewer than 2 nodes")
        for m in list(rel.findall("member")):
            ref, mtype = _int(m, "ref", path), m.get("type")
            if rtype == "lanelet" and m.get("role") in ("left", "right"):
                continue
            pool = {"node": nodes, "way": ways, "relation": rels}.get(mtype or "", {})
            if ref not in pool:
                rel.remove(m)
                modified = True
                key = f"{rtype or 'relation'} members"
                dropped[key] = dropped.get(key, 0) + 1
    for key, count in sorted(dropped.items()):
        warnings.append(f"{count} {key} referencing missing elements dropped")

    areas: dict[int, list[int]] = {}
    n_closed = 0
    for wid in sorted(ways):
        w = ways[wid]
        if _tags(w).get("type") != "intersection_area":
            continue
        refs = [_int(nd, "ref", path) for nd in w.findall("nd")]
        if len(set(refs)) < 3:
            raise MapError(f"{path}: intersection_area way {wid} has fewer than 3 distinct nodes")
        if refs[0] != refs[-1]:
            refs.append(refs[0])
            n_closed += 1
        areas[wid] = refs
    if n_closed:
        warnings.append(f"{n_closed} unclosed intersection_area ways closed")
    repaired = ET.tostring(root, encoding="utf-8", xml_declaration=True) if modified else None
    return Scan(mean_latlon=mean, local_xy=n_local > 0, intersection_areas=areas, warnings=warnings,
                 repaired_xml=repaired)



__all__ = ["Scan", "prescan"]
