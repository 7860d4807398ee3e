"""The live viewer: its stepping (energy, reset, bracing toggle), the no-display error, an
Xvfb smoke test."""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bracemj.scenario import Scenario
from bracemj.simulate import simulate
from bracemj.viewer import LiveRun

STEPS = 300


def test_live_energy_equals_the_recorded_run():
    sc = Scenario(duration_s=STEPS * 0.001)
    run = LiveRun(sc)
    for _ in range(STEPS):
        run.step()
    recorded = simulate(sc)
    # Same steps, same per-step energy formula; only the summation order differs
    # (running sum vs cumsum over 300 terms): agreement to ~1e-13 relative.
    assert run.energy_J == pytest.approx(recorded.summary["energy_J"], rel=1e-9)
    state = run.state()
    assert state.normal_force_N == pytest.approx(recorded.series["normal_force_N"][-1], rel=1e-12)


def test_reset_and_toggle_bracing():
    run = LiveRun(Scenario())
    table = run.loop.arm.table_geom
    for _ in range(50):
        run.step()
    assert run.state().normal_force_N > 0.0
    run.toggle_bracing()
    assert not run.braced and not run.loop.params.braced
    assert run.loop.arm.model.geom_conaffinity[table] == 0
    for _ in range(50):
        run.step()
    assert run.state().normal_force_N == 0.0  # the table no longer collides
    run.reset()
    assert run.data.time == 0.0 and run.energy_J == 0.0 and run.trail.points_m == []
    np.testing.assert_allclose(run.data.qpos, Scenario().initial_q())
    run.toggle_bracing()
    assert run.braced and run.loop.arm.model.geom_conaffinity[table] == 1


def test_free_scenario_starts_free_with_the_table_present():
    run = LiveRun(Scenario(braced=False))
    assert run.loop.arm.table_geom >= 0 and not run.braced
    assert run.loop.arm.model.geom_conaffinity[run.loop.arm.table_geom] == 0


def _view(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bracemj", "view", *args], capture_output=True, text=True,
                          env=env, timeout=120, check=False)


def test_no_display_is_one_line_and_exit_2():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    done = _view([], env)
    assert done.returncode == 2
    assert done.stderr.startswith("bracemj: error: no display")
    assert done.stderr.count("\n") == 1 and "Traceback" not in done.stderr


@contextlib.contextmanager
def _xvfb():
    exe = shutil.which("Xvfb")
    if exe is None:
        pytest.skip("Xvfb is not installed (apt-get install xvfb); CI installs it")
    n = next(i for i in range(90, 200) if not Path(f"/tmp/.X{i}-lock").exists()
             and not Path(f"/tmp/.X11-unix/X{i}").exists())
    proc = subprocess.Popen([exe, f":{n}", "-screen", "0", "1024x768x24", "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 20.0
        while not Path(f"/tmp/.X11-unix/X{n}").exists():
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.skip(f"Xvfb did not start on :{n}")
            time.sleep(0.05)
        yield f":{n}"
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_viewer_opens_steps_in_real_time_and_closes_under_xvfb():
    with _xvfb() as display:
        env = {**os.environ, "DISPLAY": display}
        env.pop("MUJOCO_GL", None)
        done = _view(["--wall-time", "1"], env)
    assert done.returncode == 0, done.stderr
    m = re.search(r"viewer closed at t = ([\d.]+) s simulated after ([\d.]+) s wall time \((\d+) steps\)",
                  done.stdout)
    assert m, done.stdout
    sim_s, wall_s, steps = float(m[1]), float(m[2]), int(m[3])
    assert wall_s >= 1.0
    # Paced by the wall clock: never ahead of it (one 1 ms step of slack); behind it only by
    # the window's start-up and the frames where the loop was re-anchored.
    assert sim_s <= wall_s + 0.001
    assert sim_s >= 0.5
    assert steps == round(sim_s / 0.001)


def test_viewer_holds_after_the_scenario_duration():
    with _xvfb() as display:
        env = {**os.environ, "DISPLAY": display}
        env.pop("MUJOCO_GL", None)
        done = _view(["--duration", "0.3", "--wall-time", "1"], env)
    assert done.returncode == 0, done.stderr
    assert "viewer closed at t = 0.300 s simulated" in done.stdout and "(300 steps)" in done.stdout
