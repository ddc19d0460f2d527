"""Full fusion (thesis 2.5.1–2.5.3, DESIGN stages 5–8): the foot IMU, the hand-held MTS and the map.

:class:`FusedEstimator` (``fused.py``; the module docstring there tells what it does with each
MTS sample) with its settings (``settings.py``), what it emits (``batches.py``), its snapshot
layout (``snapshot.py``) and its quaternion helpers (``rotations.py``).
"""

from estimator.fusion.batches import FusedPoseBatch
from estimator.fusion.fused import FusedEstimator
from estimator.fusion.rotations import mts_yaw_spread, slerp
from estimator.fusion.settings import FusionSettings, MtsAttitude
from estimator.fusion.snapshot import SNAPSHOT_FORMAT
from estimator.quaternion import qmatrix_batch

__all__ = [
    "SNAPSHOT_FORMAT",
    "FusedEstimator",
    "FusedPoseBatch",
    "FusionSettings",
    "MtsAttitude",
    "mts_yaw_spread",
    "qmatrix_batch",
    "slerp",
]
