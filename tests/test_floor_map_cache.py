"""maps.floor_map.FloorMapCache: a fused session's floor map made once per floor and edge map
versions, exactly the map made without the cache, and made again after a surveyor's edit."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sqlalchemy.orm import Session

from maps.floor_map import FUSION_META_KEY, FloorMapCache, FusionContext, load_fusion_context


@pytest.fixture(scope="module")
def floor(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Any, dict[str, int]]]:
    """A SQLite database with the demo building, R1's surveyed edge maps and a device."""
    from app.demo_survey import survey_demo_floor
    from estimator.sim.building import building_geojson, demo_building
    from maps import repository as repo
    from maps.db import make_engine, session_factory, upgrade
    from maps.formats.geojson import import_building

    path: Path = tmp_path_factory.mktemp("floor-map-cache") / "lodestone.db"
    engine = make_engine(f"sqlite:///{path}")
    upgrade(engine)
    factory = session_factory(engine)
    with factory() as db:
        b = import_building(db, building_geojson(demo_building()), author="test")
        f = repo.list_floors(db, b.id)[0]
        survey_demo_floor(db, b.id, f.id, routes=("R1",))
        device, _ = repo.create_device(db, "cache-test")
        db.commit()
        ids = {"building_id": b.id, "floor_id": f.id, "device_id": device.id}
    try:
        yield factory, ids
    finally:
        engine.dispose()


def _session(db: Session, ids: dict[str, int], meta: dict[str, Any] | None = None) -> Any:
    from maps import repository as repo

    rates = {"rates_hz": {"imu": 200.0, "mts": 100.0}}
    return repo.create_session(db, kind="navigation", device_id=ids["device_id"],
                               floor_id=ids["floor_id"], building_id=ids["building_id"],
                               meta={**rates, **(meta or {})})  # fmt: skip


def _same_map(a: FusionContext | None, b: FusionContext | None) -> None:
    assert a is not None and b is not None
    assert a.floor_map.record() == b.floor_map.record()
    assert a.floor_map.junctions == b.floor_map.junctions
    ma, mb = a.floor_map.map.to_arrays(), b.floor_map.map.to_arrays()
    assert set(ma) == set(mb)
    for k in ma:
        np.testing.assert_array_equal(ma[k], mb[k], err_msg=k)


def test_sessions_on_one_floor_share_one_map_equal_to_the_uncached_one(
    floor: tuple[Any, dict[str, int]],
) -> None:
    factory, ids = floor
    cache = FloorMapCache()
    with factory() as db:
        s1, s2 = _session(db, ids), _session(db, ids)
        a = load_fusion_context(db, s1, cache=cache)
        b = load_fusion_context(db, s2, cache=cache)
        _same_map(a, load_fusion_context(db, s1))
        assert a is not None and b is not None
        assert b.floor_map is a.floor_map and cache.made == 1
        # Shared between sessions: nobody may write into it.
        with pytest.raises(ValueError):
            a.floor_map.map.b_ut[0, 0] = 0.0
        db.rollback()


def test_a_new_map_version_is_a_new_map_and_a_recorded_map_stays_the_old_one(
    floor: tuple[Any, dict[str, int]],
) -> None:
    from maps import repository as repo

    factory, ids = floor
    cache = FloorMapCache()
    with factory() as db:
        old = load_fusion_context(db, _session(db, ids), cache=cache)
        assert old is not None
        rec = old.floor_map.record()
        edge_id, version, _ = rec["chains"][0][0]
        arrays = repo.map_arrays(repo.get_map_version(db, edge_id))
        arrays["b_ut"] = arrays["b_ut"] + 5.0  # a surveyor's new version of one edge
        repo.add_map_version(db, edge_id, arrays, author="test", source="survey")
        db.flush()
        new = load_fusion_context(db, _session(db, ids), cache=cache)
        assert new is not None and cache.made == 2
        _same_map(new, load_fusion_context(db, _session(db, ids)))
        assert new.floor_map.record()["chains"][0][0][:2] == [edge_id, version + 1]
        assert not np.array_equal(new.floor_map.map.b_ut, old.floor_map.map.b_ut)
        # A session that recorded the old map (a restart, a replay) gets exactly that back.
        resumed = _session(db, ids, {FUSION_META_KEY: rec})
        again = load_fusion_context(db, resumed, cache=cache)
        _same_map(again, old)
        _same_map(again, load_fusion_context(db, resumed))
        assert cache.made == 3  # the recorded map is its own key
        assert load_fusion_context(db, resumed, cache=cache).floor_map is again.floor_map  # type: ignore[union-attr]
        db.rollback()


def test_the_cache_holds_at_most_its_size() -> None:
    from maps.floor_map import FloorMap

    cache = FloorMapCache(size=2)
    made: list[int] = []

    def make(k: int) -> FloorMap:
        from tests.test_floor_map import _map

        made.append(k)
        return FloorMap(_map(5, 0.0, 1.0, 10.0 * k), [[(k, 1, False)]])

    for k in (1, 2, 1, 3, 1, 2):
        cache.get(k, lambda k=k: make(k))  # type: ignore[misc]
    # 1 made, 2 made, 1 held, 3 made (2 dropped: least recently used), 1 held, 2 made again.
    assert made == [1, 2, 3, 2] and cache.made == 4


def test_an_estimator_process_is_sent_each_floor_map_once_and_drops_what_the_server_says() -> None:
    from app.ingest.compute import MAPS_PER_PROCESS, Sessions, _Child
    from maps.floor_map import FloorMap
    from tests.test_floor_map import _map

    child, sessions = _Child(0), Sessions()  # the server's end of a process, and the process's
    maps = [FloorMap(_map(5, 0.0, 1.0, 10.0 * k), [[(k, 1, False)]])
            for k in range(MAPS_PER_PROCESS + 1)]  # fmt: skip

    def ctx(fm: FloorMap) -> FusionContext:
        return FusionContext(fm, None, (1.0, 2.0, 0.5), 0.01)

    first = child.by_ref(ctx(maps[0]))
    again = child.by_ref(ctx(maps[0]))
    assert first.floor_map is maps[0] and again.floor_map is None and again.ref == first.ref
    got = [sessions.context(first), sessions.context(again)]
    assert all(c.floor_map is maps[0] for c in got)
    assert got[1].initial_pose == (1.0, 2.0, 0.5) and got[1].mts_baseline_m == 0.01
    for fm in maps[1:]:  # one more than a process keeps: the least recently sent is dropped
        sessions.context(child.by_ref(ctx(fm)))
    assert id(maps[0]) not in sessions.maps and len(sessions.maps) == MAPS_PER_PROCESS
    assert set(sessions.maps) == set(child.maps)
    resent = child.by_ref(ctx(maps[0]))  # dropped there, so sent whole again
    assert resent.floor_map is maps[0] and sessions.context(resent).floor_map is maps[0]
    assert set(sessions.maps) == set(child.maps)
