"""Floor-plan uploads (limits, content sniffing, generated names) and the one error shape:
every refusal names the field and the reason, and changes nothing stored."""

from __future__ import annotations

import io
import re
from pathlib import Path
from typing import Any

import pytest
from PIL import Image

from maps import repository as repo
from maps.models import RouteEdge
from tests.conftest import Api


def _image(fmt: str, size: tuple[int, int] = (64, 48)) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", size, (10, 20, 30)).save(buf, format=fmt)
    return buf.getvalue()


@pytest.fixture
def floor(api: Api) -> tuple[dict[str, str], int]:
    h = api.user("sam", "surveyor")
    b = repo.create_building(api.db, "Plans")
    f = repo.create_floor(api.db, b.id, 0)
    api.db.commit()
    return h, f.id


def _plan_dir(api: Api) -> Path:
    app: Any = api.client.app
    return Path(app.state.plan_store.root)


@pytest.mark.parametrize(("fmt", "content_type"), [("PNG", "image/png"), ("JPEG", "image/jpeg")])
def test_upload_is_stored_under_a_generated_name(
    api: Api, floor: tuple[dict[str, str], int], fmt: str, content_type: str
) -> None:
    h, fid = floor
    data = _image(fmt)
    r = api.client.put(f"/api/floors/{fid}/plan", headers=h,
                       files={"file": ("../../etc/passwd", data, "text/plain")})
    assert r.status_code == 200, r.text
    out = r.json()
    assert (out["plan_content_type"], out["plan_width_px"], out["plan_height_px"]) == (
        content_type, 64, 48)
    files = list(_plan_dir(api).iterdir())
    assert len(files) == 1 and re.fullmatch(r"[0-9a-f]{32}\.(png|jpg)", files[0].name)
    got = api.client.get(out["plan_url"], headers=h)
    assert got.content == data and got.headers["content-type"] == content_type
    assert got.headers["x-content-type-options"] == "nosniff"
    # Replacing the plan removes the old file.
    r = api.client.put(f"/api/floors/{fid}/plan", headers=h,
                       files={"file": ("p.png", _image("PNG", (8, 8)), "image/png")})
    assert r.status_code == 200
    assert len(list(_plan_dir(api).iterdir())) == 1


def _gif() -> bytes:
    buf = io.BytesIO()
    Image.new("P", (4, 4)).save(buf, format="GIF")
    return buf.getvalue()


def _truncated_png() -> bytes:
    return _image("PNG", (200, 200))[:60]


def _bomb() -> bytes:  # small file, huge declared size: refused from the header
    return _image("PNG", (3000, 2000))


@pytest.mark.parametrize(("data", "status", "reason"), [
    (b"", 422, "empty"),
    (b"GIF89a" + b"\0" * 20, 422, "not a PNG or JPEG"),
    (_gif(), 422, "not a PNG or JPEG"),
    (b"<svg xmlns='http://www.w3.org/2000/svg'/>", 422, "not a PNG or JPEG"),
    (b"\x89PNG\r\n\x1a\n" + b"garbage" * 10, 422, "not a readable PNG"),
    (_truncated_png(), 422, "not a readable PNG"),
    (b"\xff\xd8\xff" + _image("PNG")[3:], 422, "JPEG"),  # JPEG magic, PNG body
    (_bomb(), 422, "more than the limit"),
    (b"\x89PNG\r\n\x1a\n" + b"\0" * (2 * 1024 * 1024), 413, "larger than the limit"),
])
def test_bad_uploads_are_refused_and_nothing_is_stored(
    api: Api, floor: tuple[dict[str, str], int], data: bytes, status: int, reason: str
) -> None:
    h, fid = floor
    r = api.client.put(f"/api/floors/{fid}/plan", headers=h,
                       files={"file": ("plan.png", data, "image/png")})
    assert r.status_code == status, r.text
    err = r.json()["detail"][0]
    assert err["loc"] == ["body", "file"] and reason in err["msg"], err
    assert not _plan_dir(api).exists() or list(_plan_dir(api).iterdir()) == []
    assert api.client.get(f"/api/floors/{fid}", headers=h).json()["plan_url"] is None


def test_upload_without_a_file_names_the_field(
    api: Api, floor: tuple[dict[str, str], int]
) -> None:
    h, fid = floor
    r = api.client.put(f"/api/floors/{fid}/plan", headers=h, data={"other": "x"})
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == ["body", "file"]


def _post(api: Api, h: dict[str, str], path: str, body: Any) -> tuple[int, dict[str, Any]]:
    if isinstance(body, bytes):
        r = api.client.post(path, headers={**h, "content-type": "application/json"},
                            content=body)
    else:
        r = api.client.post(path, headers=h, json=body)
    return r.status_code, r.json()


@pytest.mark.parametrize(("body", "loc"), [
    ({"name": "a\x00b"}, ["body", "name"]),
    (b'{"name": "\\ud800"}', ["body", "name"]),  # a lone surrogate, JSON-escaped
    ({"name": ""}, ["body", "name"]),
    ({"name": "x" * 201}, ["body", "name"]),
    ({"name": "ok", "colour": "red"}, ["body", "colour"]),
    ({"name": "ok", "origin_lat_deg": 91}, ["body", "origin_lat_deg"]),
    ({"name": "ok", "origin_lat_deg": "north"}, ["body", "origin_lat_deg"]),
    ({}, ["body", "name"]),
])
def test_bad_bodies_name_the_field(api: Api, body: Any, loc: list[str]) -> None:
    h = api.user("sam", "surveyor")
    status, out = _post(api, h, "/api/buildings", body)
    assert status == 422
    assert out["detail"][0]["loc"] == loc and out["detail"][0]["msg"], out
    assert repo.list_buildings(api.db) == []


def test_non_finite_numbers_and_nul_in_json_values_are_refused(api: Api) -> None:
    h = api.user("ada", "admin")
    raw = b'{"name": "w", "profile": {"step_m": NaN}}'
    r = api.client.post("/api/walkers", headers={**h, "content-type": "application/json"},
                        content=raw)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][:2] == ["body", "profile"]
    status, out = _post(api, h, "/api/walkers", {"name": "w", "profile": {"k": "a\x00"}})
    assert status == 422 and out["detail"][0]["loc"][:2] == ["body", "profile"]
    status, out = _post(api, h, "/api/walkers", {"name": "w", "profile": {"k": 2**80}})
    assert status == 422


@pytest.mark.parametrize("path", [
    "/api/floors/0", "/api/floors/-3", "/api/floors/99999999999999999999", "/api/floors/abc",
])
def test_bad_ids_are_422_naming_the_path_parameter(api: Api, path: str) -> None:
    h = api.user("sam", "surveyor")
    r = api.client.get(path, headers=h)
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == ["path", "floor_id"]


def test_missing_things_are_404_naming_the_field(api: Api) -> None:
    h = api.user("sam", "surveyor")
    r = api.client.get("/api/floors/4242", headers=h)
    assert r.status_code == 404
    assert r.json()["detail"] == [
        {"loc": ["path", "floor_id"], "msg": "no floor with id 4242", "type": "not_found"}
    ]
    b = repo.create_building(api.db, "B")
    f = repo.create_floor(api.db, b.id, 0)
    n = repo.create_node(api.db, f.id, 0, 0)
    api.db.commit()
    status, out = _post(api, h, "/api/edges", {"start_node_id": n.id, "end_node_id": 777})
    assert status == 404 and out["detail"][0]["loc"] == ["body", "end_node_id"]
    status, out = _post(api, h, "/api/edges", {"start_node_id": n.id, "end_node_id": n.id})
    assert status == 422 and out["detail"][0]["loc"] == ["body", "end_node_id"]
    r = api.client.get("/api/nowhere", headers=h)
    assert r.status_code == 404 and r.json()["detail"][0]["type"] == "not_found"


def test_conflicts_are_409_naming_the_field(api: Api) -> None:
    h = api.user("sam", "surveyor")
    assert _post(api, h, "/api/buildings", {"name": "Same"})[0] == 201
    status, out = _post(api, h, "/api/buildings", {"name": "Same"})
    assert status == 409 and out["detail"][0]["loc"] == ["body", "name"]
    b = repo.list_buildings(api.db)[0]
    assert _post(api, h, f"/api/buildings/{b.id}/floors", {"level": 1})[0] == 201
    status, out = _post(api, h, f"/api/buildings/{b.id}/floors", {"level": 1})
    assert status == 409 and out["detail"][0]["loc"] == ["body", "level"]


def _edge_5_m(api: Api) -> RouteEdge:
    """An edge 5 m long between two nodes of building "B"'s floor 0, committed."""
    b = repo.create_building(api.db, "B")
    f = repo.create_floor(api.db, b.id, 0)
    e = repo.create_edge(api.db, repo.create_node(api.db, f.id, 0, 0).id,
                         repo.create_node(api.db, f.id, 5, 0).id)
    api.db.commit()
    return e


def test_map_arrays_errors_name_the_array(api: Api) -> None:
    h = api.user("sam", "surveyor")
    e = _edge_5_m(api)
    cases = [
        ({"b_ut": [[1, 2, 3]]}, ["body", "arrays", "s_m"]),
        ({"s_m": [0, 1], "b_ut": [[1, 2, 3], [1, 2]]}, ["body", "arrays", "b_ut"]),
        ({"s_m": [0, 1], "b_ut": [[1, 2, 3]]}, ["body", "arrays", "b_ut"]),
        ({"s_m": [1, 0]}, ["body", "arrays", "s_m"]),
    ]
    for arrays, loc in cases:
        status, out = _post(api, h, f"/api/edges/{e.id}/maps", {"arrays": arrays})
        assert status == 422, out
        assert out["detail"][0]["loc"] == loc, (arrays, out)
    assert repo.list_map_versions(api.db, e.id) == []
    r = api.client.get(f"/api/edges/{e.id}/map", headers=h)
    assert r.status_code == 404 and "no magnetic map" in r.json()["detail"][0]["msg"]


def test_map_versions_through_the_api(api: Api) -> None:
    h = api.user("sam", "surveyor")
    e = _edge_5_m(api)
    for k in (1.0, 2.0):
        status, out = _post(api, h, f"/api/edges/{e.id}/maps",
                            {"arrays": {"s_m": [0.0, 5.0], "b_ut": [[k, 0, 0], [k, 0, 0]]},
                             "reason": f"walk {k}"})
        assert status == 201 and out["author"] == "sam", out
    status, out = _post(api, h, f"/api/edges/{e.id}/maps/1/restore", {"reason": "undo"})
    assert status == 201 and (out["version"], out["parent_version"], out["source"]) == (
        3, 1, "restore")
    current = api.client.get(f"/api/edges/{e.id}/map", headers=h).json()
    assert current["version"] == 3 and current["arrays"]["b_ut"][0] == [1.0, 0.0, 0.0]
    history = api.client.get(f"/api/edges/{e.id}/maps", headers=h).json()
    assert [(v["version"], v["reason"]) for v in history] == [
        (1, "walk 1.0"), (2, "walk 2.0"), (3, "undo")]


def test_device_token_is_shown_once_and_authenticates(api: Api) -> None:
    h = api.user("ada", "admin")
    status, out = _post(api, h, "/api/devices", {"name": "foot-9"})
    assert status == 201 and out["token"].startswith("lsd_")
    assert "token" not in api.client.get(f"/api/devices/{out['id']}", headers=h).json()
    assert repo.authenticate_device(api.db, out["token"]) is not None
    api.db.commit()  # authenticate_device records last_seen_at: the caller commits
    status, rotated = _post(api, h, f"/api/devices/{out['id']}/token", None)
    assert status == 200, rotated
    api.db.expire_all()
    assert repo.authenticate_device(api.db, out["token"]) is None
    assert repo.authenticate_device(api.db, rotated["token"]) is not None
