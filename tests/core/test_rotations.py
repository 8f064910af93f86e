import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sportreg.core.body import rotations as rot
from sportreg.core.errors import ParameterError


def random_quats(n, seed):
    return Rotation.random(n, random_state=seed).as_quat(scalar_first=True)


def test_matrix_round_trip_and_scipy_agreement():
    q = random_quats(200, 1)
    m = rot.quat_to_matrix(q)
    np.testing.assert_allclose(m, Rotation.from_quat(q, scalar_first=True).as_matrix(), atol=1e-12)
    back = rot.matrix_to_quat(m)
    assert np.all(back[:, 0] >= 0)
    np.testing.assert_allclose(rot.quat_angle_rad(q, back), 0.0, atol=1e-6)


def test_axis_angle_and_rotvec_round_trip():
    q = rot.quat_canonical(random_quats(200, 2))
    axis, angle = rot.quat_to_axis_angle(q)
    np.testing.assert_allclose(np.linalg.norm(axis, axis=1), 1.0)
    assert np.all((angle >= 0) & (angle <= np.pi))
    np.testing.assert_allclose(rot.axis_angle_to_quat(axis, angle), q, atol=1e-9)
    np.testing.assert_allclose(rot.rotvec_to_quat(rot.quat_to_rotvec(q)), q, atol=1e-9)


def test_hand_computed_values():
    q90z = rot.axis_angle_to_quat([0, 0, 1], np.pi / 2)
    np.testing.assert_allclose(q90z, [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-12)
    np.testing.assert_allclose(rot.quat_rotate(q90z, [1.0, 0, 0]), [0, 1.0, 0], atol=1e-12)
    np.testing.assert_allclose(rot.quat_to_matrix(q90z), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    assert rot.vector_angle_rad([1, 0, 0], [0, 2, 0]) == pytest.approx(np.pi / 2)
    assert rot.vector_angle_rad([1, 0, 0], [-3, 0, 0]) == pytest.approx(np.pi)


def test_sign_invariance():
    q = random_quats(100, 3)
    p = random_quats(100, 4)
    np.testing.assert_allclose(rot.quat_angle_rad(q, -q), 0.0, atol=1e-6)
    np.testing.assert_allclose(rot.quat_angle_rad(q, p), rot.quat_angle_rad(-q, p), atol=1e-12)
    np.testing.assert_allclose(rot.quat_to_matrix(q), rot.quat_to_matrix(-q), atol=1e-12)
    np.testing.assert_allclose(rot.quat_canonical(q), rot.quat_canonical(-q), atol=1e-12)
    expected = Rotation.from_quat(q, scalar_first=True).inv() * Rotation.from_quat(p, scalar_first=True)
    np.testing.assert_allclose(rot.quat_angle_rad(q, p), expected.magnitude(), atol=1e-6)
    m_angle = rot.matrix_angle_rad(rot.quat_to_matrix(q), rot.quat_to_matrix(p))
    np.testing.assert_allclose(m_angle, expected.magnitude(), atol=1e-6)


def test_multiply_and_rotate_match_scipy():
    a, b = random_quats(50, 5), random_quats(50, 6)
    ab = rot.quat_multiply(a, b)
    ref = (Rotation.from_quat(a, scalar_first=True) * Rotation.from_quat(b, scalar_first=True))
    np.testing.assert_allclose(rot.quat_angle_rad(ab, ref.as_quat(scalar_first=True)), 0.0, atol=1e-6)
    v = np.random.default_rng(7).normal(size=(50, 3))
    np.testing.assert_allclose(rot.quat_rotate(a, v), Rotation.from_quat(a, scalar_first=True).apply(v),
                               atol=1e-12)
    # Component-wise too (scipy's (x, y, z, w) order here, same sign as ours for these products).
    np.testing.assert_allclose(rot.quat_multiply(a, b)[:, [1, 2, 3, 0]], ref.as_quat(), rtol=0, atol=1e-14)
    np.testing.assert_allclose(rot.quat_conjugate(a)[:, [1, 2, 3, 0]],
                               Rotation.from_quat(a, scalar_first=True).inv().as_quat(), rtol=0, atol=1e-15)


def test_continuity_removes_sign_flips():
    t = np.linspace(0, np.pi, 40)
    q = rot.axis_angle_to_quat(np.tile([0, 1.0, 0], (40, 1)), 1.9 * t)
    flipped = q * np.where(np.arange(40) % 3 == 0, -1, 1)[:, None]
    cont = rot.quat_make_continuous(flipped)
    assert np.all(np.sum(cont[1:] * cont[:-1], axis=1) > 0)
    np.testing.assert_allclose(rot.quat_angle_rad(cont, q), 0.0, atol=1e-6)


def test_swing_twist_round_trip():
    q = random_quats(300, 8)
    axis = np.random.default_rng(9).normal(size=(300, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    swing, twist = rot.swing_twist(q, axis)
    np.testing.assert_allclose(np.sum(swing * axis, axis=1), 0.0, atol=1e-9)
    np.testing.assert_allclose(rot.quat_angle_rad(rot.from_swing_twist(swing, twist, axis), q), 0.0, atol=1e-6)
    pure = rot.axis_angle_to_quat(axis, np.full(300, 0.7))
    s2, t2 = rot.swing_twist(pure, axis)
    np.testing.assert_allclose(t2, 0.7, atol=1e-9)
    np.testing.assert_allclose(s2, 0.0, atol=1e-9)



def test_matrix_swing_twist_matches_scipy_path():
    # Random turns, tiny ones and half turns (every branch of the matrix-to-quaternion conversion).
    rng = np.random.default_rng(10)
    v = rng.normal(size=(3000, 3))
    v[:1000] *= rng.uniform(0, np.pi, size=(1000, 1)) / np.linalg.norm(v[:1000], axis=1, keepdims=True)
    v[1000:1100] *= 1e-9
    v[1100:1200] *= np.pi / np.linalg.norm(v[1100:1200], axis=1, keepdims=True)
    m = rot.quat_to_matrix(rot.rotvec_to_quat(v))
    axis = rng.normal(size=(3000, 3))
    s1, t1 = rot.swing_twist(rot.matrix_to_quat(m), axis)
    s2, t2 = rot.matrix_swing_twist(m, axis)
    # A twist of +-pi is one rotation: compare the swings only there.
    wrap = np.abs(np.abs(t1) - np.pi) < 1e-9
    np.testing.assert_allclose(t2[~wrap], t1[~wrap], atol=1e-12)
    np.testing.assert_allclose(s2[~wrap], s1[~wrap], atol=1e-12)
    np.testing.assert_allclose(rot.quat_angle_rad(rot.from_swing_twist(s2, t2, axis), rot.matrix_to_quat(m)), 0.0,
                               atol=1e-6)

def test_bad_input_is_named():
    with pytest.raises(ParameterError, match="zero quaternion"):
        rot.quat_to_matrix([0, 0, 0, 0])
    with pytest.raises(ParameterError, match="length 4"):
        rot.quat_to_matrix([1, 0, 0])


def test_cross3_is_numpy_cross_bit_for_bit():
    # Stage 3 relies on the same bits as np.cross (its results must not move with the speed-up).
    rng = np.random.default_rng(3)
    for shape_a, shape_b in [((3,), (3,)), ((40, 3), (40, 3)), ((5, 4, 3), (3,)), ((3,), (6, 3))]:
        a = rng.normal(size=shape_a) * 10.0 ** rng.uniform(-6, 6, size=shape_a)
        b = rng.normal(size=shape_b)
        assert np.array_equal(rot.cross3(a, b), np.cross(a, b))
    assert np.array_equal(rot.cross3(np.array([1.0, 0, 0]), np.array([0, 1.0, 0])), [0, 0, 1])
