r"""Whether a brace's normal force is statically determined: the directions along which the
joints cannot move a braced point, and the band of normal force the friction along them leaves.

The joints feel a contact force f [N] at a braced point only through :math:`J^T f`, with J the
point's 3 x n translational Jacobian, so the joint torques fix f only up to J's left null space:
the unit directions d (world) along which the actuated joints cannot move the point,
:math:`d^T J = 0`. With D an orthonormal basis of them, the normal force :math:`f_n = n^T f` is
determined exactly when :math:`D^T n = 0`. Otherwise the unmovable direction closest to the
normal n is :math:`d^* = D D^T n / s` with

.. math::
    s = \lVert D^T n \rVert = \sin\varphi,\qquad d^* = \sin\varphi\, n + \cos\varphi\, t^*,

t* a tangent of the surface. Every :math:`f = f_{nd} n + \lambda d^*` gives the joints the same
torque as :math:`f_{nd} n`: a friction force :math:`\lambda\cos\varphi` along t* acts on them
like the normal force :math:`-\lambda\sin\varphi`. With no other tangential force, the friction
cone :math:`|\lambda|\cos\varphi \le \mu f_n` then leaves, at the law's :math:`f_{nd}`,

.. math::
    \frac{f_{nd}}{1 + \mu\tan\varphi} \le f_n \le \frac{f_{nd}}{1 - \mu\tan\varphi}

(no upper bound once :math:`\mu\tan\varphi \ge 1`); a frictionless surface
(:math:`\mu = 0`) determines f_n whenever :math:`\cos\varphi > 0`, and a normal the joints
cannot move at all (:math:`\cos\varphi = 0`) leaves any :math:`f_n \ge 0`.

The rank rule and the bound on s come from round-off, not a chosen cut-off. A backward-stable
SVD returns the singular values of J + E with :math:`\lVert E\rVert \le c\,\epsilon\,\sigma_1`,
c = max(3, n) (the convention of :func:`numpy.linalg.matrix_rank`): a singular value at most
:math:`c\epsilon\sigma_1` is zero to working precision. The posture itself puts the point
where it is meant to be only to the initial posture's tolerance :math:`\delta`
(:data:`~bracemj.core.ik.POSTURE_TOLERANCE_M`): the nearest exact posture is
:math:`\lVert\Delta q\rVert \le \delta/\sigma_r` away (:math:`\sigma_r` the smallest kept
singular value, the point's shortest lever [m/rad]), which turns every link by at most
:math:`\lVert\Delta q\rVert_1 \le \sqrt n\,\delta/\sigma_r` and so changes J's columns (none
longer than :math:`\sigma_1`) by at most :math:`\sqrt n\,\delta\,\sigma_1/\sigma_r`, to first
order. By Wedin's theorem the computed null space is then turned by at most

.. math::
    s_0 = \frac{c\,\epsilon\,\sigma_1 + \sqrt n\,\delta\,\sigma_1 / \sigma_r}{\sigma_r},

which bounds both the s and the :math:`\cos\varphi` of a determinate brace: below it f_n is
reported determined (on the shipped UR5, s = 5.8e-17 against s_0 = 6.1e-9, and 2.5e-10 at a
posture the IK left 1.1e-10 m from its target; the pusher's elbow 0.66, the Panda's link 3 0.13).
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from bracemj.core.case import Case
from bracemj.core.ik import POSTURE_TOLERANCE_M

#: Machine epsilon of the float64 arithmetic the Jacobian and its SVD are computed in [-].
_EPS = float(np.finfo(float).eps)
#: The smallest c of the round-off bound c eps sigma_1 (numpy.linalg.matrix_rank's max(M, N), M = 3).
_POINT_ROWS = 3


@dataclasses.dataclass(frozen=True)
class Determinacy:
    """The static determinacy of one brace's normal force at one posture.

    Attributes:
        site: The braced site.
        unmovable: (k, 3) unit world directions along which the joints cannot move the site [-].
        closest: d* = D D^T n / s, the unmovable direction closest to the normal, (3,) [-]
            (zeros when s = 0).
        normal_component: s = ||D^T n||, the sine of the angle phi between the normal and the
            directions the site can move in (the range of J) [-].
        tolerance: s_0, the bound from round-off and the posture's tolerance on s and on
            cos(phi) [-] (the module).
        friction: The surface's mu [-].
        force_N: The law's f_nd [N].
        determined: Whether the joint torques fix f_n: s within its bound, or a frictionless
            surface and a normal the joints can move (cos(phi) above the bound).
        band_N: (low, high), the normal forces [N] the friction cone allows at f_nd; high is
            ``math.inf`` when unbounded; low == high == f_nd when f_n is determined.
    """

    site: str
    unmovable: np.ndarray
    closest: np.ndarray
    normal_component: float
    tolerance: float
    friction: float
    force_N: float
    determined: bool
    band_N: tuple[float, float]


def normal_force_determinacy(*, site: str, jacobian: np.ndarray, normal: np.ndarray, friction: float,
                             force_N: float, posture_tolerance_m: float = POSTURE_TOLERANCE_M) -> Determinacy:
    r"""The determinacy of a braced point's normal force (the module's formulas).

    Args:
        site: The braced site's name (for messages).
        jacobian: Its translational Jacobian over the actuated joints, (3, n) [m/rad or -].
        normal: The surface's unit normal at the point, (3,) [-].
        friction: The surface's friction coefficient mu, >= 0 [-].
        force_N: The law's f_nd [N].
        posture_tolerance_m: delta, how far the posture may leave the point from where it is meant
            to be [m] (0: an exact posture, round-off only).

    Returns:
        The unmovable directions, s, its bound s_0, whether f_n is determined and its band.
    """
    jac = np.asarray(jacobian, dtype=float)
    nrm = np.asarray(normal, dtype=float)
    u, sv, _ = np.linalg.svd(jac, full_matrices=True)
    rank_tol = max(_POINT_ROWS, jac.shape[1]) * _EPS * sv[0]
    rank = int(np.count_nonzero(sv > rank_tol))
    lever = sv[rank - 1] if rank else math.inf       # sigma_r [m/rad]; no kept value: no perturbation to bound
    tolerance = (rank_tol + math.sqrt(jac.shape[1]) * posture_tolerance_m * sv[0] / lever) / lever
    unmovable = u[:, rank:].T
    along = unmovable.T @ (unmovable @ nrm)
    s = float(np.linalg.norm(along))
    cos_phi = float(np.linalg.norm(u[:, :rank].T @ nrm))   # exact complement of s, not sqrt(1 - s^2)
    determined = bool(s <= tolerance or (friction == 0.0 and cos_phi > tolerance))
    band = (force_N, force_N) if determined else _band(sin_phi=s, cos_phi=cos_phi, tolerance=tolerance,
                                                        friction=friction, force_N=force_N)
    return Determinacy(site=site, unmovable=unmovable, closest=along / s if s > 0.0 else along, normal_component=s,
                       tolerance=tolerance, friction=friction, force_N=force_N, determined=determined, band_N=band)


def _band(*, sin_phi: float, cos_phi: float, tolerance: float, friction: float, force_N: float
          ) -> tuple[float, float]:
    """(low, high) of an indeterminate f_n [N] (the module's band)."""
    if cos_phi <= tolerance:
        return (0.0, math.inf)
    mu_tan = friction * sin_phi / cos_phi
    return (force_N / (1.0 + mu_tan), force_N / (1.0 - mu_tan) if mu_tan < 1.0 else math.inf)


def brace_determinacy(case: Case, model: mujoco.MjModel, data: mujoco.MjData) -> list[Determinacy]:
    """Per active brace of ``case``, the determinacy of its normal force at ``data``'s posture, on
    the plant's surfaces and friction (``[plant]``: the physics decides it).

    Args:
        case: The braces (none for a free arm).
        model: The compiled plant (every dof an actuated joint).
        data: MjData at the posture (kinematics done).
    """
    braces = case.active_braces
    surfaces = case.plant.brace_surfaces(braces)
    frictions = case.plant.brace_frictions(braces)
    out = []
    for b, surface, mu in zip(braces, surfaces, frictions, strict=True):
        site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, b.site)
        jac = np.zeros((3, model.nv))
        mujoco.mj_jacSite(model, data, jac, None, site)
        out.append(normal_force_determinacy(site=b.site, jacobian=jac, normal=surface.normal_at(data.site_xpos[site]),
                                            friction=mu, force_N=b.force_N))
    return out
