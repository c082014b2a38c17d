"""A simulated teleoperator: joystick-like Cartesian motion of the grasp centre (TCP).

For each step the operator holds the arm still (about 10 s), presses the
trigger, then drives the TCP with piecewise-constant velocity commands, one or
two joystick axes at a time, with gaps, pauses and hesitation, sometimes a
detour toward a distractor first, then rotates the hand to the target's yaw,
aligns slowly above it, descends and closes the gripper (the first grasp
attempt). Afterwards the arm lifts and returns to a hold pose for the next step.
The servo follows commands with a first-order lag, as MoveIt Servo does.

Nothing here knows about the estimators: the operator only sees the target.

Other operators (issue 11), all opt-in through :func:`style_params` so the default
operator of the sample trials is unchanged: fast direct reaches, a hesitant operator,
one who approaches a distractor closely and abandons it late, a hand tracked at 20-30 Hz
with millimetre noise (:func:`observe` samples what a tracker would report), and a
continuous-velocity interface (SpaceMouse-like: proportional velocity on all axes at
once instead of piecewise-constant joystick commands).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import Enum
from typing import Any

import numpy as np

from guider_viz.robot.model import PANDA_MAX_OPENING_M


@dataclass(frozen=True)
class OperatorParams:
    """Behaviour of the simulated operator; ranges are (low, high) drawn uniformly."""

    rate_hz: float = 50.0  # control / joint-state rate
    servo_lag_s: float = 0.15  # first-order lag of the servo following a joystick command
    hold_s: tuple[float, float] = (9.0, 11.0)  # still period that ends with the trigger
    reaction_s: tuple[float, float] = (0.8, 2.5)  # still after the trigger before moving
    speed_mps: tuple[float, float] = (0.02, 0.06)  # coarse joystick speed
    fine_speed_mps: tuple[float, float] = (0.004, 0.012)  # speed during final alignment
    descent_speed_mps: tuple[float, float] = (0.008, 0.02)  # final descent onto the object
    overshoot: tuple[float, float] = (0.7, 1.15)  # travel of a command / distance to its goal
    single_axis_probability: float = 0.55  # a command moves one axis (else two at once)
    gap_s: tuple[float, float] = (0.2, 1.2)  # between two commands
    pause_probability: float = 0.2  # a longer pause after a command (looking at the monitors)
    pause_s: tuple[float, float] = (1.5, 5.0)
    hesitation_s: tuple[float, float] = (1.0, 4.0)  # before descending toward the target
    detour_probability: float = 0.35  # head toward a distractor first
    detour_fraction: tuple[float, float] = (0.5, 0.9)  # how far toward the distractor
    yaw_rate_rps: tuple[float, float] = (0.15, 0.35)
    pregrasp_height_m: float = 0.10  # above the grasp point before the final descent
    fine_tolerance_m: float = 0.006  # alignment error the operator accepts
    lift_m: float = 0.15  # lift after the grasp
    return_speed_mps: float = 0.08
    pace: tuple[float, float] = (0.35, 1.1)  # per step, scales every speed (a careful or a brisk attempt)
    human_time_s: tuple[float, float] = (20.0, 95.0)  # a step outside this is drawn again
    interface: str = (
        "joystick"  # "joystick": piecewise-constant axis commands; "velocity": continuous (SpaceMouse, a hand)
    )
    direct: bool = False  # the coarse move goes straight at the pre-grasp pose in 3D (no separate descent)
    velocity_gain_per_s: float = 2.0  # velocity interface: commanded speed = min(speed, gain * remaining distance)
    velocity_noise: float = 0.0  # velocity interface: wobble of the command (Ornstein-Uhlenbeck, share of the speed)
    detour_descent_m: float = 0.0  # after a detour, descend this far toward the distractor before abandoning it


@dataclass(frozen=True)
class StepGoal:
    """What one step asks for: grasp ``target_id`` at ``grasp_point`` with the hand at ``yaw``."""

    target_id: int
    grasp_point: np.ndarray
    yaw: float
    grasp_width_m: float
    distractor_points: tuple[np.ndarray, ...]


@dataclass(frozen=True)
class StepTiming:
    """When a simulated step's events happened (ns since the trace start)."""

    target_id: int
    trigger_ns: int
    grasp_ns: int
    removed_ns: int  # the grasped object leaves the scene (lifted out of view)


@dataclass(frozen=True)
class OperatorTrace:
    """The TCP over time: positions (N, 3), hand yaw (N), gripper opening (N), and step events."""

    times_ns: np.ndarray
    positions: np.ndarray
    yaws: np.ndarray
    openings: np.ndarray
    steps: tuple[StepTiming, ...]


class _Servo:
    """Integrates velocity commands with a first-order lag at a fixed rate."""

    def __init__(self, position: np.ndarray, yaw: float, params: OperatorParams) -> None:
        self.p = params
        self.dt = 1.0 / params.rate_hz
        self.position = np.asarray(position, dtype=float).copy()
        self.velocity = np.zeros(3)
        self.yaw = float(yaw)
        self.yaw_velocity = 0.0
        self.opening = PANDA_MAX_OPENING_M
        self.samples: list[tuple[np.ndarray, float, float]] = []

    @property
    def t_s(self) -> float:
        return len(self.samples) * self.dt

    def run(
        self, duration_s: float, velocity=(0.0, 0.0, 0.0), yaw_rate: float = 0.0, opening_to: float | None = None
    ) -> None:
        steps = max(int(round(duration_s / self.dt)), 1)
        alpha = self.dt / (self.p.servo_lag_s + self.dt)
        target_v = np.asarray(velocity, dtype=float)
        start_opening = self.opening
        for k in range(steps):
            self.velocity += alpha * (target_v - self.velocity)
            self.yaw_velocity += alpha * (yaw_rate - self.yaw_velocity)
            self.position = self.position + self.velocity * self.dt
            self.yaw += self.yaw_velocity * self.dt
            if opening_to is not None:
                self.opening = start_opening + (opening_to - start_opening) * (k + 1) / steps
            self.samples.append((self.position.copy(), self.yaw, self.opening))

    def still(self, duration_s: float) -> None:
        self.run(duration_s)


def _u(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(*bounds))


def _joystick_direction(
    rng: np.random.Generator, delta: np.ndarray, axes: tuple[int, ...], single_p: float
) -> np.ndarray:
    """A unit command along one joystick axis (the dominant one) or two at once (a diagonal)."""
    d = np.zeros(3)
    magnitudes = np.abs(delta[list(axes)])
    order = [axes[i] for i in np.argsort(-magnitudes)]
    if len(axes) == 1 or rng.random() < single_p or magnitudes.min() < 0.25 * magnitudes.max():
        d[order[0]] = np.sign(delta[order[0]])
    else:
        d[order[0]] = np.sign(delta[order[0]])
        d[order[1]] = np.sign(delta[order[1]])
    return d / np.linalg.norm(d)


def _drive_velocity(
    servo: _Servo,
    rng: np.random.Generator,
    goal: np.ndarray,
    axes: tuple[int, ...],
    speed: tuple[float, float],
    tolerance_m: float,
    pauses: bool,
) -> None:
    """A continuous velocity command along ``axes``, proportional to the remaining offset, with a wobble."""
    p = servo.p
    v_max = _u(rng, speed)
    wobble = np.zeros(3)
    keep = 1.0 - servo.dt / 0.4  # the wobble's correlation time: 0.4 s
    for _ in range(int(60.0 / servo.dt)):
        delta = np.zeros(3)
        delta[list(axes)] = (goal - servo.position)[list(axes)]
        distance = float(np.linalg.norm(delta))
        if distance <= tolerance_m:
            break
        if p.velocity_noise > 0:
            wobble = keep * wobble + p.velocity_noise * np.sqrt(1 - keep**2) * rng.normal(size=3)
        v = min(v_max, p.velocity_gain_per_s * distance)
        servo.run(servo.dt, velocity=delta / distance * v + wobble * v)
    servo.still(_u(rng, p.gap_s))
    if pauses and rng.random() < p.pause_probability:
        servo.still(_u(rng, p.pause_s))


def _drive(
    servo: _Servo,
    rng: np.random.Generator,
    goal: np.ndarray,
    axes: tuple[int, ...],
    speed: tuple[float, float],
    tolerance_m: float,
    max_commands: int,
    pauses: bool,
) -> None:
    """Issue joystick commands along ``axes`` until the TCP is within ``tolerance_m`` of ``goal`` there."""
    p = servo.p
    if p.interface == "velocity":
        _drive_velocity(servo, rng, goal, axes, speed, tolerance_m, pauses)
        return
    for _ in range(max_commands):
        delta = np.zeros(3)
        delta[list(axes)] = (goal - servo.position)[list(axes)]
        if np.linalg.norm(delta) <= tolerance_m:
            return
        direction = _joystick_direction(rng, delta, axes, p.single_axis_probability)
        travel = float(direction @ delta) * _u(rng, p.overshoot)
        v = _u(rng, speed)
        servo.run(max(travel / v, 0.2), velocity=direction * v)
        servo.still(_u(rng, p.gap_s))
        if pauses and rng.random() < p.pause_probability:
            servo.still(_u(rng, p.pause_s))


def _wrap_half_turn(angle: float) -> float:
    """Yaw difference modulo pi (the two-finger hand is symmetric), in [-pi/2, pi/2)."""
    return (angle + np.pi / 2) % np.pi - np.pi / 2


def _approach(servo: _Servo, rng: np.random.Generator, goal: StepGoal) -> None:
    """From the trigger to the gripper command: coarse moves, optional detour, alignment, descent."""
    p = servo.p
    pace = _u(rng, p.pace)
    coarse, fine, descent = ((lo * pace, hi * pace) for lo, hi in (p.speed_mps, p.fine_speed_mps, p.descent_speed_mps))
    servo.still(_u(rng, p.reaction_s))
    pregrasp = goal.grasp_point + np.array([0.0, 0.0, p.pregrasp_height_m])
    if goal.distractor_points and rng.random() < p.detour_probability:
        distractor = goal.distractor_points[int(rng.integers(len(goal.distractor_points)))]
        aside = servo.position + _u(rng, p.detour_fraction) * (distractor - servo.position)
        aside[2] = servo.position[2]
        _drive(servo, rng, aside, (0, 1), coarse, 0.03, 8, pauses=True)
        if p.detour_descent_m > 0:  # well into the distractor's approach before changing one's mind
            low = servo.position.copy()
            low[2] = max(servo.position[2] - p.detour_descent_m, distractor[2] + 0.03)
            _drive(servo, rng, low, (2,), fine, 0.005, 4, pauses=False)
        servo.still(_u(rng, p.hesitation_s))
    if p.direct:
        _drive(servo, rng, pregrasp, (0, 1, 2), coarse, 0.02, 12, pauses=True)
    else:
        _drive(servo, rng, pregrasp, (0, 1), coarse, 0.025, 12, pauses=True)
        servo.still(_u(rng, p.hesitation_s))
        mid = pregrasp.copy()
        mid[2] = 0.5 * (servo.position[2] + pregrasp[2])
        _drive(servo, rng, mid, (2,), coarse, 0.02, 4, pauses=False)
        _drive(servo, rng, pregrasp, (0, 1, 2), coarse, 0.02, 8, pauses=True)
    turn = _wrap_half_turn(goal.yaw - servo.yaw)
    if abs(turn) > np.radians(3):
        rate = _u(rng, p.yaw_rate_rps) * np.sign(turn)
        servo.run(abs(turn) / abs(rate), yaw_rate=rate)
        servo.still(_u(rng, p.gap_s))
    _drive(servo, rng, pregrasp, (0, 1), fine, p.fine_tolerance_m, 10, pauses=False)
    _drive(servo, rng, goal.grasp_point, (2,), descent, 0.004, 4, pauses=False)
    _drive(servo, rng, goal.grasp_point, (0, 1), fine, p.fine_tolerance_m, 6, pauses=False)
    servo.still(_u(rng, (0.3, 1.5)))


def simulate_operator(
    rng: np.random.Generator,
    hold_position: np.ndarray,
    hold_yaw: float,
    goals: list[StepGoal],
    params: OperatorParams = OperatorParams(),
    max_redraws: int = 20,
) -> OperatorTrace:
    """Simulate every step of a trial; a step whose human time falls outside the range is drawn again."""
    servo = _Servo(hold_position, hold_yaw, params)
    timings: list[StepTiming] = []
    dt_ns = int(round(1e9 / params.rate_hz))
    for goal in goals:
        servo.still(_u(rng, params.hold_s))
        trigger_ns = len(servo.samples) * dt_ns
        state = (
            servo.position.copy(),
            servo.velocity.copy(),
            servo.yaw,
            servo.yaw_velocity,
            servo.opening,
            len(servo.samples),
        )
        for _ in range(max_redraws):
            _approach(servo, rng, goal)
            human_s = (len(servo.samples) * dt_ns - trigger_ns) / 1e9
            if params.human_time_s[0] <= human_s <= params.human_time_s[1]:
                break
            servo.position, servo.velocity, servo.yaw, servo.yaw_velocity, servo.opening, n = (
                state[0].copy(),
                state[1].copy(),
                state[2],
                state[3],
                state[4],
                state[5],
            )
            del servo.samples[n:]
        grasp_ns = len(servo.samples) * dt_ns
        servo.run(0.8, opening_to=min(goal.grasp_width_m, PANDA_MAX_OPENING_M))
        servo.still(0.4)
        servo.run(params.lift_m / 0.05, velocity=(0.0, 0.0, 0.05))
        servo.still(0.3)
        removed_ns = len(servo.samples) * dt_ns
        back = np.asarray(hold_position) - servo.position
        distance = float(np.linalg.norm(back))
        if distance > 1e-3:
            servo.run(distance / params.return_speed_mps, velocity=back / distance * params.return_speed_mps)
        servo.run(0.6, opening_to=PANDA_MAX_OPENING_M)
        timings.append(StepTiming(goal.target_id, trigger_ns, grasp_ns, removed_ns))
    servo.still(1.0)
    positions = np.array([s[0] for s in servo.samples])
    return OperatorTrace(
        times_ns=np.arange(len(servo.samples), dtype=np.int64) * dt_ns,
        positions=positions,
        yaws=np.array([s[1] for s in servo.samples]),
        openings=np.array([s[2] for s in servo.samples]),
        steps=tuple(timings),
    )


class OperatorStyle(str, Enum):
    """Simulated operators and interfaces; JOYSTICK is the sample trials' operator."""

    JOYSTICK = "joystick"  # joystick -> MoveIt Servo, careful: the default OperatorParams
    FAST = "fast"  # fast direct reaches (a brisk hand or a confident operator), few pauses
    HESITANT = "hesitant"  # slow, many pauses, long hesitation, frequent detours
    LATE_DISTRACTOR = "late-distractor"  # goes for a distractor, starts descending onto it, then abandons it
    NOISY_HAND = "noisy-hand"  # a hand (continuous, direct) tracked at 20-30 Hz with millimetre noise
    SPACEMOUSE = "spacemouse"  # continuous velocity interface (SpaceMouse-like), all axes at once


@dataclass(frozen=True)
class Tracking:
    """How the TCP (or hand) is observed: at ``rate_hz`` (drawn per trial) with Gaussian noise per axis."""

    rate_hz: tuple[float, float] = (50.0, 50.0)
    noise_m: float = 0.0


def style_params(style: OperatorStyle | str, rate_hz: float = 50.0) -> tuple[OperatorParams, Tracking]:
    """The operator and its observation for ``style`` (the servo integrates at ``rate_hz``)."""
    style = OperatorStyle(style)
    base = OperatorParams(rate_hz=rate_hz)
    continuous: dict[str, Any] = dict(interface="velocity", direct=True, single_axis_probability=0.0)
    if style is OperatorStyle.JOYSTICK:
        return base, Tracking((rate_hz, rate_hz))
    if style is OperatorStyle.FAST:
        return replace(
            base,
            **continuous,
            speed_mps=(0.15, 0.35),
            fine_speed_mps=(0.02, 0.05),
            descent_speed_mps=(0.03, 0.08),
            pace=(0.8, 1.2),
            reaction_s=(0.2, 0.6),
            gap_s=(0.02, 0.1),
            pause_probability=0.0,
            hesitation_s=(0.1, 0.3),
            detour_probability=0.1,
            yaw_rate_rps=(1.0, 2.0),
            human_time_s=(1.5, 30.0),
        ), Tracking((rate_hz, rate_hz))
    if style is OperatorStyle.HESITANT:
        return replace(
            base,
            pace=(0.3, 0.7),
            pause_probability=0.5,
            pause_s=(2.0, 6.0),
            hesitation_s=(3.0, 8.0),
            detour_probability=0.5,
            human_time_s=(20.0, 150.0),
        ), Tracking((rate_hz, rate_hz))
    if style is OperatorStyle.LATE_DISTRACTOR:
        return replace(
            base, detour_probability=1.0, detour_fraction=(0.95, 1.0), detour_descent_m=0.05, human_time_s=(20.0, 150.0)
        ), Tracking((rate_hz, rate_hz))
    if style is OperatorStyle.NOISY_HAND:
        return replace(
            base,
            **continuous,
            speed_mps=(0.08, 0.25),
            fine_speed_mps=(0.01, 0.03),
            descent_speed_mps=(0.02, 0.05),
            velocity_noise=0.3,
            pace=(0.7, 1.2),
            reaction_s=(0.3, 1.0),
            pause_probability=0.05,
            hesitation_s=(0.3, 1.5),
            yaw_rate_rps=(0.6, 1.2),
            human_time_s=(2.0, 40.0),
        ), Tracking((20.0, 30.0), 0.004)
    return replace(
        base,
        **continuous,
        speed_mps=(0.03, 0.1),
        velocity_noise=0.2,
        pause_probability=0.15,
        hesitation_s=(0.5, 2.5),
        human_time_s=(5.0, 80.0),
    ), Tracking((rate_hz, rate_hz))


def observe(trace: OperatorTrace, tracking: Tracking, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """What a tracker reports of ``trace``: times (ns) at a rate drawn from ``tracking.rate_hz`` and noisy positions."""
    rate = _u(rng, tracking.rate_hz)
    t_s = trace.times_ns / 1e9
    times = np.arange(t_s[0], t_s[-1], 1.0 / rate)
    positions = np.column_stack([np.interp(times, t_s, trace.positions[:, i]) for i in range(3)])
    if tracking.noise_m > 0:
        positions = positions + rng.normal(scale=tracking.noise_m, size=positions.shape)
    return (times * 1e9).round().astype(np.int64), positions
