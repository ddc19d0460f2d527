"""The attitude each pose carries is the one its position was integrated on (issue 2, imu3).

A caregiver's heading arrow and the fusion (the foot's attitude at stance for the MTS, thesis
2.5.2) read ``Pose.orientation``: rotating the accelerometer by it and integrating over each
swing (Eq. 13a, trapezoid, from the last rest row), then taking the drift out linearly (Eq.
13b), must give the poses' horizontal velocities and positions, whatever the tilt correction,
the mid-swing tilt from the drift or a recovered stance did to the attitudes in between (the
vertical is levelled after, ``zupt.level_swing``).
"""

from __future__ import annotations

import numpy as np
import pytest

from estimator import Estimator
from estimator.quaternion import qmatrix_batch
from estimator.types import PoseBatch, Samples
from tests.conftest import shared_recording

G = 9.80665


def _worst_mismatch(samples: Samples, est: Estimator, poses: PoseBatch) -> tuple[float, float]:
    """Largest |horizontal velocity, position| of a pose less what its own attitudes integrate to
    over its swing (m/s, m)."""
    cal = est.calibration
    assert cal is not None
    rows = np.searchsorted(samples.t_s, poses.t_s)
    assert np.array_equal(samples.t_s[rows], poses.t_s)
    acc = samples.accel_mps2[rows] * cal.accel_scale
    a = np.einsum("nij,nj->ni", qmatrix_batch(poses.orientation), acc)
    a[:, 2] -= est.settings.gravity_mps2
    t, st = poses.t_s, poses.stance
    worst_v = worst_p = 0.0
    i, n = 0, len(t)
    while i < n:
        if st[i]:
            i += 1
            continue
        first = i
        while i < n and not st[i]:
            i += 1
        if first == 0 or i == n:
            break
        k1, k2 = first - 1, i  # the last rest row before the swing, the row it comes to rest
        r = np.arange(k1 + 1, k2 + 1)
        dt = t[r] - t[r - 1]
        v = np.cumsum(0.5 * (a[r - 1] + a[r]) * dt[:, None], axis=0)  # Eq. 13a
        v -= ((t[r] - t[k1]) / (t[k2] - t[k1]))[:, None] * v[-1]  # Eq. 13b
        prev = np.vstack([np.zeros(3), v[:-1]])
        p = poses.position_m[k1] + np.cumsum(0.5 * (prev + v) * dt[:, None], axis=0)  # Eq. 14
        worst_v = max(worst_v, float(np.abs(v[:, :2] - poses.velocity_mps[r, :2]).max()))
        worst_p = max(worst_p, float(np.abs(p[:, :2] - poses.position_m[r, :2]).max()))
    return worst_v, worst_p


@pytest.mark.parametrize("name", ["SensorConnectData_31", "SensorConnectData_35"])
def test_poses_carry_the_attitude_their_positions_were_integrated_on(name: str) -> None:
    """_31 has three swings whose mid-swing tilt exceeds what the profile may take out (their
    drift, 1.06-1.18 m/s, goes to Eq. 13b); _35 recovers stances from long swings, the rows after
    one turned by its tilt correction. Before the fix the row after a recovered stance was
    integrated from its predecessor's acceleration on the attitude before that correction:
    3.2 mm/s off on _35."""
    samples = shared_recording(name).samples
    est = Estimator()
    poses = est.run(samples)
    if name.endswith("35"):
        assert est.diagnostics()["swings_recovered"] >= 3
    worst_v, worst_p = _worst_mismatch(samples, est, poses)
    assert worst_v < 1e-9
    assert worst_p < 1e-9
