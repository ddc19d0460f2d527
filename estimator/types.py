"""Samples in, poses out: the estimator's data types (SI, floor frame, Hamilton [w, x, y, z])."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import overload

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

STANDARD_GRAVITY_MPS2 = 9.80665


@dataclass(frozen=True)
class Samples:
    """A block of foot-IMU samples (struct of arrays), sensor frame, SI units.

    ``t_s`` device time in s, non-decreasing; ``accel_mps2`` specific force in m/s² (reads +g
    upwards at rest); ``gyro_radps`` angular rate in rad/s; ``mag_ut`` magnetic flux density in
    µT, NaN where the magnetometer gave no sample; ``mts_ut`` the four MTS magnetometers
    (+x, −x, +y, −y) in µT, shape (N, 4, 3), NaN where no MTS sample falls on a row;
    ``hand_imu`` an optional IMU rigidly on the MTS (N, 6): specific force (m/s², 3) then
    angular rate (rad/s, 3) in the MTS frame, NaN where it gave no sample (on the MTS's rows).
    """

    t_s: FloatArray
    accel_mps2: FloatArray
    gyro_radps: FloatArray
    mag_ut: FloatArray | None = None
    mts_ut: FloatArray | None = None
    hand_imu: FloatArray | None = None

    def __post_init__(self) -> None:
        n = self.t_s.shape[0]
        if self.t_s.ndim != 1:
            raise ValueError(f"t_s must be 1-D, got shape {self.t_s.shape}")
        for name in ("accel_mps2", "gyro_radps", "mag_ut"):
            arr = getattr(self, name)
            if arr is not None and arr.shape != (n, 3):
                raise ValueError(f"{name} must have shape ({n}, 3), got {arr.shape}")
        if self.mts_ut is not None and self.mts_ut.shape != (n, 4, 3):
            raise ValueError(f"mts_ut must have shape ({n}, 4, 3), got {self.mts_ut.shape}")
        if self.hand_imu is not None and self.hand_imu.shape != (n, 6):
            raise ValueError(f"hand_imu must have shape ({n}, 6), got {self.hand_imu.shape}")

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def slice(self, start: int, stop: int) -> Samples:
        """Rows ``start:stop`` as a new block (views, no copy)."""
        return Samples(
            self.t_s[start:stop],
            self.accel_mps2[start:stop],
            self.gyro_radps[start:stop],
            None if self.mag_ut is None else self.mag_ut[start:stop],
            None if self.mts_ut is None else self.mts_ut[start:stop],
            None if self.hand_imu is None else self.hand_imu[start:stop],
        )

    @staticmethod
    def concatenate(blocks: Sequence[Samples]) -> Samples:
        """Join blocks end to end; a block without magnetometer contributes NaN rows."""
        if not blocks:
            return Samples.empty()

        def cat(name: str, shape: tuple[int, ...]) -> FloatArray | None:
            if all(getattr(b, name) is None for b in blocks):
                return None
            parts = [
                getattr(b, name)
                if getattr(b, name) is not None
                else np.full((len(b), *shape), np.nan)
                for b in blocks
            ]
            out: FloatArray = np.concatenate(parts, axis=0)
            return out

        return Samples(
            np.concatenate([b.t_s for b in blocks]),
            np.concatenate([b.accel_mps2 for b in blocks], axis=0),
            np.concatenate([b.gyro_radps for b in blocks], axis=0),
            cat("mag_ut", (3,)),
            cat("mts_ut", (4, 3)),
            cat("hand_imu", (6,)),
        )

    @staticmethod
    def empty() -> Samples:
        return Samples(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)))


@dataclass(frozen=True)
class Pose:
    """One final (or provisional) pose of the foot in the floor frame.

    ``position_m`` and ``velocity_mps`` in the floor frame (x, y on the plan, z up);
    ``orientation`` sensor-to-floor unit quaternion [w, x, y, z]; ``position_std_m`` a 1-sigma
    horizontal position uncertainty in m; ``stance`` whether the foot was judged at rest;
    ``final`` False for a provisional pose inside a swing whose correction is not yet known.
    """

    t_s: float
    position_m: FloatArray
    velocity_mps: FloatArray
    orientation: FloatArray
    position_std_m: float
    stance: bool
    final: bool = True
    diagnostics: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class PoseBatch(Sequence[Pose]):
    """Poses as a struct of arrays (what the streaming pipeline produces); a ``Sequence[Pose]``.

    Indexing yields :class:`Pose` objects; the arrays are there for fast, vectorised use.
    ``heading_rad`` is the estimated yaw, ``mag_used`` whether a magnetometer heading update was
    accepted at that sample, ``stance_statistic`` the stance detector's test statistic.
    """

    t_s: FloatArray
    position_m: FloatArray
    velocity_mps: FloatArray
    orientation: FloatArray
    position_std_m: FloatArray
    stance: NDArray[np.bool_]
    heading_rad: FloatArray
    mag_used: NDArray[np.bool_]
    stance_statistic: FloatArray

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @overload
    def __getitem__(self, index: int) -> Pose: ...

    @overload
    def __getitem__(self, index: slice) -> PoseBatch: ...

    def __getitem__(self, index: int | slice) -> Pose | PoseBatch:
        if isinstance(index, slice):
            return PoseBatch(*(getattr(self, f)[index] for f in _BATCH_FIELDS))
        i = int(index)
        return Pose(
            t_s=float(self.t_s[i]),
            position_m=self.position_m[i].copy(),
            velocity_mps=self.velocity_mps[i].copy(),
            orientation=self.orientation[i].copy(),
            position_std_m=float(self.position_std_m[i]),
            stance=bool(self.stance[i]),
            final=True,
            diagnostics={
                "heading_rad": float(self.heading_rad[i]),
                "mag_used": float(self.mag_used[i]),
                "stance_statistic": float(self.stance_statistic[i]),
            },
        )

    def __iter__(self) -> Iterator[Pose]:
        for i in range(len(self)):
            yield self[i]

    @staticmethod
    def empty() -> PoseBatch:
        return PoseBatch(
            np.zeros(0),
            np.zeros((0, 3)),
            np.zeros((0, 3)),
            np.zeros((0, 4)),
            np.zeros(0),
            np.zeros(0, dtype=np.bool_),
            np.zeros(0),
            np.zeros(0, dtype=np.bool_),
            np.zeros(0),
        )

    @staticmethod
    def concatenate(batches: Sequence[PoseBatch]) -> PoseBatch:
        if not batches:
            return PoseBatch.empty()
        return PoseBatch(
            *(np.concatenate([getattr(b, f) for b in batches], axis=0) for f in _BATCH_FIELDS)
        )


_BATCH_FIELDS = (
    "t_s",
    "position_m",
    "velocity_mps",
    "orientation",
    "position_std_m",
    "stance",
    "heading_rad",
    "mag_used",
    "stance_statistic",
)
