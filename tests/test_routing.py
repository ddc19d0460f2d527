"""Routes over the demo building's network: destinations by name and kind, access profiles
(step-free avoids stairs, minimum width, tactile paving), floors through elevators and stairs,
the same graph from GeoJSON and from repository-shaped rows, and Dijkstra's cost equal to the
brute-force optimum on small random graphs."""

from __future__ import annotations

import itertools
import math
from types import SimpleNamespace
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estimator.sim.building import building_geojson, demo_building
from maps.repository import EDGE_ATTRIBUTES
from maps.routing import (
    AccessProfile,
    BuildingGraph,
    GraphEdge,
    GraphNode,
    RoutingError,
    path_cost_m,
)


@pytest.fixture(scope="module")
def graph() -> BuildingGraph:
    return BuildingGraph.from_geojson(building_geojson(demo_building()))


def test_destinations_by_name_and_kind(graph: BuildingGraph) -> None:
    assert graph.resolve("Room C127") == ("r-c127",)
    assert graph.resolve("room c127") == ("r-c127",)
    assert set(graph.resolve("nearest elevator")) == {"e-1", "e-2"}
    assert set(graph.resolve("exit")) == {"n-north-entrance", "n-east-entrance"}
    assert graph.route("j-nc", "nearest elevator").destination == "e-1"
    assert graph.route("r-c127", "exit").destination == "n-north-entrance"
    assert graph.route("p-restroom", "exit").destination == "n-east-entrance"
    with pytest.raises(RoutingError, match="ambiguous"):
        graph.resolve("Room N")
    with pytest.raises(RoutingError, match="no place"):
        graph.resolve("Room Z999")


def test_thesis_routes_lengths(graph: BuildingGraph) -> None:
    b = demo_building()
    for name, length in (("R1", 119.0), ("R2", 98.0), ("R3", 105.0)):
        r = graph.route_through(b.route(name).nodes)
        assert r.length_m == pytest.approx(length, abs=0.01)
    r1 = graph.route("n-north-entrance", "Room C127")
    assert r1.nodes == b.route("R1").nodes  # the shortest way is the thesis's R1


def test_step_free_avoids_the_stairs(graph: BuildingGraph) -> None:
    default = graph.route("n-north-entrance", "Room N235")
    assert default.uses(graph, "stairs") and [leg.level for leg in default.legs] == [1, 2]
    for prof in (AccessProfile(step_free=True), AccessProfile(avoid_stairs=True)):
        r = graph.route("n-north-entrance", "Room N235", prof)
        assert not r.uses(graph, "stairs") and r.uses(graph, "elevator")
        assert [leg.level for leg in r.legs] == [1, 2]
        assert r.legs[0].features[-1].kind == "transition"
        assert r.legs[0].features[-1].detail == "elevator"
    r = graph.route("n-north-entrance", "Room N235")
    t = r.legs[0].features[-1]
    assert (t.detail, t.to_level, t.steps, t.side) == ("stairs", 2, 22, "up")


def test_min_width_and_slope_are_hard_limits(graph: BuildingGraph) -> None:
    with pytest.raises(RoutingError, match="no route"):
        graph.route("n-north-entrance", "Room C127", AccessProfile(min_width_m=1.0))
    r = graph.route("n-north-entrance", "j-el", AccessProfile(min_width_m=2.0))
    assert all((graph.edges[e].width_m or 9) >= 2.0 for e, _ in r.edges)
    with pytest.raises(RoutingError, match="no route"):  # the loop corridors are 2.0 m wide
        graph.route("n-north-entrance", "j-el", AccessProfile(min_width_m=2.2))
    with pytest.raises(RoutingError, match="no route"):  # the east entrance ramp is 2 %
        graph.route("j-nc", "East entrance", AccessProfile(max_slope=0.01))
    assert graph.route("j-nc", "East entrance", AccessProfile(max_slope=0.05)).length_m > 0


def test_prefer_tactile_takes_the_tactile_way() -> None:
    n = [
        GraphNode(k, k, "junction", 1, xy)
        for k, xy in (("a", (0.0, 0.0)), ("b", (10.0, 0.0)), ("c", (5.0, 4.0)))
    ]
    e = [
        GraphEdge("ab", "a", "b", 1, 1, ((0.0, 0.0), (10.0, 0.0))),
        GraphEdge("ac", "a", "c", 1, 1, ((0.0, 0.0), (5.0, 4.0)), tactile_paving=True),
        GraphEdge("cb", "c", "b", 1, 1, ((5.0, 4.0), (10.0, 0.0)), tactile_paving=True),
    ]
    g = BuildingGraph(n, e)
    assert g.route("a", "b").nodes == ("a", "b")
    assert g.route("a", "b", AccessProfile(prefer_tactile=True)).nodes == ("a", "c", "b")


def test_from_a_location_with_heading_avoids_needless_u_turns(graph: BuildingGraph) -> None:
    loc = graph.locate(1, (33.5, 40.2))
    assert loc.edge_id == "e-n-2" and loc.distance_m == pytest.approx(0.2)
    west = graph.route(loc, "Room C127", heading_rad=math.pi)
    east = graph.route(loc, "Room C127", heading_rad=0.0)
    assert west.nodes[0] == east.nodes[0] == "j-nc"  # 3.5 m back beats 70 m round the loop
    assert east.cost_m == pytest.approx(west.cost_m + 10.0)
    far = graph.locate(1, (58.0, 40.0))
    assert graph.route(far, "Room C127", heading_rad=0.0).nodes[0] == "j-ne"


def test_geojson_and_repository_rows_give_the_same_graph(graph: BuildingGraph) -> None:
    doc = building_geojson(demo_building())
    floors = {1: 1, 2: 2}
    ids: dict[str, int] = {}
    nodes, edges = [], []
    for f in doc["features"]:
        p = f["properties"]
        if p["feature_type"] == "node":
            ids[f["id"]] = len(ids) + 1
            nodes.append(
                SimpleNamespace(
                    id=ids[f["id"]],
                    floor_id=p["level"],
                    name=p["name"],
                    kind=p["kind"],
                    x_m=p["x_m"],
                    y_m=p["y_m"],
                )
            )
    for i, f in enumerate(doc["features"]):
        p = f["properties"]
        if p["feature_type"] == "edge":
            # The row carries the repository's edge fields (its free-form attributes aside).
            kw: dict[str, Any] = {k: p[k] for k in EDGE_ATTRIBUTES if k != "attributes"}
            edges.append(
                SimpleNamespace(
                    id=i, start_node_id=ids[p["start_node"]], end_node_id=ids[p["end_node"]], **kw
                )
            )
    g2 = BuildingGraph.from_records(floors, nodes, edges)
    a = graph.route("n-north-entrance", "Room N235", AccessProfile(step_free=True))
    b = g2.route(str(ids["n-north-entrance"]), "Room N235", AccessProfile(step_free=True))
    assert b.cost_m == pytest.approx(a.cost_m)
    assert [g2.nodes[n].name for n in b.nodes] == [graph.nodes[n].name for n in a.nodes]


def test_profile_from_walker_json() -> None:
    p = AccessProfile.from_mapping({"step_free": True, "min_width_m": 1.2, "other": "x"})
    assert p.step_free and p.min_width_m == 1.2
    with pytest.raises(RoutingError, match="profile.step_free"):
        AccessProfile.from_mapping({"step_free": "yes"})
    with pytest.raises(RoutingError, match="profile.min_width_m"):
        AccessProfile.from_mapping({"min_width_m": -1})


@st.composite
def small_graphs(draw: st.DrawFn) -> tuple[BuildingGraph, AccessProfile]:
    n = draw(st.integers(3, 7))
    xy = [(draw(st.floats(0, 30)), draw(st.floats(0, 30))) for _ in range(n)]
    nodes = [GraphNode(f"n{i}", f"N{i}", "junction", 1, xy[i]) for i in range(n)]
    pairs = draw(
        st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)), min_size=1, max_size=14)
    )
    edges = []
    for k, (a, b) in enumerate(pairs):
        if a == b:
            continue
        edges.append(
            GraphEdge(
                f"e{k}",
                f"n{a}",
                f"n{b}",
                1,
                1,
                (xy[a], xy[b]),
                width_m=draw(st.sampled_from([None, 0.8, 1.5, 2.4])),
                steps=draw(st.sampled_from([0, 0, 0, 3])),
                stairs=draw(st.booleans()),
                tactile_paving=draw(st.booleans()),
                bidirectional=draw(st.booleans()),
            )
        )
    prof = AccessProfile(
        step_free=draw(st.booleans()),
        avoid_stairs=draw(st.booleans()),
        prefer_tactile=draw(st.booleans()),
        min_width_m=draw(st.sampled_from([None, 1.0, 2.0])),
    )
    return BuildingGraph(nodes, edges), prof


@settings(max_examples=150, deadline=None, derandomize=True)
@given(small_graphs())
def test_dijkstra_is_optimal_against_brute_force(case: tuple[BuildingGraph, AccessProfile]) -> None:
    g, prof = case
    ids = sorted(g.nodes)
    src, dst = ids[0], ids[-1]
    best = math.inf
    others = [i for i in ids if i not in (src, dst)]
    for k in range(len(others) + 1):
        for mid in itertools.permutations(others, k):
            best = min(best, path_cost_m(g, (src, *mid, dst), prof))
    if math.isinf(best):
        with pytest.raises(RoutingError):
            g.route(src, [dst], prof)
        return
    r = g.route(src, [dst], prof)
    assert r.cost_m == pytest.approx(best, rel=1e-9, abs=1e-9)
    assert path_cost_m(g, r.nodes, prof) == pytest.approx(r.cost_m)
