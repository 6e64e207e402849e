"""Rotation matrices from unit quaternions (w, x, y, z) and from angles about z, in numpy
or JAX (``xp``): shared by the Panda's kinematics and the spatial cable step."""
from __future__ import annotations

import numpy as np


def quat_to_mat(q, xp=np):
    """Unit quaternions [..., 4] (w, x, y, z) -> rotation matrices [..., 3, 3]."""
    w, x, y, z = (q[..., i] for i in range(4))
    return xp.stack([
        xp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        xp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        xp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def rot_z(a, xp=np):
    """Rotations about z by angles a [...] -> [..., 3, 3]."""
    c, s = xp.cos(a), xp.sin(a)
    o, i = xp.zeros_like(a), xp.ones_like(a)
    return xp.stack([xp.stack([c, -s, o], -1), xp.stack([s, c, o], -1),
                     xp.stack([o, o, i], -1)], -2)
