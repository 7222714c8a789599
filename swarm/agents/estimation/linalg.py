"""Small dense linear-algebra kernels the compiled estimators share (numba, no allocation).

:func:`cholesky` factors a covariance's leading block in place of a scratch matrix and says whether it is
positive definite to working precision (the callers then fall back to an explicit inverse or an LU solve, as
their numpy references do); :func:`whitened_norm2` is ``y^T S^-1 y`` from that factor (a NIS or NEES).
Used by the INS kernels (:mod:`swarm.agents.estimation.ins_kernels`) and the batched EKF-SLAM kernels
(:mod:`swarm.agents.slam.batched_kernels`).
"""

from __future__ import annotations

import math

import numba

from swarm.jit import LEAF


@numba.njit(**LEAF)
def cholesky(S, L, m):
    """``L`` (lower) with ``L L^T`` = the leading ``m x m`` block of ``S``; False where it is not positive
    definite to working precision (``L`` then partly written)."""
    for j in range(m):
        d = S[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return False
        L[j, j] = math.sqrt(d)
        for r in range(j + 1, m):
            t = S[r, j]
            for k in range(j):
                t -= L[r, k] * L[j, k]
            L[r, j] = t / L[j, j]
    return True


@numba.njit(**LEAF)
def whitened_norm2(L, y, z, m):
    """``|L^-1 y|^2`` (``z`` receives ``L^-1 y``): ``y^T S^-1 y`` for ``S = L L^T``."""
    s = 0.0
    for r in range(m):
        t = y[r]
        for k in range(r):
            t -= L[r, k] * z[k]
        z[r] = t / L[r, r]
        s += z[r] * z[r]
    return s


__all__ = ["cholesky", "whitened_norm2"]
