"""A floor's magnetic map for live fusion: the floor's edge maps joined into one
:class:`~estimator.magmap.MagneticMap`, and the rest of a session's fusion context (the device's
MTS calibration, the start pose).

An edge map is one sequence by arc length along its edge, start node to end node. The floor
map chains them: maximal paths of edges through nodes where exactly two *mapped* edges meet
(:func:`edge_chains`), each chain one ``segment`` of the map, so that with
``MatcherSettings.respect_segments`` no matching window spans two chains (their ends do not
adjoin on the floor). An edge walked end to start in its chain is reversed: sample order
reversed and its arc length re-based (B and G are floor-frame already, so unchanged). For a
session with a planned route, the route's edges can go first as one chain of their own
(``first``), so the walk the session is guided along is one continuous sequence.

**Junction segments** (``junction_m`` > 0) follow the chains: windows never span segments,
so a walk that turns (or goes straight on) where chains meet would otherwise never match
there. At every node, each *arm* (a chain leaving the node, up to ``junction_m`` of it) is
paired with every other arm that is not its own chain's continuation through the node: one
extra segment each, the first arm walked into the node, then the second out of it (the
matcher's both-direction search covers the reverse walk). A place then appears in several
segments, so the fusion asks for ``MatcherSettings.rivals_by_position``.

Everything is deterministic (edges by id, chains from the lowest id) and recorded: the
``chains`` of :class:`FloorMap` name each edge's id, map version and direction, so that a
replay or a restart rebuilds exactly the same map (:func:`rebuild_floor_map`) even after a
surveyor stored a new version. The queries are :mod:`maps.repository`'s; the assembly here is
pure.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from estimator.magmap import MagneticMap
from estimator.mts_calibration import MtsCalibration

log = logging.getLogger("lodestone.maps")

FUSION_META_KEY = "fusion_map"
"""The session meta key holding the map a session's fusion uses (``FloorMap.record``)."""

JUNCTION_M = 12.0
"""Each arm of a junction segment: the fusion's 8 m window and a margin, m."""


@dataclass(frozen=True, eq=False)
class EdgeMap:
    """One edge's current map: its id and version, its end nodes (the map runs start → end)."""

    edge_id: int
    version: int
    start_node_id: int
    end_node_id: int
    map: MagneticMap


# A chain: its edges in order, each (edge id, reversed: walked end → start).
Chain = list[tuple[int, bool]]


@dataclass(frozen=True, eq=False)
class FloorMap:
    """The joined map and how it was made: ``chains`` per segment, (edge id, version,
    reversed) in map order (what :func:`rebuild_floor_map` takes)."""

    map: MagneticMap
    chains: list[list[tuple[int, int, bool]]]
    junction_m: float = 0.0
    """Arm length of the junction segments after the chains (0: none)."""
    junctions: list[tuple[int, int, int]] = field(default_factory=list)
    """Per junction segment: (node id, the arm walked in, the arm walked out), an arm as
    ``chain index * 2 + (1 if it leaves its chain's end backwards else 0)``."""

    def record(self) -> dict[str, Any]:
        """JSON for the session's meta (``FUSION_META_KEY``)."""
        return {"chains": [[[e, v, r] for e, v, r in c] for c in self.chains],
                "junction_m": self.junction_m, "samples": len(self.map)}  # fmt: skip


@dataclass(frozen=True, eq=False)
class FusionContext:
    """What a live session's :class:`~estimator.fusion.FusedEstimator` is made with:
    the floor map, the device's MTS calibration (None: uncalibrated), the start pose (floor x,
    y in m and the floor yaw of the estimator frame's x axis in rad; None: unknown start, the
    fusion then searches globally and the poses are uncertain until placed)."""

    floor_map: FloorMap
    mts_calibration: MtsCalibration | None
    initial_pose: tuple[float, float, float] | None
    mts_baseline_m: float | None = None
    """w of the device's MTS as its hello said (None: the fusion's default)."""


def edge_chains(edges: Sequence[tuple[int, int, int]], first: Sequence[Chain] = ()) -> list[Chain]:
    """Maximal paths through nodes of degree 2 of the graph of ``edges`` ((id, start node, end
    node)), each [(edge id, reversed)] in walking order; ``first``, if given, are the first
    chains as they stand (a planned route's mapped stretches) and the rest are chained without
    their edges. Edges are taken by id; a chain starts from its lowest-id edge in that edge's
    own direction."""
    used = {e for c in first for e, _ in c}
    rest = sorted((e for e in edges if e[0] not in used), key=lambda e: e[0])
    by_id = {e[0]: e for e in rest}
    at: dict[int, list[int]] = {}
    for eid, a, b in rest:
        at.setdefault(a, []).append(eid)
        if b != a:
            at.setdefault(b, []).append(eid)
    out: list[Chain] = [list(c) for c in first if c]
    done: set[int] = set()

    def extend(node: int, came: int) -> Chain:
        """From ``node`` (reached over edge ``came``) on through degree-2 nodes."""
        path: Chain = []
        while len(at.get(node, ())) == 2:
            nxt = next(e for e in at[node] if e != came)
            if nxt in done:
                break  # a cycle closed
            done.add(nxt)
            _, a, b = by_id[nxt]
            rev = b == node and a != node
            path.append((nxt, rev))
            node, came = (a if rev else b), nxt
        return path

    for eid, a, b in rest:
        if eid in done:
            continue
        done.add(eid)
        ahead = extend(b, eid)
        behind = extend(a, eid)  # walked away from the start: reversed to precede it
        out.append([(e, not r) for e, r in reversed(behind)] + [(eid, False)] + ahead)
    return out


def reversed_map(m: MagneticMap) -> MagneticMap:
    """The map walked end → start: samples reversed, arc length re-based from the new start."""
    s = m.s_m[-1] - m.s_m[::-1]
    return MagneticMap(np.ascontiguousarray(s), m.position_m[::-1].copy(), m.b_ut[::-1].copy(),
                       m.g5_ut_per_m[::-1].copy(), m.orientation[::-1].copy(),
                       m.quality[::-1].copy(), m.segment[::-1].copy(), m.spacing_m)  # fmt: skip


def chain_arms(edge_maps: Sequence[EdgeMap], chains: Sequence[Chain]
               ) -> dict[int, list[tuple[int, int, int]]]:  # fmt: skip
    """Node id → the arms leaving it: (arm id, chain index, passage), in chain order. A chain
    passing node v leaves it ahead (arm ``2 k``: on along the chain) and behind (``2 k + 1``:
    back along it); its start has only the first, its end only the second. Both arms of one
    passage share its ``passage`` number (they are the chain itself, not a junction)."""
    by_id = {e.edge_id: e for e in edge_maps}
    out: dict[int, list[tuple[int, int, int]]] = {}
    passage = 0
    for k, chain in enumerate(chains):
        nodes: list[int] = []
        for eid, rev in chain:
            e = by_id[eid]
            a, b = (e.end_node_id, e.start_node_id) if rev else (e.start_node_id, e.end_node_id)
            if not nodes:
                nodes.append(a)
            nodes.append(b)
        for j, v in enumerate(nodes):
            if j > 0:
                out.setdefault(v, []).append((2 * k + 1, k, passage))
            if j < len(nodes) - 1:
                out.setdefault(v, []).append((2 * k, k, passage))
            passage += 1
    return out


def assemble_floor_map(edge_maps: Sequence[EdgeMap], chains: Sequence[Chain],
                       with_tensor: bool = False, junction_m: float = 0.0) -> FloorMap:  # fmt: skip
    """The edge maps joined chain by chain (see the module docstring): the arc length runs on
    across the whole map (one spacing between consecutive pieces), ``segment`` is the chain's
    index; then (``junction_m`` > 0) the junction segments of the module docstring, in node
    order. ``with_tensor`` False (the default) leaves G out (NaN), so that the fusion matches on
    B alone, as the sim suite's route maps do: with the surveyed G of the prototype's MTS (w =
    1 cm) the first trials of R1-R3 on the demo floor fused no match at all (docs/deploy.md,
    "Live fusion"). Raises ValueError when the spacings differ or a chain names an unknown
    edge."""
    by_id = {e.edge_id: e for e in edge_maps}
    spacing = {e.map.spacing_m for e in edge_maps}
    if len(spacing) != 1:
        raise ValueError(f"edge maps of one floor must share a spacing, got {sorted(spacing)}")
    sp = spacing.pop()
    pieces: list[tuple[MagneticMap, int]] = []
    record: list[list[tuple[int, int, bool]]] = []
    for k, chain in enumerate(chains):
        rec = []
        for eid, rev in chain:
            if eid not in by_id:
                raise ValueError(f"chain {k} names edge {eid}, which has no map here")
            e = by_id[eid]
            pieces.append((reversed_map(e.map) if rev else e.map, k))
            rec.append((eid, e.version, rev))
        record.append(rec)
    if not pieces:
        raise ValueError("no edge maps to assemble")
    s_parts, offset = [], 0.0
    for m, _ in pieces:
        s_parts.append(m.s_m - m.s_m[0] + offset)
        offset = float(s_parts[-1][-1]) + sp
    take = [np.concatenate([m.position_m for m, _ in pieces]),
            np.concatenate([m.b_ut for m, _ in pieces]),
            np.concatenate([m.g5_ut_per_m if with_tensor else np.full_like(m.g5_ut_per_m, np.nan)
                            for m, _ in pieces]),
            np.concatenate([m.orientation for m, _ in pieces]),
            np.concatenate([m.quality for m, _ in pieces])]  # fmt: skip
    seg = [np.full(len(m), k, dtype=np.int64) for m, k in pieces]
    junctions: list[tuple[int, int, int]] = []
    if junction_m > 0.0:
        # Each arm's map samples walking away from its node (pieces are whole edges, so a
        # passage's node is a piece boundary: index j of the sample the arm starts from).
        starts = np.cumsum([0] + [len(m) for m, _ in pieces])
        firsts: list[int] = [int(starts[i]) for i, (_, k) in enumerate(pieces)
                             if i == 0 or pieces[i - 1][1] != k]  # fmt: skip
        ends = [int(starts[i + 1]) for i, (_, k) in enumerate(pieces)
                if i == len(pieces) - 1 or pieces[i + 1][1] != k]  # fmt: skip
        n_arm = int(round(junction_m / sp)) + 1
        at_node: dict[int, list[int]] = {}  # node → sample index of each passage, in order
        for k, chain in enumerate(chains):
            j = firsts[k]
            for i, (eid, rev) in enumerate(chain):
                e = by_id[eid]
                a, b = (e.end_node_id, e.start_node_id) if rev else (e.start_node_id,
                                                                     e.end_node_id)  # fmt: skip
                if i == 0:
                    at_node.setdefault(a, []).append(j)
                j += len(e.map)
                at_node.setdefault(b, []).append(j)  # the next piece's first sample
        idx_parts: list[NDArray[np.int64]] = []
        for v, arms in sorted(chain_arms(edge_maps, chains).items()):
            js = at_node[v]
            # Passages in chain order, as chain_arms numbers them: the j of each.
            pj = dict(zip(sorted({p for _, _, p in arms}), js, strict=True))
            samples = []
            for arm, k, p in arms:
                j = pj[p]
                if arm % 2 == 0:
                    ix = np.arange(j, min(j + n_arm, ends[k]))
                else:
                    ix = np.arange(j - 1, max(j - 1 - n_arm, firsts[k] - 1), -1)
                samples.append((arm, p, ix))
            for x in range(len(samples)):
                for y in range(x + 1, len(samples)):
                    (a1, p1, i1), (a2, p2, i2) = samples[x], samples[y]
                    if p1 == p2 or len(i1) < 2 or len(i2) < 2:
                        continue  # the chain itself goes through here
                    idx_parts.append(np.concatenate([i1[::-1], i2]))
                    junctions.append((v, a1, a2))
        for ix in idx_parts:
            s_parts.append(offset + sp * np.arange(len(ix)))
            offset = float(s_parts[-1][-1]) + sp
            seg.append(np.full(len(ix), len(chains) + len(seg) - len(pieces), dtype=np.int64))
        if idx_parts:
            take = [np.concatenate([t, *(t[ix] for ix in idx_parts)]) for t in take]
    pos, b_ut, g5, q, quality = take
    joined = MagneticMap(np.concatenate(s_parts), pos, b_ut, g5, q, quality, np.concatenate(seg),
                         sp)  # fmt: skip
    return FloorMap(joined, record, junction_m, junctions)


def floor_map(edge_maps: Sequence[EdgeMap], first: Sequence[tuple[int, bool]] = (),
              junction_m: float = JUNCTION_M) -> FloorMap:  # fmt: skip
    """The floor map of ``edge_maps`` chained by :func:`edge_chains`, ``first`` (a route, edge
    by edge) first: its mapped stretches, each a chain (an unmapped edge splits the route: the
    edges either side of it do not adjoin), longest first; then the junction segments."""
    have = {e.edge_id for e in edge_maps}
    runs: list[Chain] = [[]]
    for f in first:
        if f[0] in have:
            runs[-1].append(f)
        elif runs[-1]:
            runs.append([])
    stretches = sorted((r for r in runs if r), key=lambda r: -len(r))
    ends = [(e.edge_id, e.start_node_id, e.end_node_id) for e in edge_maps]
    return assemble_floor_map(edge_maps, edge_chains(ends, stretches), junction_m=junction_m)


# ------------------------------------------------------------------------- from the database
def floor_edge_maps(db: Any, building_id: int, floor_id: int,
                    versions: Mapping[int, int] | None = None) -> list[EdgeMap]:  # fmt: skip
    """The current map of every edge with both ends on the floor (or the given ``versions``,
    edge id → version); edges without a map, or whose map lacks a magnetic map's arrays or has
    a non-finite feature, are left out (logged)."""
    from maps import repository as repo
    from maps.errors import NotFoundError

    out = []
    for e in repo.list_edges(db, building_id, floor_id):
        if e.start_node.floor_id != floor_id or e.end_node.floor_id != floor_id:
            continue  # a link to another floor: not in this floor's frame
        if versions is not None and e.id not in versions:
            continue
        try:
            row = repo.get_map_version(db, e.id, None if versions is None else versions[e.id])
        except NotFoundError:
            continue
        try:
            m = MagneticMap.from_arrays(repo.map_arrays(row))
        except (ValueError, KeyError) as err:
            log.warning("edge %s map version %s is not a magnetic map: %s", e.id, row.version, err)
            continue
        if len(m) < 2 or not np.all(np.isfinite(m.b_ut)):
            continue
        out.append(EdgeMap(e.id, int(row.version), e.start_node_id, e.end_node_id, m))
    return out


def rebuild_floor_map(db: Any, building_id: int, floor_id: int,
                      record: Mapping[str, Any]) -> FloorMap:  # fmt: skip
    """The exact map a session used (its ``FUSION_META_KEY`` record), whatever is current now."""
    chains = [[(int(e), int(v), bool(r)) for e, v, r in c] for c in record["chains"]]
    versions = {e: v for c in chains for e, v, _ in c}
    got = floor_edge_maps(db, building_id, floor_id, versions)
    if {e.edge_id for e in got} != set(versions):
        missing = sorted(set(versions) - {e.edge_id for e in got})
        raise ValueError(f"the session's map names edges {missing}, whose versions are gone")
    # A record from before the junction segments names none: rebuilt without them.
    fm = assemble_floor_map(got, [[(e, r) for e, _, r in c] for c in chains],
                            junction_m=float(record.get("junction_m", 0.0)))  # fmt: skip
    return fm


def device_mts_calibration(db: Any, device_id: int | None) -> MtsCalibration | None:
    """The device's ``calibration["mts"]`` (``matrix`` (4, 3, 3), ``offset_ut`` (4, 3)), if any."""
    from maps import repository as repo

    if device_id is None:
        return None
    cal = (repo.get_device(db, device_id).calibration or {}).get("mts")
    if not cal:
        return None
    return MtsCalibration.from_arrays({k: np.asarray(v, dtype=np.float64) for k, v in cal.items()})


def session_initial_pose(meta: Mapping[str, Any] | None) -> tuple[float, float, float] | None:
    """The session's ``frame`` as a start pose (origin x, y; yaw), None when the device sent
    none (``frame_given`` false; a session stored before that key had its frame given)."""
    frame = (meta or {}).get("frame")
    if not frame or not (meta or {}).get("frame_given", True):
        return None
    o = frame.get("origin_m") or [0.0, 0.0]
    pose = (float(o[0]), float(o[1]), float(frame.get("yaw_rad") or 0.0))
    return pose if all(math.isfinite(v) for v in pose) else None


def planned_route_chain(db: Any, session: Any) -> Chain:
    """A navigation session's planned route as a chain (edge id, reversed), from the edge its
    start pose lies on to its destination (the shortest route for the walker's profile, as
    guidance plans it); [] without a destination or a known start, or when there is no route."""
    from maps import repository as repo
    from maps.routing import AccessProfile, BuildingGraph, RoutingError

    start = session_initial_pose(session.meta)
    if session.destination_node_id is None or session.kind != "navigation" or start is None:
        return []
    floor = repo.get_floor(db, session.floor_id)
    levels = {f.id: f.level for f in repo.list_floors(db, floor.building_id)}
    graph = BuildingGraph.from_records(levels, repo.list_nodes(db, building_id=floor.building_id),
                                       repo.list_edges(db, floor.building_id))  # fmt: skip
    profile: dict[str, Any] = {}
    if session.walker_id is not None:
        profile = dict(repo.get_walker(db, session.walker_id).profile or {})
    try:
        here = graph.locate(floor.level, start[:2])
        route = graph.route(here, [str(session.destination_node_id)],
                            AccessProfile.from_mapping(profile))  # fmt: skip
    except RoutingError:
        return []
    first_edge = graph.edges[here.edge_id]
    walked_forwards = bool(route.nodes) and route.nodes[0] == first_edge.end
    out: Chain = [(int(here.edge_id), not walked_forwards)]
    out += [(int(e), not fwd) for e, fwd in route.edges if int(e) != out[-1][0]]
    return out


class FloorMapCache:
    """Floor maps already made, for the next session on the same floor: making one (the edge
    maps read and unpacked, chained, the junction segments cut) costs 20-140 ms of CPU on the
    demo floor, and a server opens a session per walker. Keyed by everything the map is made
    of (:func:`floor_map_key`: each edge's id, map version, the content hash of that version,
    its end nodes; the first chain; the junction arm), so a surveyor's new map version, an
    edge re-attached or a route that changes the first chain is a new key and the map is made
    again: a cached map is exactly the map :func:`floor_map` / :func:`rebuild_floor_map` would
    make now. Holds ``size`` maps, the least recently used dropped; thread-safe, and each key
    is made once while other threads asking for it wait (a hundred sessions opening at once
    make it once). The maps' arrays are made read-only: sessions share them."""

    def __init__(self, size: int = 8) -> None:
        self.size = size
        self._maps: OrderedDict[Hashable, FloorMap] = OrderedDict()
        self._lock = threading.Lock()
        self._making: dict[Hashable, threading.Lock] = {}
        self.made = 0  # maps made (cache misses), for tests and diagnostics

    def get(self, key: Hashable, make: Callable[[], FloorMap]) -> FloorMap:
        with self._lock:
            got = self._maps.get(key)
            if got is not None:
                self._maps.move_to_end(key)
                return got
            making = self._making.setdefault(key, threading.Lock())
        with making:
            with self._lock:
                got = self._maps.get(key)
                if got is not None:
                    self._maps.move_to_end(key)
                    return got
            fm = make()
            _read_only(fm.map)
            with self._lock:
                self._maps[key] = fm
                self.made += 1
                while len(self._maps) > self.size:
                    self._maps.popitem(last=False)
                self._making.pop(key, None)
            return fm


def _read_only(m: MagneticMap) -> None:
    for name in ("s_m", "position_m", "b_ut", "g5_ut_per_m", "orientation", "quality", "segment"):
        a = getattr(m, name)
        if isinstance(a, np.ndarray):
            a.flags.writeable = False


EdgeStamps = tuple[tuple[int, int, str, int, int], ...]


def floor_map_key(db: Any, building_id: int, floor_id: int,
                  versions: Mapping[int, int] | None = None) -> EdgeStamps:  # fmt: skip
    """What :func:`floor_edge_maps` would read, without reading the arrays: per edge with both
    ends on the floor and a map (the current one, or the given ``versions``), (edge id, version,
    the version's arrays_sha256, start node id, end node id), by edge id."""
    from maps import repository as repo

    nodes = {n.id: n.floor_id for n in repo.list_nodes(db, building_id=building_id)}
    edges = [e for e in repo.list_edges(db, building_id, floor_id)
             if nodes.get(e.start_node_id) == floor_id and nodes.get(e.end_node_id) == floor_id
             and (versions is None or e.id in versions)]  # fmt: skip
    stamps = repo.map_version_stamps(db, [e.id for e in edges], versions)
    return tuple((e.id, *stamps[e.id], e.start_node_id, e.end_node_id) for e in edges
                 if e.id in stamps)  # fmt: skip


def load_fusion_context(
    db: Any, session: Any, first: Sequence[tuple[int, bool]] | None = None,
    cache: FloorMapCache | None = None,
) -> FusionContext | None:  # fmt: skip
    """A session's fusion context, or None when it is a survey, has no floor, the floor no
    map, or the device said it streams no MTS (``rates_hz`` without ``mts``): the session then
    runs the IMU estimator alone. A session whose meta already records its map
    (``FUSION_META_KEY``: a restart, a resume) gets that exact map back; otherwise the floor's
    current edge maps are chained (``first``, by default the session's planned route
    (:func:`planned_route_chain`), as the first chain) and the caller records
    ``floor_map.record()`` in the session's meta. With a ``cache``, the floor map is taken from
    it when it holds the same map (:class:`FloorMapCache`)."""
    if session.floor_id is None or session.kind == "survey":
        return None
    rates = (session.meta or {}).get("rates_hz")
    if isinstance(rates, dict) and not rates.get("mts"):
        return None  # no MTS: nothing to match
    from maps import repository as repo

    building_id = session.building_id
    if building_id is None:
        building_id = repo.get_floor(db, session.floor_id).building_id
    rec = (session.meta or {}).get(FUSION_META_KEY)
    fid = session.floor_id
    if rec:
        if cache is None:
            fm = rebuild_floor_map(db, building_id, fid, rec)
        else:
            versions = {int(e): int(v) for c in rec["chains"] for e, v, _ in c}
            chains = tuple(tuple((int(e), int(v), bool(r)) for e, v, r in c)
                           for c in rec["chains"])  # fmt: skip
            stamps = floor_map_key(db, building_id, fid, versions)
            key: Hashable = ("record", building_id, fid, stamps, chains,
                             float(rec.get("junction_m", 0.0)))  # fmt: skip
            fm = cache.get(key, lambda: rebuild_floor_map(db, building_id, fid, rec))
    else:
        chain = planned_route_chain(db, session) if first is None else list(first)
        if cache is None:
            maps_ = floor_edge_maps(db, building_id, fid)
            if not maps_:
                return None
            fm = floor_map(maps_, chain)
        else:
            edges = floor_map_key(db, building_id, fid)
            if not edges:
                return None
            versions = {e[0]: e[1] for e in edges}

            def make() -> FloorMap:
                # The versions the key names (a version stored since is another key).
                maps_ = floor_edge_maps(db, building_id, fid, versions)
                if not maps_:
                    raise _NoMapError
                return floor_map(maps_, chain)

            key = ("current", building_id, fid, edges,
                   tuple((int(e), bool(r)) for e, r in chain), JUNCTION_M)  # fmt: skip
            try:
                fm = cache.get(key, make)
            except _NoMapError:
                return None  # every map on the floor unusable (floor_edge_maps logged why)
    w = (session.meta or {}).get("mts_baseline_m")
    return FusionContext(fm, device_mts_calibration(db, session.device_id),
                         session_initial_pose(session.meta),
                         float(w) if isinstance(w, int | float) and w > 0 else None)  # fmt: skip


class _NoMapError(Exception):
    """No usable edge map on the floor (load_fusion_context's cached path)."""
