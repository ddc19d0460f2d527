"""The hard-iron offset fitted from a walk's own readings and orientations (estimator.hard_iron)."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.hard_iron import fit_hard_iron
from estimator.quaternion import qabout_z, qfrom_rotvec, qmatrix_batch, qmul


def _walk(seed: int, tilt_rad: float, T: int = 600) -> tuple[np.ndarray, np.ndarray]:
    """Orientations turning through all headings (tilted by ``tilt_rad`` at random), and the
    world field: Earth's plus a spatial anomaly of ~2 µT rms that does not follow the heading."""
    rng = np.random.default_rng(seed)
    yaw = np.cumsum(rng.normal(scale=0.15, size=T))
    q = np.array([qmul(qabout_z(float(a)), qfrom_rotvec(rng.normal(scale=tilt_rad, size=3)))
                  for a in yaw])  # fmt: skip
    b = np.array([4.0, -14.0, -42.0]) + 2.0 * rng.normal(size=(T, 3))
    return qmatrix_batch(q), b


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_offset_that_turns_with_the_device_is_recovered(seed: int) -> None:
    R, b = _walk(seed, tilt_rad=0.05)
    o = np.array([1.5, 12.0, -3.0])
    m = np.einsum("nji,nj->ni", R, b) + o  # m = Rᵀ b + o
    fit = fit_hard_iron(m, R)
    # Turning about the vertical shows the offset's horizontal part, not its vertical one.
    np.testing.assert_allclose(fit.offset_ut[:2], o[:2], atol=0.5)
    assert fit.observability[0] < 0.05 < 0.5 < fit.observability[1]
    # Levelled with the offset removed, the field varies only as much as the anomaly does.
    levelled = np.einsum("nij,nj->ni", R, m - fit.offset_ut)
    assert np.all(levelled[:, :2].std(axis=0) < 2.5)
    assert np.all(np.einsum("nij,nj->ni", R, m)[:, :2].std(axis=0) > 5.0)


def test_all_three_axes_with_rotations_about_all_of_them() -> None:
    R, b = _walk(4, tilt_rad=1.2)
    o = np.array([1.5, 12.0, -3.0])
    fit = fit_hard_iron(np.einsum("nji,nj->ni", R, b) + o, R, min_observability=0.0)
    np.testing.assert_allclose(fit.offset_ut, o, atol=0.5)
    np.testing.assert_allclose(fit.mean_field_ut, [4.0, -14.0, -42.0], atol=0.5)
    assert fit.observability[0] > 0.1


def test_no_offset_no_correction() -> None:
    R, b = _walk(5, tilt_rad=0.05)
    fit = fit_hard_iron(np.einsum("nji,nj->ni", R, b), R)
    assert np.linalg.norm(fit.offset_ut) < 0.5


def test_input_errors() -> None:
    R, b = _walk(6, tilt_rad=0.05, T=10)
    with pytest.raises(ValueError, match="disagree"):
        fit_hard_iron(b[:5], R)
    with pytest.raises(ValueError, match="finite"):
        fit_hard_iron(np.full((10, 3), np.nan), R)
    with pytest.raises(ValueError, match="min_observability"):
        fit_hard_iron(b, R, min_observability=-1.0)
    with pytest.raises(ValueError, match="two samples"):
        fit_hard_iron(b[:1], R[:1])
