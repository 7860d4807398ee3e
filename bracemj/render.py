"""Offscreen video of a run: MuJoCo's ``Renderer`` draws, mediapy encodes H.264 with the
ffmpeg that imageio-ffmpeg ships (so ``pip install`` alone suffices).

How frames are made: simulate first, then replay. :func:`bracemj.simulate.simulate` runs the
closed loop at its own step h and records every step; frame j shows the recorded state at
t_j = j / fps (step k = round(t_j / h)): q goes into an MjData, ``mj_forward`` places the
bodies, the Renderer draws and the overlays (:mod:`bracemj.overlay`) are added. So the video
shows exactly the run whose figures ``bracemj simulate`` reports (E_sum and f_n are the
recorded values, not recomputed), physics and frame rate are independent, ``--compare`` has
one time base for both runs, and this module holds no physics.

Every panel is drawn with the braced case's model (a free run has the same joints; only
surfaces, pads and sensors differ, and nothing is simulated while drawing), so a free panel
shows the braced case's surfaces as translucent ghosts for reference. The camera is the
MJCF's ``side`` camera if it has one, else (or with ``camera="auto"``) a free camera framing
the arm's sites and bodies over the whole run and the target circle
(:func:`bracemj.overlay.frame_points`).

OpenGL: on a headless Linux box MuJoCo needs ``MUJOCO_GL=egl`` or ``osmesa``.
:func:`gl_backend` tries the candidates (the user's ``MUJOCO_GL`` alone if set; else EGL
then OSMesa on headless Linux) each in a fresh Python process, so a broken driver cannot
take this process down, and uses the first that opens a context.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numpy as np

from bracemj import mjcompat
from bracemj.atomic import atomic_path
from bracemj.case import Case, paper_case
from bracemj.errors import BracemjError
from bracemj.model import Arm, build_model
from bracemj.overlay import (
    TRAIL_SPACING_S,
    Framing,
    OverlayState,
    Trail,
    add_overlays,
    add_text_label,
    circle_points,
    frame_arm,
    surface_normals,
    text_line,
)
from bracemj.simulate import Result, simulate

#: Substrings of ``GL_RENDERER`` (lower case) that mark a CPU rasterizer.
SOFTWARE_RENDERERS = ("llvmpipe", "softpipe", "swrast", "software")
#: What to install when no backend works (Debian/Ubuntu package names).
INSTALL_HINT = ("install Mesa's EGL ('sudo apt-get install libegl1 libgl1-mesa-dri' on Debian/Ubuntu) "
                "or OSMesa ('sudo apt-get install libosmesa6')")
#: Largest frame side accepted [px].
MAX_SIDE_PX = 4096
#: Font of the text overlay: MuJoCo's 150 % font costs about 7 ms a frame on llvmpipe, 100 % about 1 ms.
TEXT_FONT = mujoco.mjtFontScale.mjFONTSCALE_100
#: H.264 quantizer (mediapy's default for <= 640x480; lower is better and larger).
VIDEO_QP = 20
#: Extra ffmpeg output options: the container is named (the temporary file's suffix is not
#: .mp4), and x264's "veryfast" preset (measured on 300 frames of 640x480: 1.0 s of encoder
#: CPU against 1.3-1.8 s for the default "medium", 15 % more bytes) leaves more of the CPU
#: to a software rasterizer.
FFMPEG_ARGS = ("-f", "mp4", "-preset", "veryfast")
#: Seconds a backend probe may take before it counts as failed.
PROBE_TIMEOUT_S = 60.0
#: The camera used when the MJCF has one of this name.
DEFAULT_CAMERA = "side"
#: The ``camera`` value that asks for automatic framing.
AUTO_CAMERA = "auto"
#: Opacity of the braced case's surfaces drawn in a free run's panel [-].
GHOST_ALPHA = 0.3


class RenderError(BracemjError):
    """Rendering cannot start: bad option, unknown camera, or no working OpenGL."""


@dataclasses.dataclass(frozen=True)
class Quality:
    """Rendering quality preset.

    Attributes:
        name: Preset name.
        shadows: MuJoCo's shadow mapping.
        samples: Multisampling (MSAA) samples of the offscreen buffer (0 = none).
        reflection: The table's reflection (a second pass over the scene).
        skybox: The gradient skybox (else a black background).
    """

    name: str
    shadows: bool
    samples: int
    reflection: bool
    skybox: bool


#: The presets. ``high`` is MuJoCo's default look; on a CPU rasterizer (Mesa llvmpipe) it
#: costs about eight times ``low`` per frame (README, "Quality and cost").
QUALITIES: dict[str, Quality] = {
    "high": Quality("high", shadows=True, samples=4, reflection=True, skybox=True),
    "medium": Quality("medium", shadows=False, samples=4, reflection=False, skybox=True),
    "low": Quality("low", shadows=False, samples=0, reflection=False, skybox=False),
}
#: What ``--quality`` accepts; ``auto`` is ``low`` on a software renderer, else ``high``.
QUALITY_CHOICES = ("auto", *QUALITIES)


@dataclasses.dataclass(frozen=True)
class GLBackend:
    """The OpenGL backend in use.

    Attributes:
        name: The ``MUJOCO_GL`` value (``egl``, ``osmesa``, ``glfw``, ``cgl``).
        renderer: The driver's ``GL_RENDERER`` string.
    """

    name: str
    renderer: str

    @property
    def software(self) -> bool:
        """Whether the renderer rasterizes on the CPU (Mesa llvmpipe and kin)."""
        return any(s in self.renderer.lower() for s in SOFTWARE_RENDERERS)


_PROBE = "from bracemj import mjcompat; print(mjcompat.gl_renderer_name())"


def _candidates() -> tuple[str, ...]:
    requested = os.environ.get("MUJOCO_GL", "").strip().lower()
    if requested:
        return (requested,)
    if sys.platform.startswith("linux"):
        has_display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
        return ("egl", "glfw", "osmesa") if has_display else ("egl", "osmesa")
    if sys.platform == "darwin":
        return ("cgl", "glfw")
    return ("glfw",)


def _probe(name: str) -> str:
    """GL_RENDERER from a fresh Python process with ``MUJOCO_GL=name``; raises RuntimeError."""
    env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}  # the backend sets its own
    env["MUJOCO_GL"] = name
    try:
        done = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True,
                              timeout=PROBE_TIMEOUT_S, check=False)
    except subprocess.TimeoutExpired:
        raise RuntimeError(f"no context within {PROBE_TIMEOUT_S:g} s") from None
    if done.returncode != 0:
        lines = [ln for ln in done.stderr.strip().splitlines() if ln.strip()]
        raise RuntimeError(lines[-1] if lines else f"exit code {done.returncode}")
    return done.stdout.strip().splitlines()[-1]


@functools.cache
def gl_backend() -> GLBackend:
    """Find a working OpenGL backend (once per process) and make the Renderer use it.

    Also sets ``MUJOCO_GL`` in this process's environment, so child processes agree.

    Raises:
        RenderError: No candidate works; the message names each failure and the system
            package that provides the backend.
    """
    failures = []
    for name in _candidates():
        try:
            renderer = _probe(name)
            mjcompat.use_gl_backend(name)
        except (RuntimeError, ImportError) as exc:
            failures.append(f"MUJOCO_GL={name}: {exc}")
            continue
        os.environ["MUJOCO_GL"] = name
        return GLBackend(name, renderer)
    unset = ", or unset MUJOCO_GL to let bracemj try EGL, then OSMesa" if "MUJOCO_GL" in os.environ else ""
    raise RenderError(f"no OpenGL for offscreen rendering ({'; '.join(failures)}); {INSTALL_HINT}{unset}")


def resolve_quality(name: str, backend: GLBackend) -> Quality:
    """The preset for ``name`` (``auto``: ``low`` on a software renderer, else ``high``).

    Raises:
        RenderError: Unknown name.
    """
    if name == "auto":
        return QUALITIES["low" if backend.software else "high"]
    if name not in QUALITIES:
        raise RenderError(f"unknown quality {name!r}; valid: {', '.join(QUALITY_CHOICES)}")
    return QUALITIES[name]


def configure_ffmpeg() -> str:
    """Point mediapy at imageio-ffmpeg's ffmpeg and return its path."""
    import imageio_ffmpeg
    import mediapy

    exe = imageio_ffmpeg.get_ffmpeg_exe()
    mediapy.set_ffmpeg(exe)
    return exe


def frame_count(duration_s: float, fps: float) -> int:
    """Number of frames of a clip: duration x fps, rounded down (frames at t = j / fps < T)."""
    x = duration_s * fps
    n = round(x) if math.isclose(x, round(x), rel_tol=1e-9, abs_tol=0.0) else math.floor(x)
    return max(1, n)


def camera_names(arm: Arm) -> list[str]:
    """Names of the model's cameras."""
    m = arm.model
    return [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(m.ncam)]


def resolve_camera(arm: Arm, name: str | None) -> int | None:
    """Id of the camera ``name``, or None for automatic framing.

    Args:
        arm: The model drawn.
        name: A camera of the MJCF, :data:`AUTO_CAMERA`, or None (:data:`DEFAULT_CAMERA` if the
            MJCF has it, else automatic).

    Raises:
        RenderError: No such camera; the message lists the valid names.
    """
    if name == AUTO_CAMERA:
        return None
    i = mujoco.mj_name2id(arm.model, mujoco.mjtObj.mjOBJ_CAMERA, DEFAULT_CAMERA if name is None else name)
    if i >= 0 or name is None:
        return i if i >= 0 else None
    valid = ", ".join([*camera_names(arm), AUTO_CAMERA])
    raise RenderError(f"no camera named {name!r} in the MJCF; valid cameras: {valid}")


def _framing(arm: Arm, case: Case, results: list[Result], steps: np.ndarray, *, aspect: float) -> Framing:
    """The free camera that shows every site and body of every run at every frame, and the circle."""
    m = arm.model
    d = mujoco.MjData(m)
    points = [circle_points(case.trajectory)]
    for res in results:
        for q in res.series["q_rad"][steps]:
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            points += [d.site_xpos.copy(), d.xpos[1:].copy()]
    d.qpos[:] = results[0].series["q_rad"][0]
    mujoco.mj_kinematics(m, d)
    return frame_arm(m, d, first_joint=case.joints[0], hand_site=arm.hand_site, points_m=np.concatenate(points),
                     aspect=aspect)


class _Replay:
    """One recorded run drawn frame by frame into its own Renderer.

    Args:
        arm: The model drawn (the braced case's; see the module docstring).
        result: The run.
        renderer: Its Renderer.
        camera: A camera id of ``arm``'s model, or the free camera.
        quality: The preset.
    """

    def __init__(self, arm: Arm, result: Result, renderer: mujoco.Renderer, *, camera: int | Framing,
                 quality: Quality) -> None:
        self.arm, self.result, self.renderer = arm, result, renderer
        self.camera = camera if isinstance(camera, int) else camera.apply(mujoco.MjvCamera())
        self.data = mujoco.MjData(arm.model)
        case = result.case
        self.circle_m = circle_points(case.trajectory)
        self.trail = Trail(window_s=case.trajectory.period_s, spacing_s=TRAIL_SPACING_S)
        self._trail_k = 0  # next recorded step offered to the trail
        self._braces = case.active_braces
        # The braced case's surfaces are ghosts in a free run's panel.
        self._ghosts = set() if case.braced else {b.surface_geom for b in arm.braces}
        s = result.series
        self._q, self._hand, self._brace = s["q_rad"], s["hand_m"], s["brace_m"]
        self._target, self._force = s["target_m"], s["normal_force_N"]
        # Energy up to the start of step k (the series holds it at each step's end).
        total = s["energy_J"].sum(axis=1)
        self._energy = np.concatenate([[0.0], total[:-1]])
        self._h = case.timestep_s
        self._trail_every = max(1, round(TRAIL_SPACING_S / self._h))
        flags = renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = quality.shadows
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = quality.reflection
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = quality.skybox
        self._aspect = renderer.width / renderer.height

    def state(self, k: int) -> OverlayState:
        """What the overlays show at recorded step ``k``."""
        brace = self._brace[k]
        return OverlayState(
            t_s=k * self._h, braced=self.result.case.braced, target_m=self._target[k], brace_m=brace,
            brace_normal=surface_normals(self._braces, brace), normal_force_N=self._force[k],
            energy_J=float(self._energy[k]),
        )

    def _ghost(self, scene: mujoco.MjvScene) -> None:
        geom_type = int(mujoco.mjtObj.mjOBJ_GEOM)
        for i in range(scene.ngeom):
            g = scene.geoms[i]
            if g.objtype == geom_type and g.objid in self._ghosts:
                g.rgba[3] = GHOST_ALPHA

    def draw(self, k: int, out: np.ndarray) -> OverlayState:
        """Render recorded step ``k`` into ``out`` (height, width, 3) uint8."""
        st = self.state(k)
        m, d = self.arm.model, self.data
        d.qpos[:] = self._q[k]
        mujoco.mj_forward(m, d)
        # The trail takes the recorded hand every TRAIL_SPACING_S up to this frame, whatever the frame rate.
        i = self._trail_k
        while i <= k:
            self.trail.add(i * self._h, self._hand[i])
            i += self._trail_every
        self._trail_k = i
        r = self.renderer
        r.update_scene(d, camera=self.camera)
        if self._ghosts:
            self._ghost(r.scene)
        add_overlays(r.scene, circle_m=self.circle_m, trail=self.trail, state=st)
        add_text_label(r.scene, text=text_line(st), aspect=self._aspect)
        r.render(out=out)
        return st


@dataclasses.dataclass(frozen=True)
class RenderReport:
    """What :func:`render` produced.

    Attributes:
        path: The MP4 written.
        frames: Number of frames.
        width: Video width [px] (twice the panel width with ``compare``).
        height: Video height [px].
        fps: Frame rate [1/s].
        backend: The OpenGL backend used.
        quality: The quality preset used.
        camera: The MJCF camera's name, or :data:`AUTO_CAMERA`.
        framing: The free camera when ``camera`` is automatic, else None.
        results: The simulated runs, one per panel (braced first with ``compare``).
        frame_times_s: (frames,) time shown by each frame [s].
        normal_force_N: Per panel, (frames, p) normal force drawn by each frame's arrows [N]
            (p = 0 for a free run).
        simulate_s: Wall time of the simulations [s].
        render_s: Wall time of drawing and encoding the frames [s].
    """

    path: Path
    frames: int
    width: int
    height: int
    fps: float
    backend: GLBackend
    quality: Quality
    camera: str
    framing: Framing | None
    results: tuple[Result, ...]
    frame_times_s: np.ndarray
    normal_force_N: tuple[np.ndarray, ...]
    simulate_s: float
    render_s: float


def _check_size(name: str, value: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 2 <= value <= MAX_SIDE_PX or value % 2:
        raise RenderError(f"{name} must be an even number of pixels in [2, {MAX_SIDE_PX}] (H.264 needs even "
                          f"sizes), got {value!r}")
    return value


def _check_options(*, out: Path, fps: float, width: int, height: int, quality: str) -> None:
    if out.suffix.lower() != ".mp4":
        raise RenderError(f"the video is H.264 MP4: give --out a .mp4 name, got {str(out)!r}")
    if not (isinstance(fps, int | float) and math.isfinite(fps) and fps > 0):
        raise RenderError(f"fps must be a positive number, got {fps!r}")
    _check_size("width", width)
    _check_size("height", height)
    if quality not in QUALITY_CHOICES:
        raise RenderError(f"unknown quality {quality!r}; valid: {', '.join(QUALITY_CHOICES)}")


def _write_png(path: Path, image: np.ndarray) -> None:
    import mediapy

    with atomic_path(path) as tmp:
        mediapy.write_image(tmp, image, fmt="png")


def render(
    case: Case | None = None,
    *,
    out: str | os.PathLike[str],
    fps: float = 30.0,
    width: int = 640,
    height: int = 480,
    camera: str | None = None,
    compare: bool = False,
    frames_dir: str | os.PathLike[str] | None = None,
    quality: str = "auto",
) -> RenderReport:
    """Simulate ``case`` and write its video.

    Args:
        case: What to run (default: the paper's braced case); its duration is the clip's.
        out: The ``.mp4`` to write (atomically: a reader never sees a partial file).
        fps: Frame rate [1/s]; frames show t = j / fps, j = 0 .. frame_count - 1.
        width: Width of one panel [px], even.
        height: Height [px], even.
        camera: A camera of the case's MJCF, :data:`AUTO_CAMERA` (frame the arm and the circle),
            or None: :data:`DEFAULT_CAMERA` if the MJCF has it, else automatic.
        compare: Two panels side by side, the case braced (left) and free (right), on one time
            base; the video is then ``2 * width`` wide.
        frames_dir: Also write every frame as ``frame_00000.png``, ... into this folder.
        quality: A key of :data:`QUALITIES` or ``auto``.

    Returns:
        The :class:`RenderReport`.

    Raises:
        RenderError: Bad option, unknown camera, ``compare`` for a case without braces
            (nothing is simulated or written), or no working OpenGL.
        CaseError, ModelError: The case's model cannot be built.
        SimulationDiverged: A run diverged.
    """
    import mediapy

    case = paper_case() if case is None else case
    out = Path(out)
    _check_options(out=out, fps=fps, width=width, height=height, quality=quality)
    if compare and not case.braces:
        raise RenderError(f"--compare shows the case braced and free, but case {case.name!r} has no braces")
    cases = [case.replace(braced=True), case.replace(braced=False)] if compare else [case]
    arms = [build_model(c) for c in cases]
    drawn = arms[0] if cases[0].braced or not case.braces else build_model(case.replace(braced=True))
    cam = resolve_camera(drawn, camera)
    folders = [out.parent] + ([] if frames_dir is None else [Path(frames_dir)])
    for folder in folders:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RenderError(f"cannot create the folder {str(folder)!r}: {exc.strerror}; choose another") from None
    backend = gl_backend()
    preset = resolve_quality(quality, backend)
    configure_ffmpeg()

    t0 = time.perf_counter()
    results = [simulate(c, arm=arm) for c, arm in zip(cases, arms, strict=True)]
    t1 = time.perf_counter()

    n = frame_count(case.duration_s, fps)
    times = np.arange(n) / fps
    # Frame j shows recorded step round(t_j / h) (the last step at most).
    steps = np.minimum(np.round(times / case.timestep_s).astype(int), case.steps - 1)
    framing = None if cam is not None else _framing(drawn, case, results, steps, aspect=width / height)
    forces = [np.zeros((n, res.series["normal_force_N"].shape[1])) for res in results]
    frame = np.empty((height, width * len(results), 3), np.uint8)
    panels = [np.empty((height, width, 3), np.uint8) for _ in results]
    mjcompat.prepare_offscreen(drawn.model, width=width, height=height, samples=preset.samples)
    with contextlib.ExitStack() as stack:
        replays = [
            _Replay(drawn, res, stack.enter_context(mujoco.Renderer(drawn.model, height, width, font_scale=TEXT_FONT)),
                    camera=framing if cam is None else cam, quality=preset)
            for res in results
        ]
        tmp = stack.enter_context(atomic_path(out))
        writer = stack.enter_context(mediapy.VideoWriter(tmp, shape=(height, width * len(results)), fps=fps,
                                                         codec="h264", qp=VIDEO_QP, ffmpeg_args=FFMPEG_ARGS))
        for j, k in enumerate(steps):
            for i, (rep, panel) in enumerate(zip(replays, panels, strict=True)):
                forces[i][j] = rep.draw(int(k), panel).normal_force_N
                frame[:, i * width:(i + 1) * width] = panel
            writer.add_image(frame)
            if frames_dir is not None:
                _write_png(folders[1] / f"frame_{j:05d}.png", frame)
    t2 = time.perf_counter()
    return RenderReport(
        path=out, frames=n, width=width * len(results), height=height, fps=fps, backend=backend, quality=preset,
        camera=AUTO_CAMERA if cam is None else camera_names(drawn)[cam], framing=framing, results=tuple(results),
        frame_times_s=times, normal_force_N=tuple(forces), simulate_s=t1 - t0, render_s=t2 - t1,
    )
