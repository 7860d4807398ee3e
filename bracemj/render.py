"""Offscreen video of a run: MuJoCo's ``Renderer`` draws, mediapy encodes H.264 with the
ffmpeg that imageio-ffmpeg ships (so ``pip install`` alone suffices).

How frames are made: simulate first (or load a saved run, :func:`load_run`), then replay.
:func:`bracemj.simulate.simulate` runs the closed loop at its own step h and records every step
(a saved run every k-th, ``--record-every``); frame j shows the recorded sample whose time
``t_s`` is nearest to t_j = j / fps: q goes into an MjData, ``mj_forward`` places the bodies,
the Renderer draws and the overlays (:mod:`bracemj.overlay`) are added from the recorded series
(brace arrows at the recorded ``brace_m`` with the recorded ``normal_force_N``, so a run whose
brace targets move, ``--brace-optimizer``, shows the move). So the video shows exactly the run
whose figures ``bracemj simulate`` reports (E_sum and f_n are the recorded values, not
recomputed), physics and frame rate are independent, ``--compare`` has one time base for both
runs, and this module holds no physics. Clips of :data:`MIN_PARALLEL_FRAMES` frames or more are
drawn by one process per CPU (:func:`draw_workers`), each with its own OpenGL context, into a
ring of frames in shared memory while this process encodes; they are the same pictures.

Every panel is drawn with the braced case's model (a free run has the same joints; only
surfaces, pads and sensors differ, and nothing is simulated while drawing), so a free panel
shows the braced case's surfaces as translucent ghosts for reference. The camera is by default
a free camera framing the arm's sites and bodies over the whole run (every panel) and the
target circle (:func:`bracemj.overlay.frame_points`), so both panels of ``--compare`` are framed
the same; ``camera=NAME`` picks one of the MJCF's cameras.

OpenGL: on a headless Linux box MuJoCo needs ``MUJOCO_GL=egl`` or ``osmesa``.
:func:`gl_backend` tries the candidates (the user's ``MUJOCO_GL`` alone if set; else EGL
then OSMesa on headless Linux) each in a fresh Python process, so a broken driver cannot
take this process down, and uses the first that opens a context.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import functools
import json
import math
import os
import pickle
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from bracemj import mjcompat
from bracemj.atomic import atomic_path
from bracemj.case import Case, paper_case
from bracemj.errors import BracemjError
from bracemj.model import Arm, build_model
from bracemj.overlay import (
    GHOST_ALPHA,
    TRAIL_SPACING_S,
    Framing,
    OverlayState,
    Trail,
    add_backdrop,
    add_joints,
    add_overlays,
    add_text_label,
    circle_points,
    frame_arm,
    surface_normals,
    text_line,
)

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
#: The ``camera`` value that asks for automatic framing (the default).
AUTO_CAMERA = "auto"
#: The files of a saved run (``bracemj simulate --out DIR``) that ``--from DIR`` reads.
SERIES_FILE, SUMMARY_FILE = "timeseries.npz", "summary.json"
#: Clips with fewer frames are drawn in this process (see :func:`draw_workers`).
MIN_PARALLEL_FRAMES = 90
#: Frames in flight per drawing worker: the slots of the shared frame ring (see :func:`_draw_frames`).
RING_FRAMES_PER_WORKER = 4
#: Where the frame ring's file lives when the folder exists (Linux's shared memory, a tmpfs; else
#: the temporary folder).
SHARED_MEMORY_DIR = "/dev/shm"
#: The series a saved run must hold to be drawn.
DRAWN_SERIES = ("t_s", "q_rad", "hand_m", "target_m", "brace_m", "normal_force_N", "energy_J")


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
        skybox: The gradient skybox (else a flat light backdrop, a fifth of its cost on llvmpipe).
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
        name: A camera of the MJCF, or :data:`AUTO_CAMERA` or None (automatic framing).

    Raises:
        RenderError: No such camera; the message lists the valid names.
    """
    if name is None or name == AUTO_CAMERA:
        return None
    i = mujoco.mj_name2id(arm.model, mujoco.mjtObj.mjOBJ_CAMERA, name)
    if i >= 0:
        return i
    valid = ", ".join([*camera_names(arm), AUTO_CAMERA])
    raise RenderError(f"no camera named {name!r} in the MJCF; valid cameras: {valid}")


@dataclasses.dataclass(frozen=True)
class Recording:
    """A recorded run: what a panel draws (a :class:`bracemj.simulate.Result` has the same two fields).

    Attributes:
        case: The run's inputs.
        series: The recorded series (see :class:`bracemj.simulate.Result`); at least :data:`DRAWN_SERIES`.
    """

    case: Case
    series: dict[str, np.ndarray]


def load_run(folder: str | os.PathLike[str]) -> Recording:
    """The run saved in ``folder`` by ``bracemj simulate --out`` (also an online run's folder).

    The case is ``summary.json``'s ``scenario``; the series are ``timeseries.npz``'s, recorded
    every step or every k-th (``--record-every``): ``t_s`` must increase in whole steps of the
    case's time step h, and every drawn series must have one sample per ``t_s``.

    Raises:
        RenderError: A file is missing or unreadable, or the series do not fit the case.
        CaseError: The saved case is not valid.
    """
    folder = Path(folder)
    where = f"--from {str(folder)!r}"
    for name in (SUMMARY_FILE, SERIES_FILE):
        if not (folder / name).is_file():
            raise RenderError(f"{where}: no {name} (a folder written by 'bracemj simulate --out DIR')")
    try:
        summary = json.loads((folder / SUMMARY_FILE).read_text())
        scenario = summary["scenario"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise RenderError(f"{where}: {SUMMARY_FILE} has no readable 'scenario' ({type(exc).__name__}: {exc})") from None
    case = Case.from_dict(scenario)
    try:
        with np.load(folder / SERIES_FILE) as npz:
            series = {name: npz[name] for name in npz.files}
    except (OSError, ValueError) as exc:
        raise RenderError(f"{where}: cannot read {SERIES_FILE} ({exc})") from None
    missing = [name for name in DRAWN_SERIES if name not in series]
    if missing:
        raise RenderError(f"{where}: {SERIES_FILE} lacks the series {', '.join(missing)}")
    t = series["t_s"]
    bad = [name for name in DRAWN_SERIES if len(series[name]) != len(t)]
    if bad or not len(t):
        raise RenderError(f"{where}: {', '.join(bad) or 't_s'} must have one sample per t_s ({len(t)} samples)")
    steps = t / case.timestep_s
    if not (np.all(np.diff(t) > 0) and np.allclose(steps, np.round(steps), rtol=0.0, atol=1e-6)):
        raise RenderError(f"{where}: t_s must increase in whole steps of the case's time step "
                          f"{case.timestep_s:g} s (every step or every k-th)")
    return Recording(case, series)


def frame_samples(t_s: np.ndarray, frame_times_s: np.ndarray) -> np.ndarray:
    """For each frame time, the index of the recorded sample nearest to it (the earlier one on a tie).

    Args:
        t_s: Recorded sample times, increasing [s].
        frame_times_s: Frame times [s].
    """
    right = np.clip(np.searchsorted(t_s, frame_times_s), 1, len(t_s) - 1) if len(t_s) > 1 else np.zeros(
        len(frame_times_s), int)
    left = np.maximum(right - 1, 0)
    later = np.abs(t_s[right] - frame_times_s) < np.abs(frame_times_s - t_s[left])
    return np.where(later, right, left)


def _framing(arm: Arm, case: Case, runs: list[Recording], samples: list[np.ndarray], *, aspect: float) -> Framing:
    """The free camera that shows every site and body of every run at every frame, and the circle."""
    m = arm.model
    d = mujoco.MjData(m)
    points = [circle_points(case.trajectory)]
    for run, k in zip(runs, samples, strict=True):
        for q in run.series["q_rad"][k]:
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            points += [d.site_xpos.copy(), d.xpos[1:].copy()]
    d.qpos[:] = runs[0].series["q_rad"][0]
    mujoco.mj_kinematics(m, d)
    return frame_arm(m, d, first_joint=case.joints[0], hand_site=arm.hand_site, points_m=np.concatenate(points),
                     aspect=aspect)


class _Replay:
    """One recorded run drawn frame by frame into its own Renderer.

    Args:
        arm: The model drawn (the braced case's; see the module docstring).
        run: The recorded run.
        renderer: Its Renderer.
        camera: A camera id of ``arm``'s model, or the free camera.
        quality: The preset.
    """

    def __init__(self, arm: Arm, run: Recording, renderer: mujoco.Renderer, *, camera: int | Framing,
                 quality: Quality) -> None:
        self.arm, self.run, self.renderer = arm, run, renderer
        self.camera = camera if isinstance(camera, int) else camera.apply(mujoco.MjvCamera())
        self.data = mujoco.MjData(arm.model)
        case = run.case
        self.circle_m = circle_points(case.trajectory)
        self.trail = Trail(window_s=case.trajectory.period_s, spacing_s=TRAIL_SPACING_S)
        self._trail_k = 0  # next recorded sample offered to the trail
        self._braces = case.active_braces
        # The braced case's surfaces are ghosts in a free run's panel.
        self._ghosts = set() if case.braced else {b.surface_geom for b in arm.braces}
        m = arm.model
        self._joints = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in case.joints]
        s = run.series
        self._t, self._q, self._hand, self._brace = s["t_s"], s["q_rad"], s["hand_m"], s["brace_m"]
        self._target, self._force = s["target_m"], s["normal_force_N"]
        # Energy at the start of each recorded step (the series holds it at each step's end, t_s + h):
        # linear between samples, exact when every step is recorded.
        h = case.timestep_s
        self._energy = np.interp(self._t, np.concatenate([[0.0], self._t + h]),
                                 np.concatenate([[0.0], s["energy_J"].sum(axis=1)]))
        spacing = float(np.median(np.diff(self._t))) if len(self._t) > 1 else h
        self._trail_every = max(1, round(TRAIL_SPACING_S / spacing))
        self._backdrop = not quality.skybox
        self._far_m = float(m.vis.map.zfar * m.stat.extent)
        flags = renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = quality.shadows
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = quality.reflection
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = quality.skybox
        self._aspect = renderer.width / renderer.height

    def state(self, k: int) -> OverlayState:
        """What the overlays show at recorded sample ``k``."""
        brace = self._brace[k]
        return OverlayState(
            t_s=float(self._t[k]), braced=self.run.case.braced, target_m=self._target[k], brace_m=brace,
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
        """Render recorded sample ``k`` into ``out`` (height, width, 3) uint8."""
        st = self.state(k)
        m, d = self.arm.model, self.data
        d.qpos[:] = self._q[k]
        mujoco.mj_forward(m, d)
        # The trail takes the recorded hand every TRAIL_SPACING_S up to this frame, whatever the frame rate.
        i = self._trail_k
        while i <= k:
            self.trail.add(float(self._t[i]), self._hand[i])
            i += self._trail_every
        self._trail_k = i
        r = self.renderer
        r.update_scene(d, camera=self.camera)
        scene = r.scene
        if self._ghosts:
            self._ghost(scene)
        if self._backdrop:
            add_backdrop(scene, far_m=self._far_m, aspect=self._aspect)
        add_joints(scene, anchors_m=d.xanchor[self._joints], axes=d.xaxis[self._joints])
        add_overlays(scene, circle_m=self.circle_m, trail=self.trail, state=st)
        add_text_label(scene, text=text_line(st), aspect=self._aspect)
        r.render(out=out)
        return st


@dataclasses.dataclass(frozen=True)
class _Look:
    """What every frame of a render shares, known before the runs are (picklable and small).

    Attributes:
        drawn: The case whose model draws every panel (the braced one; see the module docstring).
        panels: Panels side by side (2 with ``compare``).
        quality: The preset.
        width: Panel width [px].
        height: Height [px].
    """

    drawn: Case
    panels: int
    quality: Quality
    width: int
    height: int

    @property
    def frame_shape(self) -> tuple[int, int, int]:
        """(height, panels x width, 3) of a frame [px]."""
        return self.height, self.width * self.panels, 3


@dataclasses.dataclass(frozen=True)
class _DrawSpec:
    """The rest of what any frame of a render needs, in this or another process (picklable).

    Attributes:
        runs: The recorded runs, one per panel (only :data:`DRAWN_SERIES` kept).
        camera: A camera id of the drawn model, or the free camera.
    """

    runs: tuple[Recording, ...]
    camera: int | Framing


class _Canvas:
    """The drawn model and one Renderer (an OpenGL context) per panel."""

    def __init__(self, look: _Look, stack: contextlib.ExitStack, *, arm: Arm | None = None) -> None:
        self.look = look
        self.arm = build_model(look.drawn) if arm is None else arm
        w, h = look.width, look.height
        mjcompat.prepare_offscreen(self.arm.model, width=w, height=h, samples=look.quality.samples)
        self.renderers = [stack.enter_context(mujoco.Renderer(self.arm.model, h, w, font_scale=TEXT_FONT))
                          for _ in range(look.panels)]


class _Painter:
    """Every panel of a frame side by side, one Renderer per panel (each needs frames in increasing
    order: the hand's trail is replayed up to each frame's sample)."""

    def __init__(self, canvas: _Canvas, spec: _DrawSpec) -> None:
        look = canvas.look
        self.replays = [_Replay(canvas.arm, run, r, camera=spec.camera, quality=look.quality)
                        for run, r in zip(spec.runs, canvas.renderers, strict=True)]
        self.width = look.width
        self._panel = np.empty((look.height, look.width, 3), np.uint8)

    def draw(self, ks: Sequence[int], out: np.ndarray) -> list[np.ndarray]:
        """Draw the frame showing sample ``ks[i]`` in panel i into ``out`` (height, panels x width,
        3) uint8; returns the normal forces its arrows draw, per panel (p,) [N]."""
        w = self.width
        if len(self.replays) == 1:  # straight into ``out``, no copy
            return [self.replays[0].draw(int(ks[0]), out).normal_force_N]
        forces = []
        for i, (rep, k) in enumerate(zip(self.replays, ks, strict=True)):
            forces.append(rep.draw(int(k), self._panel).normal_force_N)
            out[:, i * w:(i + 1) * w] = self._panel
        return forces


def _frame_ring(path: str, *, slots: int, shape: tuple[int, int, int], mode: str) -> np.ndarray:
    """(slots, *shape) uint8 frames in the file ``path``, mapped into memory (shared by every
    process that maps it)."""
    return np.memmap(path, dtype=np.uint8, mode=mode, shape=(slots, *shape))


#: This worker process's canvas (:func:`_worker_start`), painter and frame ring (its first job).
_WORKER: dict[str, Any] = {}


def _worker_start(channel) -> None:
    look, backend = channel.get()  # sent by _Workers.begin once the OpenGL probe has answered
    # One rasterizer thread per worker: the workers are the parallelism (Mesa llvmpipe reads this).
    os.environ["LP_NUM_THREADS"] = "1"
    mjcompat.use_gl_backend(backend)
    _WORKER["canvas"] = _Canvas(look, contextlib.ExitStack())


def _worker_draw(job: _Job) -> list[np.ndarray]:
    if "painter" not in _WORKER:
        with open(job.spec_file, "rb") as f:
            _WORKER["painter"] = _Painter(_WORKER["canvas"], pickle.load(f))
        shape = _WORKER["canvas"].look.frame_shape
        _WORKER["ring"] = _frame_ring(job.ring_file, slots=job.slots, shape=shape, mode="r+")
    return _WORKER["painter"].draw(job.ks, _WORKER["ring"][job.slot])


@dataclasses.dataclass(frozen=True)
class _Job:
    """One frame for a worker: the render's spec and frame ring (files), the ring's slot to draw
    into and the sample each panel shows."""

    spec_file: str
    ring_file: str
    slots: int
    slot: int
    ks: tuple[int, ...]


class _Workers:
    """A pool of drawing processes, started first thing, so that they import while this process
    probes OpenGL, and build the model and open their contexts (:meth:`begin`) while it loads,
    simulates and frames the run.

    Args:
        workers: How many.
        stack: Closes (terminates) the pool.
    """

    def __init__(self, workers: int, *, stack: contextlib.ExitStack) -> None:
        import multiprocessing

        context = multiprocessing.get_context("spawn")
        self.count = workers
        self._channel = context.SimpleQueue()
        # Spawned, not forked: a fresh interpreter per worker, no GL state inherited. Ctrl-C reaches
        # the whole process group; the workers start with SIGINT ignored (kept across exec, and Python
        # then installs no handler), so only this process reports it, even while a worker still
        # imports. The start-up message holds no data, the look (a case: a few kB, less than a pipe's
        # buffer) follows through the channel and the recordings through a file named in each job
        # (see _draw_frames), so this process never waits (deaf to Ctrl-C) for a worker to read.
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            self.pool = stack.enter_context(context.Pool(workers, initializer=_worker_start,
                                                         initargs=(self._channel,)))
        finally:
            signal.signal(signal.SIGINT, previous)

    def begin(self, look: _Look, *, backend: str) -> None:
        """Tell every worker what to draw with and which OpenGL backend (``MUJOCO_GL``) to use."""
        for _ in range(self.count):
            self._channel.put((look, backend))


def _draw_frames(look: _Look, spec: _DrawSpec, arm: Arm, samples: list[np.ndarray], *, pool: _Workers | None,
                 stack: contextlib.ExitStack) -> Iterator[tuple[np.ndarray, list[np.ndarray]]]:
    """Each frame in order (a buffer valid until the next one) and its arrows' normal forces, drawn
    here (``pool`` None) or by the pool's processes, each with its own OpenGL context, while this
    process encodes.

    The workers draw into a ring of :data:`RING_FRAMES_PER_WORKER` frames per worker in shared
    memory and return only the forces: frame j goes to slot j mod slots, and frame j + slots is
    handed out once frame j has been taken (the caller is done with a frame when it asks for the
    next)."""
    jobs = list(zip(*(k.tolist() for k in samples), strict=True))
    shape = look.frame_shape
    if pool is None:
        painter = _Painter(_Canvas(look, stack, arm=arm), spec)
        frame = np.empty(shape, np.uint8)
        for ks in jobs:
            yield frame, painter.draw(ks, frame)
        return
    folder = SHARED_MEMORY_DIR if os.path.isdir(SHARED_MEMORY_DIR) else None
    spec_file = stack.enter_context(tempfile.NamedTemporaryFile(prefix="bracemj-render-", suffix=".pickle"))
    pickle.dump(spec, spec_file)
    spec_file.flush()
    slots = min(len(jobs), RING_FRAMES_PER_WORKER * pool.count)
    ring_file = stack.enter_context(tempfile.NamedTemporaryFile(prefix="bracemj-frames-", dir=folder))
    ring_file.truncate(slots * math.prod(shape))
    ring = _frame_ring(ring_file.name, slots=slots, shape=shape, mode="r+")
    pending: collections.deque = collections.deque()

    def hand_out(j: int) -> None:
        job = _Job(spec_file.name, ring_file.name, slots, j % slots, jobs[j])
        pending.append(pool.pool.apply_async(_worker_draw, (job,)))

    for j in range(slots):
        hand_out(j)
    for j in range(len(jobs)):
        forces = pending.popleft().get()
        yield ring[j % slots], forces
        if j + slots < len(jobs):
            hand_out(j + slots)


def draw_workers(frames: int) -> int:
    """Processes that draw a clip of ``frames`` frames: one per CPU for clips of at least
    :data:`MIN_PARALLEL_FRAMES` (a worker's start-up, about half a second, pays off), else 1."""
    return max(1, os.cpu_count() or 1) if frames >= MIN_PARALLEL_FRAMES else 1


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
        results: The recorded runs, one per panel (braced first with ``compare``).
        frame_times_s: (frames,) time of each frame, j / fps [s].
        samples: Per panel, (frames,) index of the recorded sample each frame shows.
        normal_force_N: Per panel, (frames, p) normal force drawn by each frame's arrows [N]
            (p = 0 for a free run).
        simulate_s: Wall time of the simulations, or of loading the saved run [s].
        render_s: Wall time of drawing and encoding the frames [s].
        first_frame_s: The part of ``render_s`` until the first frame was drawn (the framing and
            the drawing processes' start-up left after the simulation or loading) [s].
        workers: Processes that drew the frames (1: this one).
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
    results: tuple[Recording, ...]
    frame_times_s: np.ndarray
    samples: tuple[np.ndarray, ...]
    normal_force_N: tuple[np.ndarray, ...]
    simulate_s: float
    render_s: float
    first_frame_s: float
    workers: int


def _check_size(name: str, value: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 2 <= value <= MAX_SIDE_PX or value % 2:
        raise RenderError(f"{name} must be an even number of pixels in [2, {MAX_SIDE_PX}] (H.264 needs even "
                          f"sizes), got {value!r}")
    return value


def _check_options(*, out: Path, fps: float, width: int, height: int, quality: str,
                   frames_dir: Path | None) -> None:
    if out.suffix.lower() != ".mp4":
        raise RenderError(f"the video is H.264 MP4: give --out a .mp4 name, got {str(out)!r}")
    if not (isinstance(fps, int | float) and math.isfinite(fps) and fps > 0):
        raise RenderError(f"fps must be a positive number, got {fps!r}")
    _check_size("width", width)
    _check_size("height", height)
    if quality not in QUALITY_CHOICES:
        raise RenderError(f"unknown quality {quality!r}; valid: {', '.join(QUALITY_CHOICES)}")
    if frames_dir is not None and frames_dir.is_dir() and any(frames_dir.iterdir()):
        raise RenderError(f"--frames {str(frames_dir)!r} is not empty (its files would mix with this render's); "
                          "give an empty or new folder")
    if frames_dir is not None and frames_dir.exists() and not frames_dir.is_dir():
        raise RenderError(f"--frames {str(frames_dir)!r} is a file, not a folder")


@contextlib.contextmanager
def _video_writer(path: Path, *, shape: tuple[int, int], fps: float) -> Iterator:
    """mediapy's H.264 writer; when the body raises (Ctrl-C also stops the ffmpeg child in the
    terminal's process group), the writer is closed quietly and the body's exception goes on alone,
    not chained to the writer's complaint about the dead encoder."""
    import mediapy

    writer = mediapy.VideoWriter(path, shape=shape, fps=fps, codec="h264", qp=VIDEO_QP, ffmpeg_args=FFMPEG_ARGS)
    writer.__enter__()
    try:
        yield writer
    except BaseException:
        with contextlib.suppress(Exception):
            writer.close()
        raise
    writer.close()


def _write_png(path: Path, image: np.ndarray) -> None:
    import mediapy

    with atomic_path(path) as tmp:
        mediapy.write_image(tmp, image, fmt="png")


def _mkdirs(folders: list[Path]) -> None:
    for folder in folders:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RenderError(f"cannot create the folder {str(folder)!r}: {exc.strerror}; choose another") from None


def render(
    case: Case | None = None,
    *,
    out: str | os.PathLike[str],
    source: str | os.PathLike[str] | None = None,
    fps: float = 30.0,
    width: int = 640,
    height: int = 480,
    camera: str | None = None,
    compare: bool = False,
    frames_dir: str | os.PathLike[str] | None = None,
    quality: str = "auto",
    workers: int | None = None,
) -> RenderReport:
    """Simulate ``case`` (or load the run saved in ``source``) and write its video.

    Args:
        case: What to run (default: the paper's braced case); its duration is the clip's.
        out: The ``.mp4`` to write (atomically: a reader never sees a partial file).
        source: A folder written by ``bracemj simulate --out`` (:func:`load_run`): draw that run
            instead of simulating; ``case`` must then be None.
        fps: Frame rate [1/s]; frames show t = j / fps, j = 0 .. frame_count - 1.
        width: Width of one panel [px], even.
        height: Height [px], even.
        camera: A camera of the case's MJCF, or :data:`AUTO_CAMERA` or None (frame the arm over the
            whole run and the circle).
        compare: Two panels side by side, the case braced (left) and free (right), on one time
            base; the video is then ``2 * width`` wide.
        frames_dir: Also write every frame as ``frame_00000.png``, ... into this folder, which
            must be empty or new.
        quality: A key of :data:`QUALITIES` or ``auto``.
        workers: Processes drawing the frames, each with its own OpenGL context, while this one
            encodes (None: :func:`draw_workers`; 1: draw here). The pictures are the same.

    Returns:
        The :class:`RenderReport`.

    Raises:
        RenderError: Bad option, non-empty ``frames_dir``, unknown camera, ``compare`` for a case
            without braces or with ``source``, an unreadable ``source`` (nothing is simulated or
            written), or no working OpenGL.
        CaseError, ModelError: The case's model cannot be built.
        SimulationDiverged: A run diverged.
    """
    out = Path(out)
    frames_dir = None if frames_dir is None else Path(frames_dir)
    _check_options(out=out, fps=fps, width=width, height=height, quality=quality, frames_dir=frames_dir)
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise RenderError(f"workers must be a whole number >= 1, got {workers!r}")
    load_s = 0.0
    if source is not None:
        if case is not None:
            raise RenderError("give either a case or a saved run (--from), not both")
        if compare:
            raise RenderError("--compare simulates the case braced and free; --from draws one saved run")
        t0 = time.perf_counter()
        loaded = load_run(source)
        load_s = time.perf_counter() - t0
        case = loaded.case
    case = paper_case() if case is None else case
    if compare and not case.braces:
        raise RenderError(f"--compare shows the case braced and free, but case {case.name!r} has no braces")
    cases = [case.replace(braced=True), case.replace(braced=False)] if compare else [case]
    arms = [build_model(c) for c in cases]
    drawn_case = cases[0] if cases[0].braced or not case.braces else case.replace(braced=True)
    drawn = arms[0] if drawn_case is cases[0] else build_model(drawn_case)
    cam = resolve_camera(drawn, camera)
    _mkdirs([out.parent] + ([] if frames_dir is None else [frames_dir]))
    n = frame_count(case.duration_s, fps)
    times = np.arange(n) / fps
    workers = draw_workers(n) if workers is None else workers
    with contextlib.ExitStack() as stack:
        pool = None if workers == 1 else _Workers(workers, stack=stack)
        backend = gl_backend()
        preset = resolve_quality(quality, backend)
        look = _Look(drawn=drawn_case, panels=len(cases), quality=preset, width=width, height=height)
        if pool is not None:
            pool.begin(look, backend=backend.name)
        configure_ffmpeg()
        t0 = time.perf_counter()
        if source is None:
            from bracemj.simulate import simulate  # here: the drawing workers and --from do without its imports

            runs = [Recording(r.case, r.series)
                    for r in (simulate(c, arm=arm) for c, arm in zip(cases, arms, strict=True))]
        else:
            runs = [loaded]
        t1 = time.perf_counter()
        samples = [frame_samples(run.series["t_s"], times) for run in runs]
        framing = None if cam is not None else _framing(drawn, case, runs, samples, aspect=width / height)
        forces = [np.zeros((n, run.series["normal_force_N"].shape[1])) for run in runs]
        spec = _DrawSpec(runs=tuple(Recording(r.case, {k: r.series[k] for k in DRAWN_SERIES}) for r in runs),
                         camera=framing if cam is None else cam)
        tmp = stack.enter_context(atomic_path(out))
        writer = stack.enter_context(_video_writer(tmp, shape=(height, width * len(runs)), fps=fps))
        frames = _draw_frames(look, spec, drawn, samples, pool=pool, stack=stack)
        for j, (frame, drawn_forces) in enumerate(frames):
            if j == 0:
                t_first = time.perf_counter()
            for i, f in enumerate(drawn_forces):
                forces[i][j] = f
            writer.add_image(frame)
            if frames_dir is not None:
                _write_png(frames_dir / f"frame_{j:05d}.png", frame)
    t2 = time.perf_counter()
    return RenderReport(
        path=out, frames=n, width=width * len(runs), height=height, fps=fps, backend=backend, quality=preset,
        camera=AUTO_CAMERA if cam is None else camera_names(drawn)[cam], framing=framing, results=tuple(runs),
        frame_times_s=times, samples=tuple(samples), normal_force_N=tuple(forces), simulate_s=load_s + t1 - t0,
        render_s=t2 - t1, first_frame_s=t_first - t1, workers=workers,
    )
