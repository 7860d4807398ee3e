"""What the controller of a real robot sees: the ``[sensors]`` table, the chain that turns the
plant's state into measurements, and the zero-order hold with delay of the command.

- Angle: an incremental encoder on the motor shaft, before the gear, of N counts per turn; the
  joint reads the nearest count, so its resolution is

  .. math::
      \\Delta q = \\frac{2\\pi}{N\\,k}

  [rad] (k the gear ratio; [m] for a slide, whose k is in rad/m), the error uniform in
  [-Δq/2, Δq/2] (the count is referenced at q = 0).
- Velocity: the difference of successive encoder readings over the control period T, through a
  first-order low-pass of corner f discretised exactly for a signal held over each period,

  .. math::
      \\hat{\\dot q}_k = \\hat{\\dot q}_{k-1} + \\alpha\\,\\Big(\\frac{\\hat q_k - \\hat q_{k-1}}{T}
      - \\hat{\\dot q}_{k-1}\\Big),\\qquad \\alpha = 1 - e^{-2\\pi f T},

  starting at rest (the first reading gives 0). With neither an encoder nor a filter the
  velocity is the plant's own (a perfect tachometer).
- Current: the winding current plus Gaussian noise of σ [A], then quantized to the nearest
  multiple of the ADC's resolution [A].
- Timing: the controller runs every ``control_period_s`` (a whole number of physics steps); its
  command reaches the motors ``delay_periods`` periods later and is held over each period.

Ideal sensors (:attr:`Sensors.is_ideal`) are the identity, bit for bit. The arithmetic of one
period is one compiled kernel, :func:`read_sensors`, so that a compiled control step can call it
too. See ``docs/robot.md``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import numba
import numpy as np

from bracemj.core.jit import JIT_OPTIONS
from bracemj.core.tables import dataclass_from_table, number, whole
from bracemj.errors import CaseError, ModelError

#: ``control_period_s / timestep_s`` must be within this of a whole number, relative [-].
PERIOD_RTOL = 1e-9
#: Control periods of current noise drawn per call of the generator [-].
NOISE_BLOCK = 1024


@dataclasses.dataclass(frozen=True)
class Sensors:
    """The ``[sensors]`` table; every key's default is the ideal sensor.

    Attributes:
        encoder_counts_per_rev: Counts per motor turn N (quadrature edges), a whole number >= 1;
            None: the exact angle.
        current_noise_A: Standard deviation σ of the current reading's Gaussian noise [A], >= 0.
        current_resolution_A: The current ADC's step [A], >= 0 (0: not quantized).
        velocity_filter_Hz: Corner f of the velocity's low-pass [Hz], > 0; None: no filter (raw
            differences if there is an encoder, else the plant's velocity).
        control_period_s: The controller's period T [s], > 0, a whole number of physics steps;
            None: every physics step.
        delay_periods: Whole control periods between a command and the motors, >= 0.
        seed: Seed of the noise generator (``numpy.random.default_rng``), a whole number >= 0.
    """

    encoder_counts_per_rev: int | None = None
    current_noise_A: float = 0.0
    current_resolution_A: float = 0.0
    velocity_filter_Hz: float | None = None
    control_period_s: float | None = None
    delay_periods: int = 0
    seed: int = 0

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if self.encoder_counts_per_rev is not None:
            set_(self, "encoder_counts_per_rev", whole(self.encoder_counts_per_rev, what="encoder_counts_per_rev",
                                                       low=1))
        for name in ("current_noise_A", "current_resolution_A"):
            set_(self, name, number(getattr(self, name), what=name, low=0))
        for name in ("velocity_filter_Hz", "control_period_s"):
            if getattr(self, name) is not None:
                set_(self, name, number(getattr(self, name), what=name, low=0, low_open=True))
        set_(self, "delay_periods", whole(self.delay_periods, what="delay_periods", low=0))
        set_(self, "seed", whole(self.seed, what="seed", low=0))

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], *, where: str = "[sensors]") -> Sensors:
        """The sensors of a ``[sensors]`` table.

        Raises:
            CaseError: One line naming ``where``, the key and the valid range, and for an
                unknown key the closest valid one.
        """
        return dataclass_from_table(cls, values, where=where)

    def to_dict(self) -> dict[str, Any]:
        """The table :meth:`from_dict` reads back to an equal object (unset keys left out)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if getattr(self, f.name) is not None}

    @property
    def is_ideal(self) -> bool:
        """Whether the controller sees the plant's state exactly, every physics step, at once
        (``seed`` aside); a ``control_period_s`` equal to the step is not ideal here but runs alike."""
        return dataclasses.replace(self, seed=0) == Sensors()

    @property
    def velocity_from_encoder(self) -> bool:
        """Whether the velocity is the differenced angle (an encoder or a filter is set)."""
        return self.encoder_counts_per_rev is not None or self.velocity_filter_Hz is not None

    def steps_per_period(self, timestep_s: float) -> int:
        """Physics steps per control period (1 without ``control_period_s``).

        Raises:
            CaseError: ``control_period_s`` is not a whole multiple of ``timestep_s`` (within
                :data:`PERIOD_RTOL`), or is shorter than it.
        """
        if self.control_period_s is None:
            return 1
        ratio = self.control_period_s / timestep_s
        steps = round(ratio)
        if steps < 1 or abs(ratio - steps) > PERIOD_RTOL * ratio:
            raise CaseError(f"[sensors] control_period_s must be a whole multiple (>= 1) of the physics step "
                            f"{timestep_s:g} s, got {self.control_period_s:g} s ({ratio:.6g} steps)")
        return steps

    def filter_alpha(self, period_s: float) -> float:
        """The velocity filter's alpha = 1 - exp(-2 pi f_v T) at the control period T [s] [-] (1: no filter)."""
        f = self.velocity_filter_Hz
        return 1.0 if f is None else -math.expm1(-2.0 * math.pi * f * period_s)


def velocity_lag_rad(sensors: Sensors, *, timestep_s: float, frequency_Hz: float) -> float:
    r"""Phase lag [rad] of the velocity a law acts with behind the plant's velocity, at f: the
    reading (the differenced encoder angle through the filter, each period), the command's
    ``delay_periods`` and its zero-order hold (whose fundamental lags half a period):

    .. math::
        \phi(f) = -\arg \frac{\alpha\,(1 - e^{-j\omega T})}{j\omega T\,\big(1 - (1 - \alpha)\,e^{-j\omega T}\big)}
        + \omega T\,(d + \tfrac12),\qquad \omega = 2\pi f,

    α the filter's (1 without one). The first term is the reading's exact discrete response to a
    sampled sine (at low f, ωT/2 of the difference plus the filter's ω / (2π f_v)); it is 0 when the
    velocity is the plant's (:attr:`Sensors.velocity_from_encoder` False). Every physics step is
    also held by MuJoCo, so ideal sensors lag ω h / 2.

    Args:
        sensors: The ``[sensors]`` table.
        timestep_s: The physics step h [s].
        frequency_Hz: f [Hz], >= 0.

    Raises:
        CaseError: ``control_period_s`` is not a whole multiple of ``timestep_s``, or ``frequency_Hz``
            is not a number >= 0.
    """
    period_s = sensors.steps_per_period(timestep_s) * timestep_s
    omega = 2.0 * math.pi * number(frequency_Hz, what="frequency_Hz", low=0)
    hold = omega * period_s * (sensors.delay_periods + 0.5)
    if not sensors.velocity_from_encoder or omega == 0.0:
        return hold
    alpha = sensors.filter_alpha(period_s)
    z = np.exp(-1j * omega * period_s)
    reading = alpha * (1.0 - z) / (1j * omega * period_s * (1.0 - (1.0 - alpha) * z))
    return hold - float(np.angle(reading))


class Measurement(NamedTuple):
    """One control period's readings, per joint.

    Attributes:
        q_rad: Joint angles [rad] (m for a slide).
        qdot_rad_per_s: Joint velocities [rad/s] (m/s for a slide).
        current_A: Winding currents [A].
    """

    q_rad: np.ndarray
    qdot_rad_per_s: np.ndarray
    current_A: np.ndarray


class SensorChain:
    """Encoders, velocity filter and current sensing of n joints; :meth:`measure` once per control period.

    Args:
        sensors: The ``[sensors]`` table.
        timestep_s: The physics step h [s].
        gear_ratio: Each joint's gear ratio k [-] (``Motor.gear``, ``Arm.gear``), one value or n.
        n: Number of joints.

    Raises:
        CaseError: ``control_period_s`` is not a whole multiple of ``timestep_s``.
        ModelError: ``gear_ratio`` is not one value or n positive finite values.
    """

    def __init__(self, *, sensors: Sensors, timestep_s: float, gear_ratio: float | np.ndarray, n: int) -> None:
        gear = np.asarray(gear_ratio, dtype=float)
        if gear.ndim == 0:
            gear = np.full(n, float(gear))
        if gear.shape != (n,) or not (np.isfinite(gear).all() and (gear > 0.0).all()):
            raise ModelError(f"gear_ratio must be one or {n} finite values > 0, got {gear_ratio!r}")
        self.sensors = sensors
        self.n = n
        #: Physics steps per control period.
        self.steps_per_period = sensors.steps_per_period(timestep_s)
        #: The control period T [s].
        self.period_s = self.steps_per_period * timestep_s
        counts = sensors.encoder_counts_per_rev
        #: Joint resolution 2 pi / (N k) [rad], or None for the exact angle.
        self.resolution_rad = None if counts is None else 2.0 * math.pi / (counts * gear)
        #: The filter's alpha = 1 - exp(-2 pi f T) [-] (1: no filter).
        self.alpha = sensors.filter_alpha(self.period_s)
        exact = np.zeros(n)  # the kernel's "no quantization"
        self._counts_per_rad = exact if counts is None else 1.0 / self.resolution_rad
        self._resolution_rad = exact if counts is None else self.resolution_rad
        self._differenced = sensors.velocity_from_encoder
        # Noise drawn NOISE_BLOCK periods at a time (one numpy call instead of one per period).
        self._noise = np.zeros((NOISE_BLOCK, n))
        self.reset()

    def reset(self) -> None:
        """Forget the previous reading and the filter's state, and restart the noise from the seed."""
        self._rng = np.random.default_rng(self.sensors.seed)
        self._row = NOISE_BLOCK  # the next noise row; the block is drawn when it is used up
        self._first = True
        self._q_prev = np.zeros(self.n)
        self._qdot = np.zeros(self.n)

    def measure(self, q_rad: np.ndarray, current_A: np.ndarray, *,
                qdot_rad_per_s: np.ndarray | None = None) -> Measurement:
        """This period's readings of the plant's joint angles [rad] and winding currents [A].

        Args:
            q_rad: The plant's joint angles [rad].
            current_A: The plant's winding currents [A] (``data.act`` of the ``<dcmotor>``).
            qdot_rad_per_s: The plant's joint velocities [rad/s]: returned as the velocity when
                the sensors have neither an encoder nor a filter (a perfect tachometer), and
                needed then; otherwise not read.

        Returns:
            The readings, views of one new (3, n) array.

        Raises:
            ModelError: The velocity is the plant's and ``qdot_rad_per_s`` was not given.
        """
        s, differenced = self.sensors, self._differenced
        if not differenced and qdot_rad_per_s is None:
            raise ModelError("these sensors pass the plant's velocity through: give qdot_rad_per_s")
        if self._row == NOISE_BLOCK:
            if s.current_noise_A > 0.0:
                self._rng.standard_normal(out=self._noise)
            self._row = 0
        noise = self._noise[self._row]
        self._row += 1
        out = np.empty((3, self.n))
        plant_qdot = self._qdot if differenced else np.ascontiguousarray(qdot_rad_per_s, dtype=float)
        read_sensors(np.ascontiguousarray(q_rad, dtype=float), np.ascontiguousarray(current_A, dtype=float),
                     plant_qdot, noise, self._counts_per_rad, self._resolution_rad, s.current_noise_A,
                     s.current_resolution_A, self.alpha, self.period_s, differenced, self._first, self._q_prev,
                     self._qdot, out)
        self._first = False
        return Measurement(q_rad=out[0], qdot_rad_per_s=out[1], current_A=out[2])


@numba.njit(**JIT_OPTIONS)
def read_sensors(q, current, plant_qdot, noise, counts_per_rad, resolution_rad, noise_A, step_A, alpha, period_s,
                 differenced, first, q_prev, qdot, out):  # pragma: no cover - compiled
    """One period's readings into ``out`` (3, n): angle [rad], velocity [rad/s], current [A]
    (the module docstring's formulas); :meth:`SensorChain.measure`'s arithmetic, callable from
    another compiled kernel (a compiled control step) as well as from Python.

    Args:
        q: The plant's joint angles [rad], (n,).
        current: The plant's winding currents [A], (n,).
        plant_qdot: The plant's joint velocities [rad/s], read only if not ``differenced``.
        noise: Standard normal draws, (n,) (read only if ``noise_A`` > 0).
        counts_per_rad: N k / (2 pi) per joint [1/rad]; 0: the exact angle.
        resolution_rad: 2 pi / (N k) per joint [rad].
        noise_A: sigma of the current noise [A].
        step_A: The current ADC's step [A]; 0: not quantized.
        alpha: The filter's 1 - exp(-2 pi f T) [-].
        period_s: The control period T [s].
        differenced: The velocity is the filtered difference of the readings.
        first: The first reading since a reset (the velocity stays at rest).
        q_prev: The previous reading [rad], updated in place.
        qdot: The filtered velocity [rad/s], updated in place.
        out: (3, n) receiving the readings.
    """
    for j in range(q.shape[0]):
        angle = q[j]
        if counts_per_rad[j] > 0.0:
            angle = np.rint(angle * counts_per_rad[j]) * resolution_rad[j]
        out[0, j] = angle
        if differenced:
            if not first:
                qdot[j] += alpha * ((angle - q_prev[j]) / period_s - qdot[j])
            q_prev[j] = angle
            out[1, j] = qdot[j]
        else:
            out[1, j] = plant_qdot[j]
        i = current[j]
        if noise_A > 0.0:
            i += noise_A * noise[j]
        if step_A > 0.0:
            i = np.rint(i / step_A) * step_A
        out[2, j] = i


class CommandHold:
    """The command path: a FIFO of ``delay_periods`` control periods, then a zero-order hold.

    Call :meth:`push` once per control period with the controller's new command; it returns the
    command the motors get for the whole period (the one pushed ``delay_periods`` calls before,
    ``initial`` until then); :attr:`held` is that value at every physics step of the period.

    Args:
        delay_periods: Whole control periods of delay, >= 0.
        initial: What the motors get before the first delayed command arrives (e.g. 0 V).
    """

    def __init__(self, *, delay_periods: int, initial: np.ndarray) -> None:
        self.delay_periods = whole(delay_periods, what="delay_periods", low=0)
        # A ring of delay + 1 commands: push writes the newest over the slot just applied and
        # applies the oldest, the next slot.
        self._ring = np.tile(np.asarray(initial, dtype=float), (self.delay_periods + 1, 1))
        self._slot = 0
        #: The command applied now (held until the next :meth:`push`).
        self.held = self._ring[0].copy()

    def push(self, command: np.ndarray) -> np.ndarray:
        """Queue this period's ``command`` (copied) and return the one to apply over the period (:attr:`held`)."""
        self._ring[self._slot] = command
        self._slot = (self._slot + 1) % len(self._ring)
        self.held = self._ring[self._slot].copy()
        return self.held
