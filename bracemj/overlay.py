"""What the video and the viewer draw on top of the arm, in one place.

- the target circle (green line) and the current target point (green dot);
- the hand's trail (yellow line) over the last trajectory period;
- an arrow at the elbow (red) pointing up, the table's push on the arm: its length is
  MuJoCo's contact normal force times :data:`FORCE_ARROW_M_PER_N`, and it is absent
  whenever that force is zero (free arm, contact lost);
- a text line with the time t, the motor energy E_sum so far and the normal force f_n.

Everything lies in the arm's plane x = 0. The functions append ``mjvGeom`` entries to a
``mjvScene`` (the offscreen renderer's scene, or the passive viewer's ``user_scn``).
"""

from __future__ import annotations

import collections
import dataclasses
import itertools
import math

import mujoco
import numpy as np

from bracemj import mjcompat
from bracemj.trajectory import Circle

#: Arrow length per newton of normal force [m/N]: the paper's f_nd = 30 N draws 0.15 m.
FORCE_ARROW_M_PER_N = 0.005
#: Arrow shaft radius [m]; wider than the links (0.018 m) so that it shows around link 3
#: when that link stands upright over the elbow.
FORCE_ARROW_RADIUS_M = 0.025
#: Line segments of the target circle.
CIRCLE_SEGMENTS = 64
#: Line widths [px].
CIRCLE_WIDTH_PX = 2.0
TRAIL_WIDTH_PX = 3.0
#: Spacing of the points of the hand's trail [s].
TRAIL_SPACING_S = 0.05
#: Radius of the current-target dot [m].
TARGET_DOT_RADIUS_M = 0.012

#: Colours (RGBA in [0, 1]). The arrow is the only strongly red object in the picture
#: (links are blue, the table brown, the trail yellow, the circle green), which the tests use.
ARROW_RGBA = np.array([0.95, 0.05, 0.05, 1.0], np.float32)
CIRCLE_RGBA = np.array([0.1, 0.75, 0.2, 1.0], np.float32)
TRAIL_RGBA = np.array([1.0, 0.85, 0.1, 1.0], np.float32)
_EYE = np.eye(3).ravel()
_ZERO3 = np.zeros(3)


@dataclasses.dataclass(frozen=True)
class OverlayState:
    """What the overlays show at one instant.

    Attributes:
        t_s: Simulated time [s].
        braced: Whether the braced law runs (shown in the text).
        target_m: Target hand position (y, z) [m].
        elbow_m: Elbow position (y, z) [m].
        normal_force_N: MuJoCo's contact normal force on the elbow [N] (0 when free).
        energy_J: Motor input energy E_sum from t = 0 to t_s, summed over the motors [J].
    """

    t_s: float
    braced: bool
    target_m: tuple[float, float]
    elbow_m: tuple[float, float]
    normal_force_N: float
    energy_J: float


class Trail:
    """The hand's recent path: points at least ``spacing_s`` apart, within the last ``window_s``.

    Args:
        window_s: How far back the trail reaches [s] (one trajectory period by default in
            the callers).
        spacing_s: Minimum time between kept points [s].
    """

    def __init__(self, *, window_s: float, spacing_s: float) -> None:
        self.window_s = window_s
        self.spacing_s = spacing_s
        self._points: collections.deque[tuple[float, float, float]] = collections.deque()

    def add(self, t_s: float, y_m: float, z_m: float) -> None:
        """Record the hand at time ``t_s``; a time earlier than the last point clears the trail."""
        pts = self._points
        if pts and t_s < pts[-1][0]:
            pts.clear()
        if pts and t_s - pts[-1][0] < self.spacing_s:
            return
        pts.append((t_s, y_m, z_m))
        while t_s - pts[0][0] > self.window_s:
            pts.popleft()

    def clear(self) -> None:
        """Forget every point."""
        self._points.clear()

    @property
    def points_m(self) -> list[tuple[float, float]]:
        """The kept (y, z) points, oldest first [m]."""
        return [(y, z) for _, y, z in self._points]


def circle_points(circle: Circle, *, segments: int = CIRCLE_SEGMENTS) -> list[tuple[float, float]]:
    """The closed polyline (y, z) of the target circle, segments + 1 points [m]."""
    a = np.linspace(0.0, 2.0 * math.pi, segments + 1)
    yc, zc = circle.center_m
    return list(zip((yc + circle.radius_m * np.cos(a)).tolist(), (zc + circle.radius_m * np.sin(a)).tolist(),
                    strict=True))


def text_line(state: OverlayState) -> str:
    """The overlay text, e.g. ``braced   t 1.23 s   E_sum 45.6 J   f_n 30.0 N``."""
    kind = "braced" if state.braced else "free"
    return f"{kind}   t {state.t_s:5.2f} s   E_sum {state.energy_J:7.1f} J   f_n {state.normal_force_N:5.1f} N"


def _next_geom(scene: mujoco.MjvScene) -> mujoco.MjvGeom | None:
    if scene.ngeom >= scene.maxgeom:
        return None
    geom = scene.geoms[scene.ngeom]
    scene.ngeom += 1
    return geom


def _polyline(scene: mujoco.MjvScene, points_m, *, width_px: float, rgba: np.ndarray) -> None:
    """Line segments between successive (y, z) points [m] in the plane x = 0."""
    a, b = np.zeros(3), np.zeros(3)
    line = mujoco.mjtGeom.mjGEOM_LINE
    for (y0, z0), (y1, z1) in itertools.pairwise(points_m):
        geom = _next_geom(scene)
        if geom is None:
            return
        a[1], a[2], b[1], b[2] = y0, z0, y1, z1
        mujoco.mjv_initGeom(geom, line, _ZERO3, _ZERO3, _EYE, rgba)
        mujoco.mjv_connector(geom, line, width_px, a, b)


def add_overlays(scene: mujoco.MjvScene, *, circle_m: list[tuple[float, float]], trail: Trail,
                 state: OverlayState) -> None:
    """Append the circle, target dot, trail and force arrow to ``scene`` (after ``mjv_updateScene``).

    Args:
        scene: The scene to draw into; geoms beyond its ``maxgeom`` are dropped.
        circle_m: The closed target polyline from :func:`circle_points` [m].
        trail: The hand's trail.
        state: The instant to show.
    """
    _polyline(scene, circle_m, width_px=CIRCLE_WIDTH_PX, rgba=CIRCLE_RGBA)
    _polyline(scene, trail.points_m, width_px=TRAIL_WIDTH_PX, rgba=TRAIL_RGBA)
    dot = _next_geom(scene)
    if dot is not None:
        mujoco.mjv_initGeom(dot, mujoco.mjtGeom.mjGEOM_SPHERE, np.full(3, TARGET_DOT_RADIUS_M),
                            np.array([0.0, *state.target_m]), _EYE, CIRCLE_RGBA)
    if state.normal_force_N > 0.0:
        arrow = _next_geom(scene)
        if arrow is not None:
            y, z = state.elbow_m
            tip = z + FORCE_ARROW_M_PER_N * state.normal_force_N
            mujoco.mjv_initGeom(arrow, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3), _EYE, ARROW_RGBA)
            mjcompat.arrow_connector(arrow, radius_m=FORCE_ARROW_RADIUS_M, start=np.array([0.0, y, z]),
                                     end=np.array([0.0, y, tip]))


def add_text_label(scene: mujoco.MjvScene, *, text: str, camera_pos: np.ndarray, camera_mat: np.ndarray,
                   fovy_deg: float, aspect: float) -> None:
    """Place ``text`` near the top-left corner of a fixed camera's picture.

    MuJoCo draws a geom's label where the geom projects, so an invisible point geom half a
    metre in front of the camera, towards the picture's top-left corner, carries the text.

    Args:
        scene: The scene to draw into.
        text: The text (at most 99 characters: mjvGeom.label's size).
        camera_pos: Camera position [m] (``data.cam_xpos[i]``).
        camera_mat: Camera orientation, 3x3 row-major (``data.cam_xmat[i]``); columns are the
            camera's x (right), y (up) and z (backwards) axes.
        fovy_deg: Vertical field of view [deg].
        aspect: Picture width / height.
    """
    geom = _next_geom(scene)
    if geom is None:
        return
    rot = np.asarray(camera_mat).reshape(3, 3)
    right, up, back = rot[:, 0], rot[:, 1], rot[:, 2]
    dist = 0.5
    half_h = dist * math.tan(math.radians(fovy_deg) / 2.0)
    pos = np.asarray(camera_pos) - dist * back + 0.88 * half_h * up - 0.96 * half_h * aspect * right
    mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_SPHERE, np.full(3, 1e-4), pos, _EYE,
                        np.zeros(4, np.float32))
    geom.label = text
