"""A live session's full fusion (:class:`estimator.fusion.FusedEstimator`): what an estimator
process runs for a session whose floor has a magnetic map (:func:`maps.floor_map.
load_fusion_context`); the other sessions run the IMU :class:`~estimator.Estimator` as before.

Frames. The fusion's output is in the floor frame (the start pose is the session's ``frame``,
or found by the fusion itself). Every reader of a stored track (the track routes, the replay,
``maps.refine.session_observations``) applies the session's frame to the stored positions, as
for the IMU estimator's own (estimator-frame) track. So the stored fused arrays are the fused
floor-frame values mapped back into the session frame by the inverse rigid transform
(x_s = Rz(−yaw) (x_f − origin); velocities and orientations turned by −yaw): every reader stays
correct without knowing which estimator made the track. A session without a frame has the
identity frame, so there the stored positions are the floor positions themselves.

Stored fields (one row per IMU sample): ``t_s``, ``position_m`` (NaN until an unknown start is
placed), ``velocity_mps``, ``orientation``, ``position_std_m`` (inf until placed),
``stance``, ``heading_rad`` (the yaw of the stored orientation: the fused batch has no separate
heading estimate), and the fusion's own ``uncertain``, ``imu_position_m`` (the IMU-only track,
same frame) and ``matched`` (an accepted match was fused at that row). The IMU track's
``mag_used`` and ``stance_statistic`` have no fused counterpart and are left out.

Poses come out of the fusion once the MTS samples before them are matched (up to a stance
later than the IMU's); between, the pose message is the IMU's provisional pose moved by the
fusion's last correction (``final`` false). A pose message also carries
``travel_heading_rad``: the walking direction over the last stride of the IMU-only track (null
while standing), which guidance uses to see a U-turn the map-matched position does not show.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from typing import Any

import numpy as np

from app.guidance.heading import TravelHeading
from estimator import Samples, snapshot_io
from estimator.fusion import SNAPSHOT_FORMAT, FusedEstimator, FusedPoseBatch, FusionSettings
from estimator.matcher import Match
from estimator.quaternion import qabout_z, qmul
from maps.arrays import pack_arrays
from maps.floor_map import FusionContext


def fusion_settings(ctx: FusionContext) -> FusionSettings:
    """The live fusion's settings: the defaults, matching within the floor map's segments
    (``respect_segments``; its chains and junction segments, so one place is in several and
    rivals are told apart by floor position, ``rivals_by_position``), the device's MTS
    baseline."""
    st = FusionSettings()
    st = replace(
        st,
        matcher=replace(st.matcher, respect_segments=True, rivals_by_position=True),
        gate_relock_matches=3,
    )
    if ctx.mts_baseline_m is not None:
        st = replace(st, mts_baseline_m=float(ctx.mts_baseline_m))
    return st


def new_fused(ctx: FusionContext) -> FusedEstimator:
    return FusedEstimator(fusion_settings(ctx), ctx.floor_map.map, ctx.mts_calibration,
                          ctx.initial_pose)  # fmt: skip


def is_fused_snapshot(snap: bytes) -> bool:
    """Whether ``snap`` is a FusedEstimator's (else the IMU estimator's)."""
    try:
        z = snapshot_io.unpack(snap)  # either container (estimator.snapshot_io)
        return bool(json.loads(bytes(z["meta"]).decode()).get("format") == SNAPSHOT_FORMAT)
    except (ValueError, KeyError, OSError):
        return False


def _yaw(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out: np.ndarray = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))  # Eq. 24c
    return out


def _about_z_times(angle_rad: float, q: np.ndarray) -> np.ndarray:
    """Hamilton products Rz(angle) ⊗ q of quaternions (N, 4): a turn about the floor's z."""
    h = 0.5 * angle_rad
    cw, sz = math.cos(h), math.sin(h)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.column_stack([cw * w - sz * z, cw * x - sz * y, cw * y + sz * x, cw * z + sz * w])


def fused_arrays(frame: tuple[tuple[float, float, float], float],
                 p: FusedPoseBatch) -> dict[str, np.ndarray]:  # fmt: skip
    """A fused batch as the arrays of a track chunk, in the session frame (module docstring);
    ``frame`` is (origin_m, yaw_rad)."""
    o, yaw = frame
    c, s = math.cos(yaw), math.sin(yaw)

    def back(xyz: np.ndarray, shift: bool) -> np.ndarray:
        d = xyz - np.asarray(o) if shift else xyz
        return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]])

    q = _about_z_times(-yaw, p.orientation)
    return {
        "t_s": p.t_s, "position_m": back(p.position_m, True),
        "velocity_mps": back(p.velocity_mps, False), "orientation": q,
        "position_std_m": p.position_std_m, "stance": p.stance, "heading_rad": _yaw(q),
        "uncertain": p.uncertain, "imu_position_m": back(p.imu_position_m, True),
        "matched": p.matched,
    }  # fmt: skip


def _num(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def match_message(session_id: int, m: Match) -> dict[str, Any]:
    """One match attempt as a small bus message (``session:<id>:match``, docs/protocol.md)."""
    return {"type": "match", "session_id": session_id, "distance_m": round(m.distance_m, 3),
            "xy_m": [round(float(m.xy_m[0]), 3), round(float(m.xy_m[1]), 3)],
            "s_m": round(m.s_m, 3), "direction": m.direction, "search": m.search,
            "mean_cost": _num(round(m.mean_cost, 4)), "confidence": round(m.confidence, 4),
            "std_m": _num(round(m.std_m, 4)), "accepted": m.accepted,
            "reason": m.reason}  # fmt: skip


class LiveFusion:
    """One session's FusedEstimator and what its pose messages need between fused rows."""

    def __init__(self, ctx: FusionContext, snap: bytes | None) -> None:
        self.ctx = ctx
        self.est = (new_fused(ctx) if snap is None
                    else FusedEstimator.restore(snap, ctx.floor_map.map))  # fmt: skip
        # Fused minus IMU-only floor position at the last fused row, its std and flag (for the
        # provisional pose); None until a fused row has come out.
        self._offset: np.ndarray | None = None
        self._std = math.inf
        self._uncertain = True
        self._cov: list[float] | None = None  # [P_xx, P_xy, P_yy] m² of the last fused row
        self._unconfirmed = False
        # The walking direction from the IMU-only track (app.guidance.heading): a map-matched
        # position can follow the map onwards after a U-turn; the IMU's own track turns round.
        self._travel = TravelHeading()
        self._travel_t = -math.inf

    @property
    def samples_seen(self) -> int:
        return self.est.imu.samples_seen

    def push(self, samples: Samples) -> FusedPoseBatch:
        return self.est.push(samples)

    def flush(self) -> FusedPoseBatch:
        return self.est.flush()

    def snapshot(self) -> bytes:
        """Without the map (the session's meta names it; ``open`` gets it again)."""
        return self.est.snapshot(with_map=False)

    def take_matches(self, session_id: int) -> list[dict[str, Any]]:
        """The match attempts since the last call, as messages; the estimator's list is
        emptied (it is a diagnostic, never read back: without this it, and the snapshot,
        would grow by two entries a metre for the whole session)."""
        out = [match_message(session_id, m) for m in self.est.matches]
        self.est.matches.clear()
        return out

    def pose_message(self, info: Any, poses: FusedPoseBatch, seq: int) -> dict[str, Any] | None:
        """The newest pose in the floor frame (as compute.pose_message's), with the fusion's
        ``position_std_m``, ``uncertain``, its horizontal covariance ``position_cov_m2``
        ([P_xx, P_xy, P_yy] m², floor frame; None unplaced) and ``unconfirmed`` (the flag is a
        re-lock not yet confirmed); None before anything can be said."""
        if len(poses):
            i = len(poses) - 1
            pos = poses.position_m[i]
            q = poses.orientation[i]
            std, unc, stance, final = float(poses.position_std_m[i]), bool(poses.uncertain[i]), \
                bool(poses.stance[i]), True  # fmt: skip
            t = float(poses.t_s[i])
            # At about 10 Hz, as guidance's suite gives it: each next row at least 0.099 s
            # after the last one pushed (the times increase: a search, not a pass over rows).
            ts = poses.t_s
            j = int(np.searchsorted(ts, self._travel_t + 0.099))
            while j < len(ts):
                self._travel_t = float(ts[j])
                imu = poses.imu_position_m[j]
                self._travel.push(self._travel_t, (float(imu[0]), float(imu[1])))
                j += int(np.searchsorted(ts[j + 1 :], self._travel_t + 0.099)) + 1
            d = pos[:2] - poses.imu_position_m[i, :2]
            self._offset = d.copy() if np.all(np.isfinite(d)) else None
            self._std, self._uncertain = std, unc
            c = poses.position_cov_m2[i]
            self._cov = [float(v) for v in c] if np.all(np.isfinite(c)) else None
            self._unconfirmed = bool(poses.unconfirmed[i])
        else:
            prov = self.est.imu.provisional()
            if prov is None or self._offset is None:
                return None
            # The IMU's provisional pose placed as the fusion places the IMU track (its
            # placement: the session frame, or the one found for an unknown start).
            xy = self.est._to_floor_xy(np.asarray(prov.position_m[:2])[None])[0] + self._offset
            pos = np.array([xy[0], xy[1], float(prov.position_m[2])])
            q = qmul(qabout_z(self.est._yaw0), np.asarray(prov.orientation, dtype=np.float64))
            std, unc, stance, final, t = self._std, self._uncertain, bool(prov.stance), False, \
                float(prov.t_s)  # fmt: skip
        heading = float(_yaw(np.asarray(q)))
        travel = self._travel.heading_rad()
        placed = bool(np.all(np.isfinite(pos)))
        return {
            "type": "pose", "session_id": info.id, "walker_id": info.walker_id,
            "device_id": info.device_id, "building_id": info.building_id,
            "floor_id": info.floor_id, "seq": seq, "t_s": t,
            "position_m": [float(v) for v in pos] if placed else None,
            "heading_rad": heading, "travel_heading_rad": travel,
            "orientation": [float(v) for v in q],
            "position_std_m": _num(std), "uncertain": unc or not placed, "stance": stance,
            "final": final, "position_cov_m2": self._cov if placed else None,
            "unconfirmed": self._unconfirmed,
        }  # fmt: skip


def fused_track_data(frame: tuple[tuple[float, float, float], float], poses: FusedPoseBatch,
                     zlib_level: int = 6) -> tuple[bytes, float, float, int]:  # fmt: skip
    """A fused batch's track chunk as stored (compute.TrackData)."""
    t0 = float(poses.t_s[0]) if len(poses) else 0.0
    t1 = float(poses.t_s[-1]) if len(poses) else 0.0
    return pack_arrays(fused_arrays(frame, poses), zlib_level), t0, t1, len(poses)
