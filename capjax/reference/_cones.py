"""Linearised friction cones of the reference: 4-generator pyramids.

:func:`reference_generators` maps contact normals ``(K, 3)``, friction
coefficients ``mu`` (scalar or ``(K,)``) and optional first tangents ``(K, 3)``
to the unit generators ``(K, 4, 3)`` of each contact's inscribed pyramid, in
float64 NumPy.
"""

from __future__ import annotations

import math

import numpy as np


def reference_generators(normals, mu, tangents=None) -> np.ndarray:
    """Unit generators of the linearised (4-sided pyramid) friction cones.

    Parameters
    ----------
    normals : (K, 3) array
        Contact normals (any length > 0; normalised here).
    mu : float or (K,) array
        Friction coefficients.
    tangents : (K, 3) array or None
        Optional first tangent directions.  They are projected orthogonally
        to the normal and normalised.  Without them (authors' code):
        ``t1 = n x (0, 1, 0)``, or ``n x (1, 0, 0)`` when
        ``||n x (0, 1, 0)|| < 1e-6``, normalised.

    Returns
    -------
    (K, 4, 3) array
        ``u_k = n + s1 (mu/sqrt 2) t1 + s2 (mu/sqrt 2) t2`` with ``t2 = n x t1``
        and (s1, s2) in the order (+,+), (+,-), (-,+), (-,-); each normalised to
        unit length.  Contact force = sum_k lambda_k u_k, lambda >= 0.
    """
    n = np.atleast_2d(np.asarray(normals, dtype=np.float64))
    K = n.shape[0]
    nn = np.linalg.norm(n, axis=1, keepdims=True)
    if np.any(nn <= 0.0):
        raise ValueError("contact normals must be non-zero")
    n = n / nn
    mu = np.broadcast_to(np.asarray(mu, dtype=np.float64), (K,))
    if tangents is not None:
        t = np.atleast_2d(np.asarray(tangents, dtype=np.float64))
        t1 = t - np.sum(t * n, axis=1, keepdims=True) * n
    else:
        t1 = np.cross(n, np.array([0.0, 1.0, 0.0]))
        small = np.linalg.norm(t1, axis=1) < 1e-6
        if np.any(small):
            t1[small] = np.cross(n[small], np.array([1.0, 0.0, 0.0]))
    tn = np.linalg.norm(t1, axis=1, keepdims=True)
    if np.any(tn <= 0.0):
        raise ValueError("tangent parallel to the normal")
    t1 = t1 / tn
    t2 = np.cross(n, t1)
    k = (mu / math.sqrt(2.0))[:, None]
    u = np.stack(
        [n + k * t1 + k * t2, n + k * t1 - k * t2, n - k * t1 + k * t2, n - k * t1 - k * t2],
        axis=1,
    )
    return u / np.linalg.norm(u, axis=2, keepdims=True)
