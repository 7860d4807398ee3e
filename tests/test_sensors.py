"""``[sensors]``: the encoder's error is uniform within half a count of 2 pi / (N k), the current
noise has the stated sigma, the velocity filter's step response is the first-order closed form,
the command arrives exactly ``delay_periods`` later and is held over each period, and ideal
sensors are the identity, bit for bit. Statistical checks use 10^5 samples and 3 standard errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bracemj.core.case import PAPER_MOTOR, paper_case
from bracemj.core.model import build_model
from bracemj.core.sensors import CommandHold, SensorChain, Sensors, velocity_lag_rad
from bracemj.errors import CaseError, ModelError

N_JOINTS = 4
H_S = 0.001  # the paper case's physics step [s]
SAMPLES = 10**5
EPS = np.finfo(float).eps
RNG = np.random.default_rng(20261221)


def chain(**keys) -> SensorChain:
    return SensorChain(sensors=Sensors(**keys), timestep_s=H_S, gear_ratio=PAPER_MOTOR.gear, n=N_JOINTS)


def _uniform_checks(error: np.ndarray, step: float, scale: float) -> None:
    """|e| <= step/2 (plus the rounding of rint(x / step) * step at magnitude ``scale``); mean 0 and
    variance step^2/12 within 3 standard errors (uniform: var of the sample variance is
    (mu4 - sigma^4)/N with mu4 = step^4/80)."""
    n = error.size
    assert np.abs(error).max() <= step / 2 + 4 * EPS * scale
    assert abs(error.mean()) <= 3 * step / math.sqrt(12 * n)
    se_var = math.sqrt((step**4 / 80 - step**4 / 144) / n)
    assert abs(error.var() - step**2 / 12) <= 3 * se_var


def _current(sensors: SensorChain, current_A: np.ndarray) -> np.ndarray:
    zeros = np.zeros(N_JOINTS)
    return sensors.measure(zeros, current_A, qdot_rad_per_s=zeros).current_A


# --- ideal -------------------------------------------------------------------------------------


def test_ideal_sensors_are_the_identity_bit_for_bit():
    sensors = chain()
    assert sensors.sensors.is_ideal and sensors.steps_per_period == 1
    hold = CommandHold(delay_periods=0, initial=np.zeros(N_JOINTS))
    for _ in range(5):
        q, qdot, current, volts = RNG.normal(size=(4, N_JOINTS))
        m = sensors.measure(q, current, qdot_rad_per_s=qdot)
        assert np.array_equal(m.q_rad, q) and np.array_equal(m.qdot_rad_per_s, qdot)
        assert np.array_equal(m.current_A, current)
        assert np.array_equal(hold.push(volts), volts)


def test_ideal_velocity_needs_the_plants():
    with pytest.raises(ModelError, match="give qdot_rad_per_s"):
        chain().measure(np.zeros(N_JOINTS), np.zeros(N_JOINTS))


# --- encoder -----------------------------------------------------------------------------------


def test_encoder_resolution_uses_each_motors_gear():
    """The paper's motor: k = 3 (Table 1), so 2000 counts per motor turn read 2 pi / 6000 rad."""
    arm = build_model(paper_case())
    sensors = SensorChain(sensors=Sensors(encoder_counts_per_rev=2000), timestep_s=H_S, gear_ratio=arm.gear,
                          n=N_JOINTS)
    np.testing.assert_allclose(sensors.resolution_rad, 2 * math.pi / (2000 * 3.0), rtol=EPS)
    mixed = SensorChain(sensors=Sensors(encoder_counts_per_rev=500), timestep_s=H_S, gear_ratio=[1, 2, 50, 100], n=4)
    np.testing.assert_allclose(mixed.resolution_rad, 2 * math.pi / (500 * np.array([1, 2, 50, 100])), rtol=EPS)


def test_encoder_error_is_uniform_within_half_a_count():
    counts = 2000
    step = 2 * math.pi / (counts * PAPER_MOTOR.gear)
    sensors = chain(encoder_counts_per_rev=counts)
    q = RNG.uniform(-math.pi, math.pi, size=(SAMPLES // N_JOINTS, N_JOINTS))
    zeros = np.zeros(N_JOINTS)
    readings = np.stack([sensors.measure(row, zeros).q_rad for row in q])
    _uniform_checks((readings - q).ravel(), step, math.pi)
    # A reading is a whole number of counts.
    counts_read = readings[0] / step
    np.testing.assert_allclose(counts_read, np.rint(counts_read), atol=1e-9)


def test_encoder_velocity_is_the_difference_of_readings():
    """No filter: (q_k - q_{k-1}) / T of the quantized readings (computed here directly)."""
    step = 2 * math.pi / (4096 * PAPER_MOTOR.gear)
    sensors = chain(encoder_counts_per_rev=4096, control_period_s=0.002)
    t = 0.002 * np.arange(50)
    q = np.stack([np.sin(2 * t + j) for j in range(N_JOINTS)], axis=1)
    readings = np.rint(q / step) * step
    got = np.stack([sensors.measure(row, np.zeros(N_JOINTS)).qdot_rad_per_s for row in q])
    expected = np.vstack([np.zeros(N_JOINTS), np.diff(readings, axis=0) / 0.002])
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-9)  # |qdot| <= 2 rad/s


# --- current -----------------------------------------------------------------------------------


def test_current_noise_has_the_stated_sigma():
    sigma = 0.01
    sensors = chain(current_noise_A=sigma, seed=7)
    true = np.array([0.0, 1.0, -5.0, 15.0])
    error = np.stack([_current(sensors, true) for _ in range(SAMPLES // N_JOINTS)]) - true
    e = error.ravel()
    assert abs(e.mean()) <= 3 * sigma / math.sqrt(e.size)
    assert abs(e.std(ddof=1) - sigma) <= 3 * sigma / math.sqrt(2 * (e.size - 1))


def test_current_quantization_is_uniform_within_half_a_step():
    step = 40.0 / 4096  # a 12-bit ADC over +-20 A
    sensors = chain(current_resolution_A=step)
    i = RNG.uniform(-20.0, 20.0, size=(SAMPLES // N_JOINTS, N_JOINTS))
    error = np.stack([_current(sensors, row) for row in i]) - i
    _uniform_checks(error.ravel(), step, 20.0)


def test_noise_is_deterministic_with_the_seed():
    true = np.ones(N_JOINTS)
    a, b, c = (chain(current_noise_A=0.01, seed=s) for s in (3, 3, 4))
    ra = [_current(a, true) for _ in range(3)]
    assert all(np.array_equal(x, _current(b, true)) for x in ra)
    assert not np.array_equal(ra[0], _current(c, true))
    a.reset()
    assert np.array_equal(_current(a, true), ra[0])


# --- velocity filter ---------------------------------------------------------------------------


@pytest.mark.parametrize("f_hz, period_s", [(20.0, 0.001), (5.0, 0.004)])
def test_filter_step_response_is_the_first_order_closed_form(f_hz, period_s):
    """A ramp q = v0 t gives differences that step from 0 to v0: the filtered velocity at t = kT is
    v0 (1 - exp(-2 pi f t)). Round-off: each difference of k T v0 loses ~2 k eps v0 and the filter
    adds a few eps per step, so 8 K eps v0 over K periods."""
    v0, periods = 0.7, 200
    sensors = chain(velocity_filter_Hz=f_hz, control_period_s=period_s)
    t = period_s * np.arange(periods)
    got = np.array([sensors.measure(np.full(N_JOINTS, v0 * tk), np.zeros(N_JOINTS)).qdot_rad_per_s[0] for tk in t])
    expected = v0 * (1.0 - np.exp(-2 * math.pi * f_hz * t))
    np.testing.assert_allclose(got, expected, rtol=0, atol=8 * periods * EPS * v0)


# --- timing ------------------------------------------------------------------------------------


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_command_arrives_exactly_delay_periods_later(delay):
    initial = np.full(2, -1.0)
    hold = CommandHold(delay_periods=delay, initial=initial)
    commands = [np.array([k, 10.0 * k]) for k in range(10)]
    applied = [hold.push(c) for c in commands]
    for k, a in enumerate(applied):
        assert np.array_equal(a, initial if k < delay else commands[k - delay])


def test_zero_order_hold_over_each_control_period():
    """Control every 4 physics steps: each step applies the command of its period (delay 1)."""
    sensors = chain(control_period_s=0.004)
    per = sensors.steps_per_period
    assert per == 4 and sensors.period_s == pytest.approx(0.004, rel=EPS)
    hold = CommandHold(delay_periods=1, initial=np.zeros(1))
    applied = []
    for step in range(6 * per):
        if step % per == 0:
            hold.push(np.array([float(step // per + 1)]))
        applied.append(float(hold.held[0]))
    expected = [float(step // per) for step in range(6 * per)]  # period p gets the command of p - 1 (0 first)
    assert applied == expected


#: A sine of 64 control periods of 2 ms (an integer number of periods per cycle: the fit below
#: over whole cycles is exact) [Hz].
LAG_HZ = 7.8125
#: Cycles the filter's transient gets before the fit ((1 - alpha)^k < 1e-13 for every case) and fitted.
SETTLE_CYCLES, FIT_CYCLES = 20, 10


@pytest.mark.parametrize("keys", [
    {"velocity_filter_Hz": 10.0, "control_period_s": 0.002, "delay_periods": 1},   # set A's
    {"velocity_filter_Hz": 20.0, "control_period_s": 0.001, "delay_periods": 2},
    {"velocity_filter_Hz": 1e9, "control_period_s": 0.002},                         # alpha = 1: the raw difference
    {"control_period_s": 0.002, "delay_periods": 3},                                # the plant's velocity
])
def test_velocity_lag_is_the_chain_and_holds_own(keys):
    """A sine's velocity through :class:`SensorChain` (the exact angle, differenced and filtered), its
    :class:`CommandHold` and the hold over each period: the held signal's fundamental, integrated in
    closed form over each period (int cos = sin difference / omega), lags the plant's velocity
    omega cos(omega t) by velocity_lag_rad, to rounding (the fit sums 640 periods of O(1) terms)."""
    sensors = Sensors(**keys)
    period = sensors.control_period_s
    readings = SensorChain(sensors=sensors, timestep_s=period, gear_ratio=1.0, n=1)
    hold = CommandHold(delay_periods=sensors.delay_periods, initial=np.zeros(1))
    omega = 2 * math.pi * LAG_HZ
    per_cycle = round(1.0 / (LAG_HZ * period))
    total = (SETTLE_CYCLES + FIT_CYCLES) * per_cycle
    t = np.arange(total + 1) * period
    held = np.empty(total)
    for k in range(total):
        m = readings.measure(np.array([math.sin(omega * t[k])]), np.zeros(1),
                             qdot_rad_per_s=np.array([omega * math.cos(omega * t[k])]))
        held[k] = hold.push(m.qdot_rad_per_s)[0]
    fit = slice(SETTLE_CYCLES * per_cycle, total)
    c = (held[fit] * np.diff(np.sin(omega * t))[fit]).sum() / omega      # int u cos(omega t) dt
    s_ = -(held[fit] * np.diff(np.cos(omega * t))[fit]).sum() / omega    # int u sin(omega t) dt
    lag = math.atan2(s_, c)                                               # u ~ A cos(omega t - lag)
    assert lag == pytest.approx(velocity_lag_rad(sensors, timestep_s=period, frequency_Hz=LAG_HZ), abs=1e-9)


def test_velocity_lag_at_low_frequency_is_the_delays_and_the_filters_time_constant():
    """phi / omega -> T (1 + d) + T_f as f -> 0 (difference T/2, hold T/2, delay d T, and the
    discrete filter's group delay T_f = T (1 - alpha) / alpha = T / (e^x - 1), x = 2 pi f_v T,
    = 1 / (2 pi f_v) - T/2 + T x / 12 - T x^3 / 720 + ...); at 0.01 Hz the next terms are
    (omega T_f)^2 ~ 1e-7 relative. Ideal sensors: MuJoCo's own hold of a physics step, omega h / 2."""
    f_v, period, delay = 10.0, 0.002, 1
    sensors = Sensors(velocity_filter_Hz=f_v, control_period_s=period, delay_periods=delay)
    x = 2 * math.pi * f_v * period
    filter_s = period / math.expm1(x)
    omega = 2 * math.pi * 0.01
    assert velocity_lag_rad(sensors, timestep_s=H_S, frequency_Hz=0.01) / omega == pytest.approx(
        period * (1 + delay) + filter_s, rel=1e-6)
    assert filter_s - (1 / (2 * math.pi * f_v) - period / 2) == pytest.approx(period * x / 12, abs=period * x**3 / 720)
    assert velocity_lag_rad(Sensors(), timestep_s=H_S, frequency_Hz=5.0) == pytest.approx(2 * math.pi * 5.0 * H_S / 2,
                                                                                            rel=1e-12)


def test_control_period_must_be_a_whole_number_of_steps():
    assert Sensors(control_period_s=0.003).steps_per_period(H_S) == 3  # 0.003 / 0.001 = 2.9999999999999996
    for bad in (0.0025, 0.0005):
        with pytest.raises(CaseError) as exc:
            Sensors(control_period_s=bad).steps_per_period(H_S)
        assert "whole multiple (>= 1) of the physics step 0.001 s" in str(exc.value)
        assert "\n" not in str(exc.value)
    with pytest.raises(CaseError, match="whole multiple"):
        chain(control_period_s=0.0015)


# --- the table ---------------------------------------------------------------------------------


def test_round_trip_and_is_ideal():
    full = Sensors(encoder_counts_per_rev=2000, current_noise_A=0.01, current_resolution_A=0.01,
                   velocity_filter_Hz=20.0, control_period_s=0.001, delay_periods=1, seed=3)
    assert Sensors.from_dict(full.to_dict()) == full and not full.is_ideal
    assert Sensors.from_dict(Sensors().to_dict()) == Sensors()
    assert Sensors(seed=5).is_ideal
    for key, value in full.to_dict().items():
        if key != "seed":
            assert not Sensors(**{key: value}).is_ideal


BAD = [
    ({"encoder_count_per_rev": 2000}, "unknown key 'encoder_count_per_rev' in [sensors]; did you mean "
                                      "'encoder_counts_per_rev'?"),
    ({"encoder_counts_per_rev": 0}, "[sensors] encoder_counts_per_rev must be a whole number >= 1, got 0"),
    ({"encoder_counts_per_rev": 2000.0}, "[sensors] encoder_counts_per_rev must be a whole number >= 1"),
    ({"encoder_counts_per_rev": True}, "[sensors] encoder_counts_per_rev must be a whole number >= 1"),
    ({"current_noise_A": -0.01}, "[sensors] current_noise_A must be >= 0, got -0.01"),
    ({"current_resolution_A": "1 mA"}, "[sensors] current_resolution_A must be a number"),
    ({"velocity_filter_Hz": 0}, "[sensors] velocity_filter_Hz must be > 0, got 0"),
    ({"control_period_s": float("inf")}, "[sensors] control_period_s must be finite"),
    ({"delay_periods": -1}, "[sensors] delay_periods must be a whole number >= 0, got -1"),
    ({"delay_periods": 1.5}, "[sensors] delay_periods must be a whole number >= 0"),
    ({"seed": -2}, "[sensors] seed must be a whole number >= 0"),
]


@pytest.mark.parametrize("values, message", BAD)
def test_bad_values_are_one_line(values, message):
    with pytest.raises(CaseError) as exc:
        Sensors.from_dict(values)
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_bad_gear_is_refused():
    with pytest.raises(ModelError, match="gear_ratio must be one or 4 finite values > 0"):
        SensorChain(sensors=Sensors(), timestep_s=H_S, gear_ratio=[3.0, 0.0, 3.0, 3.0], n=4)
