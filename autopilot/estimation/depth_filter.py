"""The sensor estimator's depth channel (autopilot.estimation.navigation; equations: docs/estimator.md).

The pressure reference's zeroing (`PressureZeroing`, a part of SensorEstimator, which holds its state): the
mean of the first `zero_s` seconds of readings at the surface, or for a start under water the reading minus
the known start depth's head of water (a STATUSTEXT says when it cannot be zeroed).

The vertical Kalman filter: the state [depth, down velocity, accelerometer down bias] as a list, its covariance P as
its six upper entries (p00 p01 p02 p11 p12 p22, P symmetric), multiplied out by hand: this is the filter's
inner loop. Plain functions of floats."""
from __future__ import annotations

from autopilot.estimation import sensor_health as sh
from autopilot.estimation.attitude import down_row
from autopilot.estimation.observation import USEC
from autopilot.estimation.sensor_fit import ZERO_MAX_DEPTH


def predict(kf: list[float], P: tuple, dt: float, a: float, accel_psd: float, bias_psd: float):
    """(state, P) after dt seconds driven by the down acceleration a (white acceleration noise of PSD
    accel_psd integrated over dt, the bias a random walk of PSD bias_psd)."""
    d, vd, b = kf
    acc = a - b
    kf = [d + vd * dt + 0.5 * acc * dt * dt, vd + acc * dt, b]
    # P' = F P F^T + Q, F = [[1, dt, h], [0, 1, -dt], [0, 0, 1]], h = -dt^2/2.
    p00, p01, p02, p11, p12, p22 = P
    h = -0.5 * dt * dt
    r00 = p00 + dt * p01 + h * p02
    r01 = p01 + dt * p11 + h * p12
    r02 = p02 + dt * p12 + h * p22
    r11 = p11 - dt * p12
    r12 = p12 - dt * p22
    qa = accel_psd
    return kf, (r00 + dt * r01 + h * r02 + qa * dt ** 3 / 3.0, r01 - dt * r02 + qa * dt * dt / 2.0, r02,
                r11 - dt * r12 + qa * dt, r12, p22 + bias_psd * dt)


def measure(x: list[float], P: tuple, i: int, z: float, r: float):
    """(state, P) after a scalar measurement z of state i (0 depth, 1 down velocity) with variance r."""
    p00, p01, p02, p11, p12, p22 = P
    c0, c1, c2 = (p00, p01, p02) if i == 0 else (p01, p11, p12)  # column i of P
    s = (c0 if i == 0 else c1) + r
    innov = (z - x[i]) / s
    # P - c c^T / s: symmetric by construction.
    return ([x[0] + c0 * innov, x[1] + c1 * innov, x[2] + c2 * innov],
            (p00 - c0 * c0 / s, p01 - c0 * c1 / s, p02 - c0 * c2 / s, p11 - c1 * c1 / s,
             p12 - c1 * c2 / s, p22 - c2 * c2 / s))


class PressureZeroing:
    """The zeroing steps of SensorEstimator, which holds their state (`_zeroing`, `_p_ref`) and settings."""

    # What SensorEstimator holds for them (set in its __init__ and reset).
    _zeroing: tuple | None
    _p_ref: float
    _rho_g: float
    _quat: tuple | None
    atmosphere_pa: float
    zero_s: float
    pressure_sigma_pa: float
    lever_arm: tuple
    start_depth: float | None
    health: sh.SensorHealth

    def _zero(self, t: int, pressure_pa: float) -> None:
        """One pressure sample of the zeroing window: the reference is the running mean until the window
        ends (then it stays); a first sample from under water ends it at once with the nominal reference."""
        assert self._zeroing is not None    # called while zeroing only
        t_first, total, n = self._zeroing
        if t_first is None:
            if (pressure_pa - self.atmosphere_pa) / self._rho_g > ZERO_MAX_DEPTH:
                self._zeroing = None        # started under water: no surface to zero against
                self._start_under_water(pressure_pa)
                return
            t_first = t
        if t - t_first >= self.zero_s * USEC or (n and pressure_pa - total / n > 3.0 * self.pressure_sigma_pa):
            # Window over, or the port is getting wet (a dive from the surface starts at once): the
            # reference stays the mean of the samples before.
            self._zeroing = None
            return
        total, n = total + pressure_pa, n + 1
        self._zeroing, self._p_ref = (t_first, total, n), total / n

    def _start_under_water(self, pressure_pa: float) -> None:
        """A known start depth (`start_depth`, the launcher's) gives the reference: the reading minus the
        port's known head of water. Without one the nominal atmosphere stays and the sensor's offset with
        it: said, with the depth the reading gives, so an operator can compare it with the real one."""
        dx_, dy_, dz_ = down_row(self._quat)
        lx, ly, lz = self.lever_arm
        port = dx_ * lx + dy_ * ly + dz_ * lz
        if self.start_depth is not None:
            self._p_ref = pressure_pa - self._rho_g * (self.start_depth + port)
            self.health.texts.append((sh.NOTICE, f"depth zeroed on the start depth {self.start_depth:g} m"))
            return
        depth = (pressure_pa - self._p_ref) / self._rho_g - port
        self.health.texts.append((sh.WARNING, f"under water at start ({depth:.2f} m): offset not zeroed"))
