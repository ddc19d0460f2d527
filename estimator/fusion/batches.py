"""What the fusion emits (:class:`FusedPoseBatch`, one row per IMU sample) and the records it
keeps between samples (the MTS samples of one step, the IMU rows emitted, the stance anchors)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from estimator.types import FloatArray, PoseBatch


@dataclass(frozen=True)
class FusedPoseBatch:
    """Fused poses, one per IMU sample (struct of arrays), floor frame.

    ``position_m`` (N, 3) the fused foot position (NaN before an unknown start is resolved),
    ``position_std_m`` its 1-sigma horizontal uncertainty, ``uncertain`` whether that exceeds
    the threshold (or the start is still unknown, or a re-lock is not yet confirmed,
    ``FusionSettings.relock_confirm_m``); ``imu_position_m`` the IMU-only track placed
    in the floor frame; ``orientation`` the foot's sensor-to-floor quaternion; ``matched`` True
    at the rows where an accepted match was fused; ``position_cov_m2`` (N, 3) the horizontal
    covariance [P_xx, P_xy, P_yy] in m² (NaN where not placed; P_xx + P_yy = std²), for a
    1-sigma along or across a route; ``unconfirmed`` the rows flagged for a re-lock not yet
    confirmed (part of ``uncertain``)."""

    t_s: FloatArray
    position_m: FloatArray
    position_std_m: FloatArray
    uncertain: NDArray[np.bool_]
    imu_position_m: FloatArray
    velocity_mps: FloatArray
    orientation: FloatArray
    stance: NDArray[np.bool_]
    matched: NDArray[np.bool_]
    position_cov_m2: FloatArray
    unconfirmed: NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @staticmethod
    def empty() -> FusedPoseBatch:
        z3 = np.zeros((0, 3))
        b = np.zeros(0, dtype=np.bool_)
        return FusedPoseBatch(np.zeros(0), z3, np.zeros(0), b, z3, z3, np.zeros((0, 4)), b, b,
                              z3, b)  # fmt: skip

    @staticmethod
    def concatenate(parts: list[FusedPoseBatch]) -> FusedPoseBatch:
        if not parts:
            return FusedPoseBatch.empty()
        names = ("t_s", "position_m", "position_std_m", "uncertain", "imu_position_m",
                 "velocity_mps", "orientation", "stance", "matched", "position_cov_m2",
                 "unconfirmed")  # fmt: skip
        return FusedPoseBatch(*(np.concatenate([getattr(p, n) for p in parts]) for n in names))


@dataclass
class _MtsBatch:
    """The MTS samples one ``_advance`` processes: their MTS-frame fields and foot attitudes
    (fixed), and ``floor``, their floor-frame fields from sample ``floor[0]`` on under the
    yaw corrections ``key`` (recomputed when a match changes those)."""

    t_s: FloatArray
    B_s: FloatArray  # (k, 3) µT, window-averaged
    G_s: FloatArray  # (k, 3, 3) µT/m
    q_foot: FloatArray  # (k, 4) the foot's slerped stance attitude, estimator frame
    d: FloatArray  # (k,) the foot's arc walked, m
    offset_rad: FloatArray  # (k,) the foot's yaw offset from the walking direction
    floor: tuple[int, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray] | None = None
    key: tuple[float, float, float] = (math.nan, math.nan, math.nan)


class _Emitted(NamedTuple):
    """IMU rows i0:i1 of ``pb`` emitted, with the filter's part of their poses (None: not
    placed yet) and the placement (``yaw0``, ``xy0``) in force when they were emitted."""

    pb: PoseBatch
    i0: int
    i1: int
    position_m: FloatArray | None  # (n, 2) the filter's position after each row, floor frame
    std_m: FloatArray | None  # (n,) its position_std_m
    matched: bool  # an accepted match was fused just before the first row
    yaw0: float
    xy0: FloatArray
    unconfirmed: bool = False  # a re-lock not yet confirmed (``relock_confirm_m``): uncertain
    cov_m2: FloatArray | None = None  # (rows, 3) [P_xx, P_xy, P_yy]; None: not placed


@dataclass
class _Anchor:
    t_s: float
    q: FloatArray  # foot attitude, estimator frame
    arc_m: float  # foot arc length walked, m
    xy_m: FloatArray  # foot position, estimator frame
    offset_rad: float  # the foot's learnt yaw offset from the walking direction, as of here
