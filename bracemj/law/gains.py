r"""Task gains from a bandwidth and a damping ratio: the same meaning on any arm.

A task of d rows W (d x 3) at a site with Jacobian J sees the free arm's task-space inertia
at the initial posture

.. math::
    \Lambda = (W J M^{-1} J^T W^T)^{-1},\qquad
    \bar\Lambda = \operatorname{tr}(\Lambda) / d,

and its PD gains for the bandwidth f and damping ratio zeta are

.. math::
    K_p = \bar\Lambda\,\omega^2,\qquad K_d = 2\zeta\bar\Lambda\,\omega,\qquad \omega = 2\pi f,

so that a task row of inertia \bar\Lambda closes a second-order loop of natural frequency
omega. \bar\Lambda is the mean of Λ's eigenvalues: rows heavier than it respond slower, lighter
ones faster (by the square root of the ratio).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from bracemj.core import compat
from bracemj.errors import ModelError


def task_inertia(model: mujoco.MjModel, data: mujoco.MjData, *, site: int, rows: np.ndarray) -> float:
    """\\bar\\Lambda of the rows ``rows`` (d, 3) [-] at site ``site`` [kg] (``data`` forwarded).

    tr(Λ) is the sum of the reciprocal eigenvalues of the symmetric W J M^-1 J^T W^T [1/kg].

    Raises:
        ModelError: A direction of the rows that no joint moves (an eigenvalue within round-off,
            nv eps of the largest, of zero): its inertia, and so its gains, are unbounded.
    """
    jac = np.zeros((3, model.nv))
    compat.site_jacobian(model, data, jac, site)
    wj = rows @ jac
    minv_jt = np.zeros_like(wj)
    compat.solve_mass(model, data, minv_jt, np.ascontiguousarray(wj))
    mobility = np.linalg.eigvalsh(0.5 * (wj @ minv_jt.T + minv_jt @ wj.T))   # [1/kg], ascending
    if not mobility[0] > model.nv * np.finfo(float).eps * mobility[-1]:
        raise ModelError(f"site {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SITE, site)!r}: no joint moves it "
                         f"along a direction of its task rows {np.round(rows, 6).tolist()}, so no bandwidth has "
                         "gains there; give K_p and K_d instead, or rows the joints move")
    return float(np.sum(1.0 / mobility) / rows.shape[0])


def task_gains(model: mujoco.MjModel, data: mujoco.MjData, *, site: int, rows: np.ndarray, bandwidth_Hz: float,
               damping_ratio: float) -> tuple[float, float]:
    """(K_p [N/m], K_d [N s/m]) of a task of rows ``rows`` at ``site`` for the bandwidth f [Hz]
    and the damping ratio zeta [-] (see the module)."""
    lam = task_inertia(model, data, site=site, rows=rows)
    omega = 2.0 * math.pi * bandwidth_Hz
    return lam * omega * omega, 2.0 * damping_ratio * lam * omega
