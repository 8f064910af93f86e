"""Rotation helpers, vectorised over any leading axes.

Quaternions are (w, x, y, z), scalar first, unit norm. ``q`` and ``-q`` are the
same rotation: every function here that compares rotations is sign invariant.
Rotation matrices act on column vectors (``v_world = R @ v_local``).
Conversions go through ``scipy.spatial.transform.Rotation``; only the small
products used in hot loops (forward kinematics) are written out in numpy. Those match scipy to 1e-14
(tests) and are faster at 300 and 9,300 quaternions: multiply 14-85x, rotate 2-4x, angle 8-39x, conjugate
25-38x (scipy builds and normalises a Rotation per call). Scipy has no sign continuity or swing-twist split.
"""

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import ParameterError

_EPS = 1e-12


def _as_quat(q, name="q"):
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (4,):
        raise ParameterError(f"`{name}` must have a last axis of length 4 (w, x, y, z), got shape {q.shape}.")
    return q


def cross3(a, b):
    """``np.cross`` of (..., 3) vectors, with its arithmetic (the same bits) but without its per-call
    overhead (axis handling), which dominated on stage 3's single vectors."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(np.shape(a), np.shape(b)), dtype=np.result_type(a, b))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def quat_normalize(q):
    """Unit quaternions; a zero quaternion is an error, not a NaN."""
    q = _as_quat(q)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < _EPS):
        raise ParameterError("`q` contains a zero quaternion, which is not a rotation.")
    return q / n


def quat_to_matrix(q):
    """(..., 4) wxyz -> (..., 3, 3).

    Written out in numpy rather than through scipy: forward kinematics calls it on
    every posture (scipy's round trip was 10x slower); the tests check it against scipy.
    """
    q = quat_normalize(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    m = np.empty(q.shape[:-1] + (3, 3))
    m[..., 0, 0] = 1 - 2 * (yy + zz)
    m[..., 0, 1] = 2 * (xy - wz)
    m[..., 0, 2] = 2 * (xz + wy)
    m[..., 1, 0] = 2 * (xy + wz)
    m[..., 1, 1] = 1 - 2 * (xx + zz)
    m[..., 1, 2] = 2 * (yz - wx)
    m[..., 2, 0] = 2 * (xz - wy)
    m[..., 2, 1] = 2 * (yz + wx)
    m[..., 2, 2] = 1 - 2 * (xx + yy)
    return m


def matrix_to_quat(m):
    """(..., 3, 3) -> (..., 4) wxyz with w >= 0."""
    m = np.asarray(m, dtype=float)
    if m.shape[-2:] != (3, 3):
        raise ParameterError(f"`m` must end in (3, 3), got shape {m.shape}.")
    q = Rotation.from_matrix(m.reshape(-1, 3, 3)).as_quat(scalar_first=True)
    q = quat_canonical(q)
    return q.reshape(m.shape[:-2] + (4,))


def quat_to_axis_angle(q):
    """(..., 4) -> (axis (..., 3) unit, angle_rad (...) in [0, pi]). Identity gives axis (1, 0, 0)."""
    rotvec = quat_to_rotvec(q)
    angle_rad = np.linalg.norm(rotvec, axis=-1)
    safe = np.where(angle_rad[..., None] > _EPS, rotvec / np.maximum(angle_rad[..., None], _EPS), 0.0)
    safe[..., 0] = np.where(angle_rad > _EPS, safe[..., 0], 1.0)
    return safe, angle_rad


def axis_angle_to_quat(axis, angle_rad):
    """Unit axis (..., 3) and angle (...) in radians -> (..., 4) wxyz."""
    axis = np.asarray(axis, dtype=float)
    n = np.linalg.norm(axis, axis=-1, keepdims=True)
    if np.any(n < _EPS):
        raise ParameterError("`axis` contains a zero vector.")
    return rotvec_to_quat(axis / n * np.asarray(angle_rad, dtype=float)[..., None])


def quat_to_rotvec(q):
    """(..., 4) -> rotation vector (..., 3) in radians, angle in [0, pi]."""
    q = quat_normalize(q)
    r = Rotation.from_quat(q.reshape(-1, 4), scalar_first=True).as_rotvec()
    return r.reshape(q.shape[:-1] + (3,))


def rotvec_to_quat(v):
    """Rotation vector (..., 3) in radians -> (..., 4) wxyz with w >= 0."""
    v = np.asarray(v, dtype=float)
    q = Rotation.from_rotvec(v.reshape(-1, 3)).as_quat(scalar_first=True)
    return quat_canonical(q).reshape(v.shape[:-1] + (4,))


def quat_canonical(q):
    """Flip each quaternion to the hemisphere w >= 0 (ties broken on the first non-zero component)."""
    q = np.array(q, dtype=float)
    flat = q.reshape(-1, 4)
    lead = flat[np.arange(len(flat)), np.argmax(np.abs(flat) > 1e-15, axis=1)]
    sign = np.where(flat[:, 0] != 0, np.sign(flat[:, 0]), np.sign(lead))
    flat *= np.where(sign == 0, 1.0, sign)[:, None]
    return flat.reshape(q.shape)


def quat_multiply(a, b):
    """Hamilton product a * b (apply b first, then a), broadcasting."""
    a = _as_quat(a, "a")
    b = _as_quat(b, "b")
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quat_conjugate(q):
    q = _as_quat(q)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_rotate(q, v):
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4)."""
    q = _as_quat(q)
    v = np.asarray(v, dtype=float)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_angle_rad(a, b):
    """Geodesic angle between rotations a and b, radians in [0, pi]; sign invariant."""
    a = quat_normalize(a)
    b = quat_normalize(b)
    dot = np.abs(np.sum(a * b, axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def matrix_angle_rad(ra, rb):
    """Geodesic angle between rotation matrices, radians in [0, pi]."""
    ra = np.asarray(ra, dtype=float)
    rb = np.asarray(rb, dtype=float)
    rel = np.einsum("...ji,...jk->...ik", ra, rb)
    cos = (np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


def vector_angle_rad(u, v):
    """Angle between direction vectors u and v (..., 3), radians in [0, pi]; zero vectors give 0."""
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    cross = np.linalg.norm(np.cross(u, v), axis=-1)
    dot = np.sum(u * v, axis=-1)
    return np.arctan2(cross, dot)


def quat_make_continuous(q, axis=0):
    """Flip signs along ``axis`` so consecutive quaternions lie in the same hemisphere.

    Keyframed quaternion channels interpolate component-wise: a sign flip between
    two keys would swing the bone the long way round.
    """
    q = np.array(_as_quat(q), dtype=float)
    q = np.moveaxis(q, axis, 0)
    if len(q) > 1:
        dots = np.sum(q[1:] * q[:-1], axis=-1)
        flips = np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)
        q[1:] *= flips[..., None]
    return np.moveaxis(q, 0, axis)


def swing_twist(q, twist_axis):
    """Decompose q = swing * twist, with twist about the unit ``twist_axis`` (..., 3).

    Returns (swing_rotvec (..., 3) perpendicular to the axis, twist_rad (...) in (-pi, pi]).
    """
    q = quat_canonical(quat_normalize(q))
    axis = np.asarray(twist_axis, dtype=float)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    proj = np.sum(q[..., 1:] * axis, axis=-1)
    twist_rad = 2.0 * np.arctan2(proj, q[..., 0])
    twist_rad = np.where(twist_rad > np.pi, twist_rad - 2 * np.pi, twist_rad)
    twist_q = axis_angle_to_quat(np.broadcast_to(axis, q.shape[:-1] + (3,)), twist_rad)
    swing_q = quat_multiply(q, quat_conjugate(twist_q))
    return quat_to_rotvec(swing_q), twist_rad


def _quat_from_matrix_coefficients():
    """(9, 16) and (16,): the four candidate quaternions (w, x, y, z) of scipy's (Markley 2008) matrix to
    quaternion conversion, one per largest component (x, y, z, then w), as linear maps of the flat matrix."""
    coeff, const = np.zeros((4, 4, 9)), np.zeros((4, 4))
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        coeff[i, 1 + i, [3 * i + i, 3 * j + j, 3 * k + k]] = [1, -1, -1]  # 1 - trace + 2 m_ii
        const[i, 1 + i] = 1
        coeff[i, 1 + j, [3 * j + i, 3 * i + j]] = 1
        coeff[i, 1 + k, [3 * k + i, 3 * i + k]] = 1
        coeff[i, 0, [3 * k + j, 3 * j + k]] = [1, -1]
        coeff[3, 1 + i, [3 * k + j, 3 * j + k]] = [1, -1]
    coeff[3, 0, [0, 4, 8]] = 1  # 1 + trace
    const[3, 0] = 1
    return coeff.reshape(16, 9).T, const.reshape(16)


_QUAT_FROM_MATRIX = _quat_from_matrix_coefficients()
_DIAGONAL_AND_TRACE = np.array([[1, 0, 0, 1], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0], [0, 1, 0, 1],
                                [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 1, 1]], dtype=float)


def matrix_swing_twist(m, twist_axis):
    """:func:`swing_twist` of rotation matrices (..., 3, 3), written out in numpy: stage 3 checks the joint
    limits of a few dozen rotations per BP node visit, where scipy's cost per call dominated. The tests
    check it against ``swing_twist(matrix_to_quat(m), twist_axis)``."""
    m = np.asarray(m, dtype=float)
    flat = m.reshape(m.shape[:-2] + (9,))
    coeff, const = _QUAT_FROM_MATRIX
    candidates = (flat @ coeff + const).reshape(m.shape[:-2] + (4, 4))
    choice = np.argmax(flat @ _DIAGONAL_AND_TRACE, axis=-1)
    q = np.take_along_axis(candidates, choice[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    q = np.where(q[..., :1] < 0, -q, q)
    if np.any(q[..., 0] == 0):  # a half turn: quat_canonical's tie rule
        q = quat_canonical(q)
    w, v = q[..., 0], q[..., 1:]
    axis = np.asarray(twist_axis, dtype=float)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    proj = np.sum(v * axis, axis=-1)
    twist_rad = 2.0 * np.arctan2(proj, w)  # in [-pi, pi] since w >= 0
    # swing = q * conj(twist), twist = (cos, sin * axis) of half the twist angle.
    c, s = np.cos(twist_rad / 2), np.sin(twist_rad / 2)
    swing_w = w * c + proj * s
    swing_v = c[..., None] * v - (w * s)[..., None] * axis - s[..., None] * cross3(v, axis)
    flip = np.where(swing_w < 0, -1.0, 1.0)
    n = np.linalg.norm(swing_v, axis=-1)
    angle = 2.0 * np.arctan2(n, swing_w * flip)
    scale = np.where(n > _EPS, angle / np.maximum(n, _EPS), 2.0) * flip  # angle / sin(angle / 2) -> 2 at 0
    return scale[..., None] * swing_v, twist_rad


def from_swing_twist(swing_rotvec, twist_rad, twist_axis):
    """Inverse of :func:`swing_twist`."""
    axis = np.asarray(twist_axis, dtype=float)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    twist_rad = np.asarray(twist_rad, dtype=float)
    twist_q = axis_angle_to_quat(np.broadcast_to(axis, twist_rad.shape + (3,)), twist_rad)
    return quat_multiply(rotvec_to_quat(swing_rotvec), twist_q)


def min_rotation_matrix(u, v):
    """Rotation matrix of the smallest angle turning unit vector u onto unit vector v (180 deg: about
    an axis perpendicular to u)."""
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    axis = np.cross(u, v)
    sin, cos = np.linalg.norm(axis), float(u @ v)
    if sin < 1e-12:
        if cos > 0:
            return np.eye(3)
        perp = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
        return quat_to_matrix(rotvec_to_quat(np.pi * perp / np.linalg.norm(perp)))
    return quat_to_matrix(rotvec_to_quat(axis / sin * np.arctan2(sin, cos)))
