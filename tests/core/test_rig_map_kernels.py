"""The live fast paths of :mod:`addon.core.rig_map`: one-frame kernels equal the plain quaternion products."""
from __future__ import annotations

import numpy as np
import pytest

from addon.core import rig_map
from addon.core import rotations as rot
from addon.core.action_smoothing import quat_to_euler

RNG = np.random.default_rng(7)


def _unit(n: int) -> np.ndarray:
    return rot.normalize(RNG.normal(size=(n, 4)))


def test_quat_kernel_is_the_product():
    x = _unit(9)
    pre, post = _unit(6), _unit(6)
    a, c = RNG.integers(0, 9, 6), RNG.integers(0, 9, 6)
    k = rig_map.QuatKernel.build(pre, a, c, post)
    want = rot.multiply(rot.multiply(pre, rot.multiply(rot.conjugate(x[a]), x[c])), post)
    np.testing.assert_allclose(k(x), want, atol=1e-12)  # the same sign, not only the same rotation


def test_quat_kernel_normalises_a_drifted_frame():
    x = _unit(4) * 1.01
    k = rig_map.QuatKernel.build(_unit(3), [0, 1, 2], [1, 2, 3], _unit(3), normalized=True)
    np.testing.assert_allclose(np.linalg.norm(k(x), axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_euler_rows_match_quat_to_euler(order):
    q = _unit(200)
    got = rig_map.EulerRows([order] * len(q))(q)
    np.testing.assert_allclose(got, quat_to_euler(q, order), atol=1e-9)


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_euler_rows_few_rows_equal_the_array_path(order):
    """A live frame's few Euler bones go row by row in plain floats: the same angles as the array ops."""
    q = _unit(rig_map.FEW_ROWS + 40)
    many = rig_map.EulerRows([order] * len(q))(q)
    few = np.concatenate([rig_map.EulerRows([order] * rig_map.FEW_ROWS)(q[s:s + rig_map.FEW_ROWS])
                          for s in range(0, len(q), rig_map.FEW_ROWS)])
    np.testing.assert_allclose(few, many, atol=1e-12)


@pytest.mark.parametrize("repeat", [1, 3])  # the row-by-row path and the array path
def test_euler_rows_mixed_orders_and_gimbal_lock(repeat):
    orders = ["XYZ", "ZYX", "YZX", "XYZ"] * repeat
    q = _unit(len(orders))
    q[3] = rot.from_axis_angle(np.array([0.0, 1.0, 0.0]), np.pi / 2)  # XYZ's middle angle at 90°
    got = rig_map.EulerRows(orders)(q)
    for r, o in enumerate(orders):
        # the same rotation (at gimbal lock the angle split is not unique)
        back = rot.normalize(_euler_to_quat(got[r], o))
        assert abs(abs(np.dot(back, q[r])) - 1.0) < 1e-9


def _euler_to_quat(angles: np.ndarray, order: str) -> np.ndarray:
    """Blender's Euler: the first axis of ``order`` applied first."""
    axis = {"X": 0, "Y": 1, "Z": 2}
    q = np.array([1.0, 0.0, 0.0, 0.0])
    for ch in order:
        a = angles[axis[ch]]
        e = np.zeros(4)
        e[0], e[1 + axis[ch]] = np.cos(a / 2), np.sin(a / 2)
        q = rot.multiply(e, q)
    return q


def test_rotation_modes_split_by_property():
    modes = ["QUATERNION", "XYZ", "AXIS_ANGLE", "ZXY", "QUATERNION"]
    q = _unit(5)
    m = rig_map.RotationModes(modes)
    props = {p: (w, rows.tolist()) for p, w, rows in m.props}
    assert props == {"rotation_quaternion": (4, [0, 4]), "rotation_axis_angle": (4, [2]),
                     "rotation_euler": (3, [1, 3])}
    vals = dict(zip([p for p, _, _ in m.props], m(q)))
    np.testing.assert_allclose(vals["rotation_quaternion"], q[[0, 4]])
    np.testing.assert_allclose(vals["rotation_euler"][0], quat_to_euler(q[1], "XYZ"), atol=1e-9)
    np.testing.assert_allclose(vals["rotation_euler"][1], quat_to_euler(q[3], "ZXY"), atol=1e-9)
    angle, axis = vals["rotation_axis_angle"][0, 0], vals["rotation_axis_angle"][0, 1:]
    back = np.concatenate(([np.cos(angle / 2)], np.sin(angle / 2) * axis))
    assert abs(abs(np.dot(back, q[2])) - 1.0) < 1e-12
