import numpy as np
import pytest

from controller.task import hole_frame


@pytest.mark.parametrize(
    "normal", [(0, 0, 1), (1, 0, 0), (0, -2, 0), (0.3, -0.2, 0.93), (0.0, 0.05, -1.0)]
)
def test_hole_frame_is_a_right_handed_frame_with_z_on_the_normal(normal) -> None:
    p = np.array([0.4, -0.1, 0.25])
    oMhole = hole_frame(p, normal)
    R = oMhole.rotation
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 2], np.asarray(normal) / np.linalg.norm(normal), atol=1e-12)
    np.testing.assert_array_equal(oMhole.translation, p)


def test_hole_frame_x_is_horizontal_on_a_wall() -> None:
    # a vertical plate (the usual flange): x lies in the horizontal plane
    R = hole_frame([0, 0, 0], [0.6, 0.8, 0.1]).rotation
    assert R[2, 0] == pytest.approx(0.0, abs=1e-12)
