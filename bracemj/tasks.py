"""The null-space tasks of Eq. 24: each gives task rows R (k x nv) and a PD force e (k), and
contributes R^T e to l. Parameters carry a leading batch axis (n runs).

- :class:`PointTask`: a site follows the circle along the axes it can move in (the hand);
- :class:`TangentialTask`: a braced site is held at its target along its surface (the paper's
  y_d2 row); on a planar arm only the tangent in the arm's plane, t = n x w / ||n x w||, is
  used (w the plane's normal), in 3-D both tangents;
- :class:`PostureTask`: joint-space PD toward the initial posture, projected into the null
  space of the other tasks' rows.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import numpy as np

from bracemj.surfaces import Surface, perpendicular


class Task(Protocol):
    """What the controller asks of a task."""

    def evaluate(self, state, rdot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rows (n, k, nv) [m/rad], e (n, k) [N]) at ``state``; ``rdot`` (n, 1 + p, 3) [m/s]."""
        ...


@dataclasses.dataclass(frozen=True)
class PointTask:
    """Site ``site_index`` of the state follows r_d(t) = c + rho (cos wt u + sin wt v) along ``axes``.

    .. math::
        e = K_p\\,P(r_d - r) + K_d\\,P(\\dot r_d - \\dot r),\\qquad R = P J.

    Attributes:
        site_index: Index into ``State.site_pos_m`` (0: the hand).
        axes: P, the world directions the site is driven along, (k, 3) [-].
        center_m: c, (n, 3) [m].
        radius_m: rho, (n,) [m].
        omega_rad_per_s: w = 2 pi / T_c, (n,) [rad/s].
        u: (n, 3) [-].
        v: (n, 3) [-].
        kp_N_per_m: (n,) [N/m].
        kd_Ns_per_m: (n,) [N s/m].
    """

    site_index: int
    axes: np.ndarray
    center_m: np.ndarray
    radius_m: np.ndarray
    omega_rad_per_s: np.ndarray
    u: np.ndarray
    v: np.ndarray
    kp_N_per_m: np.ndarray
    kd_Ns_per_m: np.ndarray

    def target(self, time_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(r_d, rdot_d) at t, each (n, 3) [m, m/s]."""
        wt = (self.omega_rad_per_s * time_s)[:, None]
        c, s = np.cos(wt), np.sin(wt)
        rho = self.radius_m[:, None]
        pos = self.center_m + rho * (c * self.u + s * self.v)
        vel = (rho * self.omega_rad_per_s[:, None]) * (-s * self.u + c * self.v)
        return pos, vel

    def evaluate(self, state, rdot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(P J, K_p P(r_d - r) + K_d P(rdot_d - rdot))."""
        pos, vel = self.target(state.time_s)
        i = self.site_index
        rows = np.matmul(self.axes, state.site_jac[:, i])
        e = (self.kp_N_per_m[:, None] * ((pos - state.site_pos_m[:, i]) @ self.axes.T)
             + self.kd_Ns_per_m[:, None] * ((vel - rdot[:, i]) @ self.axes.T))
        return rows, e

    def target_and_error(self, state) -> tuple[np.ndarray, np.ndarray]:
        """(r_d (n, 3) [m], ||P(r_d - r)|| (n,) [m])."""
        pos, _ = self.target(state.time_s)
        return pos, np.linalg.norm((pos - state.site_pos_m[:, self.site_index]) @ self.axes.T, axis=-1)


@dataclasses.dataclass(frozen=True)
class TangentialTask:
    """Brace site ``site_index`` held at ``target_m`` along its surface's tangents.

    .. math::
        e = K_p\\,T(r_t - r) - K_d\\,T\\dot r,\\qquad R = T J,

    with T the tangent rows at the site's current position (one row in the plane of a planar arm).

    Attributes:
        site_index: Index into ``State.site_pos_m`` (1 + brace index).
        surface: The brace's surface.
        plane_normal: w of a planar arm's plane, or None in 3-D.
        target_m: (n, 3) [m].
        kp_N_per_m: (n,) [N/m].
        kd_Ns_per_m: (n,) [N s/m].
    """

    site_index: int
    surface: Surface
    plane_normal: np.ndarray | None
    target_m: np.ndarray
    kp_N_per_m: np.ndarray
    kd_Ns_per_m: np.ndarray

    def tangents(self, pos_m: np.ndarray) -> np.ndarray:
        """T at the site positions, (n, k, 3) [-]."""
        nrm = self.surface.normal_at(pos_m)
        if self.plane_normal is not None:
            t = np.cross(nrm, self.plane_normal)
            return (t / np.linalg.norm(t, axis=-1, keepdims=True))[:, None, :]
        t1 = np.stack([perpendicular(n) for n in nrm])
        return np.stack([t1, np.cross(nrm, t1)], axis=1)

    def evaluate(self, state, rdot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(T J, K_p T(r_t - r) - K_d T rdot)."""
        i = self.site_index
        pos = state.site_pos_m[:, i]
        t = self.tangents(pos)
        rows = np.matmul(t, state.site_jac[:, i])
        e = (self.kp_N_per_m[:, None] * np.matmul(t, (self.target_m - pos)[:, :, None])[..., 0]
             - self.kd_Ns_per_m[:, None] * np.matmul(t, rdot[:, i, :, None])[..., 0])
        return rows, e


@dataclasses.dataclass(frozen=True)
class PostureTask:
    """Joint PD toward ``qref_rad`` in the null space of the rows of ``prior`` tasks.

    .. math::
        \\tau_p = (I - R^T (R R^T)^{-1} R)\\,(K_p (q_{ref} - q) - K_d \\dot q).

    Attributes:
        prior: The tasks whose rows R it must not disturb.
        qref_rad: (n, nv) [rad].
        kp_Nm_per_rad: (n,) [N m/rad].
        kd_Nms_per_rad: (n,) [N m s/rad].
    """

    prior: tuple
    qref_rad: np.ndarray
    kp_Nm_per_rad: np.ndarray
    kd_Nms_per_rad: np.ndarray

    def evaluate(self, state, rdot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(I - R^+ R rows, e): returned as rows = identity projected, so that rows^T e = tau_p."""
        raw = (self.kp_Nm_per_rad[:, None] * (self.qref_rad - state.qpos)
               - self.kd_Nms_per_rad[:, None] * state.qvel)
        r = np.concatenate([t.evaluate(state, rdot)[0] for t in self.prior], axis=1)
        x = np.linalg.solve(np.matmul(r, np.swapaxes(r, -1, -2)), np.matmul(r, raw[:, :, None]))
        projected = raw - np.matmul(np.swapaxes(r, -1, -2), x)[..., 0]
        nv = raw.shape[1]
        return np.broadcast_to(np.eye(nv), (raw.shape[0], nv, nv)), projected
