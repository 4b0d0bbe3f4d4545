"""The controller's state estimator: the state it believes, built from the sensors' readings.

Per control period T (docs/hardware.md, "The estimator"; every number is the controller's own:
the estimator parameters of `SetupData.hardware_nominal`, and the odometry's wheel radius r0 and
half track b0, `odometry_geometry`: the nominal ones, or the robot's as calibrated):

- tilt: a complementary filter, alpha_k = a (alpha_{k-1} + T g_k) + (1 - a) alpha_acc,k, with
  a = tau / (tau + T), g_k the gyro's pitch rate and alpha_acc = atan2(-accel_x, accel_z).
  With a gyro bias b and no other error the estimate settles at tau * b above the true tilt
  (e = a (e + T b) gives e = a T b / (1 - a) = tau b). With independent white noise of std
  s_g (gyro) and s_acc (accelerometer tilt, ~ accel noise / g) per sample, a robot at rest has
  an estimation error of std sqrt((a^2 T^2 s_g^2 + (1 - a)^2 s_acc^2) / (1 - a^2)).
- wheel rates: the encoder angles differenced over T, through a first-order low-pass of cut-off
  f_c, w_k = beta w_{k-1} + (1 - beta) (phi_k - phi_{k-1}) / T, beta = exp(-2 pi f_c T)
  (f_c = inf: beta = 0, the raw differences). The motors' back-EMF compensation uses them.
- odometry: the encoders count from the start (model.sensors), so the start pose x0 is added:
  theta = theta0 + r0 / (2 b0) (phi_R - phi_L), s = s0 + r0 / 2 (phi_R + phi_L) + r0 (alpha -
  alpha0) (the axle's distance), X, Y by dead reckoning: each step's ds along the mean of the
  step's two headings. (Reading a start heading back from absolute wheel angles would scale it
  by the robot's true r b0 / (r0 b), a heading error at t = 0 on any robot not the nominal one.)
  omega and alpha_dot: the gyro's yaw and pitch rates; v = r0 ((w_R + w_L) / 2 + g_k).

The estimator starts from the run's initial state x0 (pose, tilt, wheel rates: the controller is
told where and how fast the robot starts), as a filter that has run long enough to settle there:
its tilt is x0's plus the steady bias error tau b. (Starting from one accelerometer sample, as
before 2026-12-22, read the figure eight's start acceleration as a tilt: -7.5 mrad on the
nominal robot at t = 0, a kick a real robot, whose filter runs before the controller engages,
does not get.)
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax.numpy as jnp

from twsbr_jax.backend import sin_cos
from twsbr_jax.model.hardware import HardwareData
from twsbr_jax.model.integrators import State
from twsbr_jax.model.sensors import SensorReadings


class EstimatorState(NamedTuple):
    """The estimator's memory (scalars per robot): tilt [rad]; the last encoder angles [rad];
    the low-passed wheel rates [rad/s]; the dead-reckoned position [m]; the last odometry
    distance [m] and heading [rad] (the dead reckoning's step)."""

    tilt: Any
    angle_right: Any
    angle_left: Any
    rate_right: Any
    rate_left: Any
    X: Any
    Y: Any
    s: Any
    theta: Any


class Estimate(NamedTuple):
    """What the controller sees: the estimated `State` and the encoders' low-passed wheel rates
    (right, left) [rad/s] (the motors' back-EMF compensation reads them)."""

    state: State
    wheel_rates: tuple


def odometry_geometry(hwc, hw: HardwareData, r, b, r_nominal, b_nominal):
    """The wheel radius and half track [m] the odometry computes with: the robot's own r, b as
    its calibration measured them, r (1 + odometry_radius_error), b (1 + odometry_track_error)
    (`hwc.calibrated_odometry`; `hw` the robot's hardware numbers), else the controller's
    nominal ones (on a robot unlike the nominal, the odometry then mis-scales every distance by
    r0 / r and every turn by r0 b / (r b0))."""
    if hwc.calibrated_odometry:
        return r * (1 + hw.odometry_radius_error), b * (1 + hw.odometry_track_error)
    return r_nominal, b_nominal


def init(x0: State, rates: tuple, tilt_error=0.0) -> EstimatorState:
    """The estimator before step 0: x0's pose, its tilt plus `tilt_error` [rad] (a settled
    filter's, `steady_tilt_error`), the encoders at zero (they count from the start) and wheel
    rates `rates`."""
    # A zero that is batched like x0 and carries its tangent (a select: NaN-safe, unlike 0 * x0.s),
    # so that a rollout's carry starts as it will be after one step: the encoder angles depend on
    # the robot and the gains from step 1 on, and a zeros_like start made JAX's batching and
    # differentiation of the scan process its body twice (docs/performance.md).
    zero = jnp.where(False, x0.s, 0.0)
    return EstimatorState(x0.alpha + tilt_error, zero, zero, rates[0], rates[1], x0.X, x0.Y, x0.s, x0.theta)


def update(est: EstimatorState, rd: SensorReadings, hw_nom: HardwareData, r0, b0, period: float, first,
           x0: State):
    """(new EstimatorState, Estimate) after the readings `rd` of one control step; `first`:
    whether this is step 0 (a bool scalar: the wheel rates have no previous sample yet);
    x0: the run's start state, whose pose the odometry adds to the encoders' counts since the
    start (an argument, not memory: it never changes)."""
    T = period
    a = hw_nom.tilt_filter_tau / (hw_nom.tilt_filter_tau + T)
    tilt_acc = jnp.arctan2(-rd.accel_x, rd.accel_z)
    tilt = a * (est.tilt + T * rd.gyro_pitch) + (1 - a) * tilt_acc

    beta = jnp.exp(-2 * math.pi * T * hw_nom.speed_filter_hz)  # inf Hz: exactly 0
    # Step 0 has no previous sample: the rates stay x0's.
    rate_r = jnp.where(first, est.rate_right, beta * est.rate_right + (1 - beta) * (rd.angle_right - est.angle_right) / T)
    rate_l = jnp.where(first, est.rate_left, beta * est.rate_left + (1 - beta) * (rd.angle_left - est.angle_left) / T)

    theta = x0.theta + r0 / (2 * b0) * (rd.angle_right - rd.angle_left)
    s = x0.s + r0 / 2 * (rd.angle_right + rd.angle_left) + r0 * (tilt - x0.alpha)
    heading = (theta + est.theta) / 2
    ds = s - est.s
    sin_h, cos_h = sin_cos(heading)
    X, Y = est.X + ds * cos_h, est.Y + ds * sin_h
    v = r0 * ((rate_r + rate_l) / 2 + rd.gyro_pitch)
    state = State(X=X, Y=Y, theta=theta, s=s, alpha=tilt, omega=rd.gyro_yaw, v=v, alpha_dot=rd.gyro_pitch)
    new = EstimatorState(tilt, rd.angle_right, rd.angle_left, rate_r, rate_l, X, Y, s, theta)
    return new, Estimate(state, (rate_r, rate_l))


def steady_tilt_error(tau: float, bias: float) -> float:
    """The complementary filter's steady tilt error [rad] for a gyro bias `bias` [rad/s]: tau b."""
    return tau * bias


def tilt_noise_std(tau: float, period: float, gyro_std: float, tilt_acc_std: float) -> float:
    """The std [rad] of the filter's tilt error at rest, for white gyro noise of std `gyro_std`
    [rad/s] and accelerometer-tilt noise of std `tilt_acc_std` [rad] per sample (the stationary
    variance of e_k = a e_{k-1} + a T n_g + (1 - a) n_acc)."""
    a = tau / (tau + period)
    return math.sqrt((a**2 * period**2 * gyro_std**2 + (1 - a) ** 2 * tilt_acc_std**2) / (1 - a**2))
