"""A fused session's state as named numeric arrays (:data:`SNAPSHOT_FORMAT`), so that it can
move between processes: :func:`snapshot_state` and :func:`restore_state`, behind
:meth:`FusedEstimator.snapshot` and :meth:`FusedEstimator.restore`."""

from __future__ import annotations

import json
import math
from collections import deque
from dataclasses import asdict
from typing import TYPE_CHECKING, Any

import numpy as np

from estimator import snapshot_io
from estimator.fusion.batches import _Anchor
from estimator.fusion.settings import FusionSettings
from estimator.magmap import MagneticMap
from estimator.matcher import Match, MatcherSettings
from estimator.mts_attitude import HandAhrs, HandAhrsSettings, HandImuCalibration
from estimator.mts_calibration import MtsCalibration
from estimator.pipeline import Estimator, settings_from_dict
from estimator.position import PositionFilter, PositionFilterSettings
from estimator.types import _BATCH_FIELDS, FloatArray, PoseBatch

if TYPE_CHECKING:
    from estimator.fusion.fused import FusedEstimator

SNAPSHOT_FORMAT = "lodestone-fused-snapshot/1"
"""Version of :meth:`FusedEstimator.snapshot`'s layout; a change of layout gets a new one."""


def snapshot_state(est: FusedEstimator, with_map: bool = True) -> bytes:
    """:meth:`FusedEstimator.snapshot` (its docstring tells the layout)."""
    a: dict[str, Any] = {}
    mt = est.matcher
    meta: dict[str, Any] = {
        "format": SNAPSHOT_FORMAT,
        "settings": est._static_meta()[0],
        "has_map": est.map is not None,
        "map_included": with_map and est.map is not None,
        "map_fingerprint": est._static_meta()[1],
        "known_start": est._known_start, "yaw0": est._yaw0, "row_start": est._row_start,
        "run": None if est._run is None else [est._run[0], est._run_t_end],
        "arc": est._arc, "yaw_corr": est._yaw_corr, "f_t": est._f_t,
        "track_yaw": est._track_yaw, "matched_pending": est._matched_pending,
        "bias_heading": est._bias_heading,
        "relock_at_m": est._relock_at_m, "fused_at_m": est._fused_at_m,
        "scale": est._scale, "dm": est._dm, "dm_d": est._dm_d,
        "counts": est._counts,
        "filter": None if est.filter is None else asdict(est.filter.settings),
        "matches_text": [[m.search, m.reason] for m in est.matches],
        "matcher": None if mt is None else {
            "next_match_m": mt._next_match_m, "offset_n": mt._offset_n,
            "last": None if mt._last is None else _match_to_json(mt._last),
        },
    }  # fmt: skip
    if est.map is not None and with_map:
        for k, v in est.map.to_arrays().items():
            a["map_" + k] = v
    for k, v in est.calibration.as_arrays().items():
        a["cal_" + k] = v
    a["imu"] = np.frombuffer(est.imu.snapshot(), dtype=np.uint8)
    a["xy0"] = est._xy0
    if est.filter is not None:
        a["filter_x"], a["filter_C"] = est.filter.x, est.filter.C
        a["filter_walked"] = est.filter.walked_m
        a["filter_e"] = est.filter.e
    a["mts_t"] = np.array(est._mts_t, dtype=np.float64)
    a["mts_v"] = _stack(list(est._mts_v), (4, 3))
    a["mts_h"] = _stack(list(est._mts_h), (6,))
    a["hand_ahrs"] = est.hand_ahrs.state()
    a["hand_cal"] = est.hand_ahrs.calibration.as_array()
    a["hist_t"] = np.array([t for t, _ in est._mts_hist], dtype=np.float64)
    a["hist_v"] = _stack([v for _, v in est._mts_hist], (4, 3))
    a["rows_len"] = np.array([len(p) for p in est._rows], dtype=np.int64)
    for name in _BATCH_FIELDS:
        a["rows_" + name] = (np.concatenate([getattr(p, name) for p in est._rows])
                             if est._rows else np.zeros(0))  # fmt: skip
    an = est._anchors
    a["anchor_scalars"] = np.array([[x.t_s, x.arc_m, x.offset_rad] for x in an]).reshape(-1, 3)
    a["anchor_q"] = _stack([x.q for x in an], (4,))
    a["anchor_xy"] = _stack([x.xy_m for x in an], (2,))
    a["anchor_t"] = np.array(est._anchor_t, dtype=np.float64)
    if est._run is not None:
        a["run_q"], a["run_xy"] = est._run[1], est._run[2]
    if est._last_xy is not None:
        a["last_xy"] = est._last_xy
    a["foot_offset_sc"] = est._foot_offset_sc
    a["f_xy"] = est._f_xy
    a["relock"] = np.array(list(est._relock), dtype=np.float64).reshape(-1, 3)
    a["gated_run"] = np.array(list(est._gated), dtype=np.float64).reshape(-1, 3)
    a["yaw_fits"] = np.array(list(est._yaw_fits), dtype=np.float64).reshape(-1, 2)
    a["recent_d"] = np.array([r[0] for r in est._recent], dtype=np.float64)
    a["recent_b"] = _stack([r[1] for r in est._recent], (3,))
    a["recent_s"] = np.array([r[2] for r in est._recent], dtype=np.float64)
    for name, rows in (("acquire", est._acquire), ("track", list(est._track))):
        a[name + "_imu"] = _stack([r[0] for r in rows], (2,))
        a[name + "_map"] = _stack([r[1] for r in rows], (2,))
        a[name + "_d"] = np.array([r[2] for r in rows], dtype=np.float64)
    ms = est.matches
    a["matches_num"] = np.array([[m.distance_m, m.index, m.s_m, m.xy_m[0], m.xy_m[1],
                                  m.direction, m.mean_cost, m.confidence, m.accepted]
                                 for m in ms], dtype=np.float64).reshape(-1, 9)  # fmt: skip
    fl = est.field_log
    a["log_td"] = np.array([[r[0], r[1]] for r in fl], dtype=np.float64).reshape(-1, 2)
    a["log_b"] = _stack([r[2] for r in fl], (3,))
    a["log_g"] = _stack([r[3] for r in fl], (3, 3))
    a["log_q"] = _stack([np.asarray(r[4]).reshape(-1) for r in fl], (4,))
    if mt is not None:
        a["matcher_d"] = np.array(mt._d, dtype=np.float64)
        a["matcher_f"] = _stack(list(mt._f), (mt._channels,))
        a["matcher_offset"] = mt._offset
    a["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    return snapshot_io.pack(a)


def restore_state(
    cls: type[FusedEstimator], data: bytes, magnetic_map: MagneticMap | None = None
) -> FusedEstimator:
    """The estimator a :meth:`snapshot` captured, in exactly its state. ``magnetic_map`` is
    needed when the snapshot was taken ``with_map=False`` (and must be the same map)."""
    z = snapshot_io.unpack(data)  # also an .npz of before the container
    meta = json.loads(bytes(z["meta"]).decode())
    if meta.get("format") != SNAPSHOT_FORMAT:
        raise ValueError(f"not a {SNAPSHOT_FORMAT} snapshot (format {meta.get('format')!r})")
    mmap: MagneticMap | None = None
    if meta["map_included"]:
        mmap = MagneticMap.from_arrays({k[4:]: z[k] for k in z.files if k.startswith("map_")})
    elif meta["has_map"]:
        if magnetic_map is None:
            raise ValueError("the snapshot was taken without its map: pass magnetic_map")
        mmap = magnetic_map
    if mmap is not None and _map_fingerprint(mmap) != meta["map_fingerprint"]:
        raise ValueError("magnetic_map is not the map this snapshot was taken with")
    st = _settings_from_dict(meta["settings"])
    cal = MtsCalibration.from_arrays({"matrix": z["cal_matrix"], "offset_ut": z["cal_offset_ut"]})
    obj = cls(st, mmap, cal, (0.0, 0.0, 0.0))
    obj.imu = Estimator.restore(z["imu"].tobytes())
    obj._known_start = bool(meta["known_start"])
    obj._xy0 = z["xy0"].copy()
    obj._yaw0 = float(meta["yaw0"])
    if meta["filter"] is None:
        obj.filter = None
    else:
        obj.filter = PositionFilter(PositionFilterSettings(**meta["filter"]))
        obj.filter.x = z["filter_x"].copy()
        obj.filter.C = z["filter_C"].copy()
        if "filter_walked" in z.files:  # (a snapshot from before: none walked since a fix)
            obj.filter.walked_m = z["filter_walked"].copy()
        if "filter_e" in z.files:  # (before the match error's state: none)
            obj.filter.e = z["filter_e"].copy()
    obj._mts_t = deque(float(t) for t in z["mts_t"])
    obj._mts_v = deque(v.copy() for v in z["mts_v"])
    if "mts_h" in z.files:
        obj._mts_h = deque(h.copy() for h in z["mts_h"])
        obj.hand_ahrs = HandAhrs(st.hand_ahrs, HandImuCalibration.from_array(z["hand_cal"]))
        obj.hand_ahrs.set_state(z["hand_ahrs"])
    else:  # a snapshot from before the hand IMU
        obj._mts_h = deque(np.full(6, np.nan) for _ in obj._mts_t)
    obj._mts_hist = deque((float(t), v.copy()) for t, v in zip(z["hist_t"], z["hist_v"],
                                                               strict=True))  # fmt: skip
    cols = {name: z["rows_" + name] for name in _BATCH_FIELDS}
    obj._rows, i = [], 0
    for n in z["rows_len"]:
        obj._rows.append(PoseBatch(*(cols[name][i : i + n].copy() for name in _BATCH_FIELDS)))
        i += int(n)
    obj._row_start = int(meta["row_start"])
    obj._anchors = [_Anchor(float(sc[0]), q.copy(), float(sc[1]), xy.copy(), float(sc[2]))
                    for sc, q, xy in zip(z["anchor_scalars"], z["anchor_q"], z["anchor_xy"],
                                         strict=True)]  # fmt: skip
    obj._anchor_t = [float(t) for t in z["anchor_t"]]
    if meta["run"] is None:
        obj._run = None
    else:
        obj._run = (float(meta["run"][0]), z["run_q"].copy(), z["run_xy"].copy())
        obj._run_t_end = float(meta["run"][1])
    obj._arc = float(meta["arc"])
    obj._last_xy = z["last_xy"].copy() if "last_xy" in z.files else None
    obj._foot_offset_sc = z["foot_offset_sc"].copy()
    obj._yaw_corr = float(meta["yaw_corr"])
    obj._f_t = float(meta["f_t"])
    obj._f_xy = z["f_xy"].copy()
    rl = z["relock"] if "relock" in z.files else np.zeros((0, 3))
    obj._relock = deque((float(r[0]), float(r[1]), float(r[2])) for r in rl)
    gr = z["gated_run"] if "gated_run" in z.files else np.zeros((0, 3))
    obj._gated = deque((float(r[0]), float(r[1]), float(r[2])) for r in gr)
    obj._recent = deque((float(d), b.copy(), float(s)) for d, b, s in zip(
        z["recent_d"], z["recent_b"], z["recent_s"], strict=True))  # fmt: skip
    obj._acquire = [(i_.copy(), m_.copy(), float(d)) for i_, m_, d in zip(
        z["acquire_imu"], z["acquire_map"], z["acquire_d"], strict=True)]  # fmt: skip
    obj._track = deque((i_.copy(), m_.copy(), float(d)) for i_, m_, d in zip(
        z["track_imu"], z["track_map"], z["track_d"], strict=True))  # fmt: skip
    obj._track_yaw = float(meta["track_yaw"])
    yf = z["yaw_fits"] if "yaw_fits" in z.files else np.zeros((0, 2))
    obj._yaw_fits = deque((float(r[0]), float(r[1])) for r in yf)
    obj._bias_heading = float(meta.get("bias_heading", math.nan))
    obj._scale = float(meta.get("scale", 1.0))
    obj._dm = float(meta.get("dm", obj._arc))
    obj._dm_d = float(meta.get("dm_d", math.nan))
    obj._matched_pending = bool(meta["matched_pending"])
    obj._relock_at_m = float(meta.get("relock_at_m", math.nan))
    obj._fused_at_m = float(meta.get("fused_at_m", math.nan))
    obj._counts = {k: int(v) for k, v in meta["counts"].items()}
    obj.matches = [_match_from_row(r, txt) for r, txt in zip(
        z["matches_num"], meta["matches_text"], strict=True)]  # fmt: skip
    logs = zip(z["log_td"], z["log_b"], z["log_g"], z["log_q"], strict=True)
    obj.field_log = [(float(td[0]), float(td[1]), b.copy(), g.copy(), q.copy())
                     for td, b, g, q in logs]  # fmt: skip
    if obj.matcher is not None:
        mm = meta["matcher"]
        obj.matcher._d = deque(float(d) for d in z["matcher_d"])
        obj.matcher._f = deque(f.copy() for f in z["matcher_f"])
        if "matcher_offset" in z.files:
            obj.matcher._offset = z["matcher_offset"].copy()
        obj.matcher._next_match_m = float(mm["next_match_m"])
        obj.matcher._offset_n = int(mm.get("offset_n", 0))
        obj.matcher._last = None if mm["last"] is None else _match_from_json(mm["last"])
    return obj


def _stack(rows: list[FloatArray], shape: tuple[int, ...]) -> FloatArray:
    """Rows of one shape stacked (an empty (0, *shape) array when there are none)."""
    out: FloatArray = np.array(rows, dtype=np.float64).reshape(-1, *shape)
    return out


def _settings_to_dict(st: FusionSettings) -> dict[str, Any]:
    return asdict(st)


def _settings_from_dict(d: dict[str, Any]) -> FusionSettings:
    m = dict(d["matcher"])
    if m.get("channel_weights") is not None:
        m["channel_weights"] = tuple(m["channel_weights"])
    rest = {k: v for k, v in d.items()
            if k not in ("estimator", "matcher", "position", "hand_ahrs")}  # fmt: skip
    rest["hand_ahrs"] = HandAhrsSettings(**d.get("hand_ahrs", {}))
    return FusionSettings(estimator=settings_from_dict(d["estimator"]),
                          matcher=MatcherSettings(**m),
                          position=PositionFilterSettings(**d["position"]), **rest)  # fmt: skip


def _map_fingerprint(mmap: MagneticMap) -> str:
    import hashlib

    h = hashlib.sha256()
    for k, v in sorted(mmap.to_arrays().items()):
        h.update(k.encode())
        h.update(np.ascontiguousarray(v).tobytes())
    return h.hexdigest()


def _match_to_json(m: Match) -> dict[str, Any]:
    return {"distance_m": m.distance_m, "index": m.index, "s_m": m.s_m,
            "xy_m": [float(v) for v in m.xy_m], "direction": m.direction,
            "mean_cost": m.mean_cost, "confidence": m.confidence, "search": m.search,
            "accepted": m.accepted, "reason": m.reason}  # fmt: skip


def _match_from_json(d: dict[str, Any]) -> Match:
    return Match(float(d["distance_m"]), float(d["index"]), float(d["s_m"]),
                 np.array(d["xy_m"], dtype=np.float64), int(d["direction"]),
                 float(d["mean_cost"]), float(d["confidence"]), str(d["search"]),
                 bool(d["accepted"]), str(d["reason"]))  # fmt: skip


def _match_from_row(r: FloatArray, text: list[str]) -> Match:
    return Match(float(r[0]), float(r[1]), float(r[2]), np.array([r[3], r[4]]), int(r[5]),
                 float(r[6]), float(r[7]), str(text[0]), bool(r[8] > 0.5),
                 str(text[1]))  # fmt: skip
