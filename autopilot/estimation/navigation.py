"""The state estimator from the vehicle's own sensors: the IMU, magnetometer and pressure (`ImuSample`,
from HIL_SENSOR), the DVL (`DvlSample`) and the GNSS receiver at the surface (`GnssSample`); samples,
autopilot.estimation.sim_samples, which the core makes of the sim link's messages. The simulator's truth is
ignored.

Two small filters, on Python floats (equations and every default's source: docs/estimator.md):

- attitude (autopilot.estimation.attitude): a Mahony complementary filter (explicit complementary filter on
SO(3))
  with gyro-bias integration. The accelerometer corrects roll and pitch, after the centripetal term
  omega x v is taken off (v from the DVL or the cruise speed); the magnetometer corrects only the heading,
  about the Earth vertical, so a magnetic disturbance cannot tilt the estimate. Rates are the gyro minus
  the bias.
- depth: a 3-state Kalman filter [depth, down velocity, accelerometer down bias], driven by the specific
  force rotated to NED plus g, corrected by the pressure depth (the port's lever arm taken off with the
  estimated attitude) and by the DVL's down velocity. Body heave w follows from the down velocity, the
  attitude and the surge (DVL, else its last value, else the cruise speed).

Same interface as ``GroundTruthEstimator`` (autopilot.estimation.estimators.Estimator): ``update(sample) ->
bool``, ``observation``, ``rejected``. A sample with a non-finite or out-of-range value it would use, an
absurd timestamp or a malformed DVL is counted in ``rejected`` and changes nothing. Deterministic: the state
is a pure function of the samples;
``get_state``/``set_state``/``reset`` save and restore all of it.
"""
from __future__ import annotations

import math
from typing import Mapping

from autopilot.estimation.attitude import (ALIGN_S, KI, KP_ACC, KP_ALIGN, KP_MAG, align, down_row, mahony_step,
                                quat_from_euler)
from autopilot.estimation.truth_estimator import Observation, euler_from_quaternion
from autopilot.estimation import depth_filter, sensor_health as sh
from autopilot.estimation.depth_filter import PressureZeroing
# The sensor fit's figures and their sources (the autopilot's own parameters):
# autopilot.estimation.sensor_fit.
from autopilot.estimation.sensor_fit import (ACCEL_BIAS_SIGMA, ACCEL_NOISE_DENSITY, ATMOSPHERE_PA, CRUISE_SPEED,
                                  DECLINATION_RAD, DVL_SIGMA_FLOOR, DVL_SIGMA_FRACTION, DVL_TAU, GATE_FLOOR_M,
                                  GATE_MIN_PORT_DEPTH, GATE_SIGMAS, GRAVITY, GYRO_SIGMA, MAG_SIGMA, ACCEL_SIGMA,
                                  PORT_LEVER_ARM, PRESSURE_NOISE_PA, PRESSURE_QUANTUM_PA, PRESSURE_SIGMA_PA,
                                  SEAWATER_DENSITY, ZERO_S, Settings)
from autopilot.estimation.gnss_fix import GAIN as GNSS_GAIN, GnssBlend
from autopilot.estimation.observation import USEC
from autopilot.estimation.sim_samples import DvlSample, GnssSample, ImuSample, WaterTrackSample
from autopilot.estimation.water_speed import WaterSpeed
from autopilot.estimation.wave_filter import WaveFilter, enabled_by_default as wave_filter_default


# --- filter tuning (the attitude gains are autopilot.estimation.attitude's) ------------------------------
# Vertical filter process noise: accelerometer white noise (PSD = density^2) on the down velocity, and a
# bias random walk of 1e-4 m/s^2/sqrt(s) (0.01 mg/sqrt(s): a MEMS accelerometer's bias instability of
# ~0.04 mg reached in tens of seconds).
ACCEL_PSD = ACCEL_NOISE_DENSITY ** 2
BIAS_PSD = 1e-4 ** 2
# Initial uncertainty: vertical velocity unknown within 0.5 m/s (half the cruise speed); the
# accelerometer bias within its turn-on figure (ACCEL_BIAS_SIGMA).
P0_VD = 0.5 ** 2
# Attitude uncertainty (rad) that the DVL's rotation to NED inherits: 0.5 deg, the tilt error budget.
ATTITUDE_SIGMA = math.radians(0.5)

# --- what the sensors can report (beyond it, a value is a fault, not a measurement) -------------------
ACCEL_RANGE = 16.0 * GRAVITY       # +-16 g, a MEMS IMU's widest range
GYRO_RANGE = math.radians(2000.0)  # +-2000 dps
MAG_RANGE = 16.0                   # gauss, a MEMS magnetometer's widest range
PRESSURE_RANGE_HPA = (300.0, 31000.0)  # 0.3 bar (no vacuum under water) .. 30 bar (a 300 m sensor)
DVL_RANGE = 10.0                   # m/s
MAX_GAP_US = USEC                  # a timestamp jumping further than 1 s is absurd at 10-1000 Hz



class SensorEstimator(PressureZeroing, Settings):
    """Attitude, rates, depth and body velocity from the IMU, DVL and GNSS samples. Parameters as keywords;
    each default and its source are the module constants above."""
    cruise_speed: float   # m/s: the surge prior without a DVL (the core keeps it at SPD_CRUISE)

    def __init__(self, *, lever_arm=PORT_LEVER_ARM, density: float = SEAWATER_DENSITY,
                 atmosphere_pa: float = ATMOSPHERE_PA, gravity: float = GRAVITY,
                 cruise_speed: float = CRUISE_SPEED, declination: float = DECLINATION_RAD,
                 kp_acc: float = KP_ACC, kp_mag: float = KP_MAG, ki: float = KI,
                 kp_align: float = KP_ALIGN, align_s: float = ALIGN_S,
                 pressure_sigma_pa: float = PRESSURE_SIGMA_PA, accel_psd: float = ACCEL_PSD,
                 bias_psd: float = BIAS_PSD, accel_bias_sigma: float = ACCEL_BIAS_SIGMA,
                 dvl_sigma_floor: float = DVL_SIGMA_FLOOR, dvl_sigma_fraction: float = DVL_SIGMA_FRACTION,
                 initial_attitude: tuple[float, ...] | None = None, zero_s: float = ZERO_S,
                 pressure_noise_pa: float = PRESSURE_NOISE_PA,
                 pressure_quantum_pa: float = PRESSURE_QUANTUM_PA, gyro_sigma: float = GYRO_SIGMA,
                 accel_sigma: float = ACCEL_SIGMA,
                 mag_sigma: float = MAG_SIGMA, gate_sigmas: float = GATE_SIGMAS, start_depth: float | None = None,
                 gnss_gain: float = GNSS_GAIN, wave_filter: bool | None = None):
        values = dict(density=density, atmosphere_pa=atmosphere_pa, gravity=gravity, cruise_speed=cruise_speed,
                      declination=declination, kp_acc=kp_acc, kp_mag=kp_mag, ki=ki, kp_align=kp_align,
                      align_s=align_s, pressure_sigma_pa=pressure_sigma_pa, accel_psd=accel_psd,
                      bias_psd=bias_psd, accel_bias_sigma=accel_bias_sigma, dvl_sigma_floor=dvl_sigma_floor,
                      dvl_sigma_fraction=dvl_sigma_fraction, zero_s=zero_s, pressure_noise_pa=pressure_noise_pa,
                      pressure_quantum_pa=pressure_quantum_pa,
                      gyro_sigma=gyro_sigma, accel_sigma=accel_sigma, mag_sigma=mag_sigma, gate_sigmas=gate_sigmas,
                      gnss_gain=gnss_gain)
        for name, v in values.items():
            v = float(v)
            positive = name in ("density", "gravity", "pressure_sigma_pa")
            if not math.isfinite(v) or (v <= 0.0 if positive else (v < 0.0 and name != "declination")):
                raise ValueError(f"SensorEstimator: {name} = {v} refused")
            setattr(self, name, v)
        self.lever_arm = tuple(float(c) for c in lever_arm)
        if len(self.lever_arm) != 3 or not all(map(math.isfinite, self.lever_arm)):
            raise ValueError(f"SensorEstimator: lever_arm = {lever_arm} refused: 3 finite numbers")
        if initial_attitude is not None:
            initial_attitude = tuple(float(a) for a in initial_attitude)
            if len(initial_attitude) != 3 or not all(map(math.isfinite, initial_attitude)):
                raise ValueError(f"SensorEstimator: initial_attitude = {initial_attitude} refused")
        self.initial_attitude = initial_attitude
        if start_depth is not None and not (math.isfinite(start_depth) and start_depth >= 0.0):
            raise ValueError(f"SensorEstimator: start_depth = {start_depth} refused: a depth >= 0")
        self.start_depth = None if start_depth is None else float(start_depth)
        # A live sensor changes at (almost) every sample when its noise is at least its output step.
        noisy_p = self.pressure_noise_pa > 0.0 and self.pressure_noise_pa >= self.pressure_quantum_pa
        self.health = sh.SensorHealth({sh.PRESSURE: noisy_p,
                                       sh.GYRO: self.gyro_sigma > 0.0, sh.ACCEL: self.accel_sigma > 0.0,
                                       sh.MAG: self.mag_sigma > 0.0})
        self._rho_g = self.density * self.gravity
        # None: autopilot.estimation.wave_filter.DEFAULT_ENABLED (off: docs/controllers.md "Wave filter" says
        # why)
        self.wave_filter = wave_filter_default() if wave_filter is None else bool(wave_filter)
        self.waves = WaveFilter(self.wave_filter)   # when enabled, acts only while it sees waves
        self.water = WaterSpeed()                   # the water track: the speed through the water
        self.reset()

    _PARAM_NAMES = ("lever_arm", "density", "atmosphere_pa", "gravity", "cruise_speed", "declination", "kp_acc",
                    "kp_mag", "ki", "kp_align", "align_s", "pressure_sigma_pa", "accel_psd", "bias_psd",
                    "accel_bias_sigma", "dvl_sigma_floor", "dvl_sigma_fraction", "initial_attitude", "zero_s",
                    "pressure_noise_pa", "pressure_quantum_pa", "gyro_sigma", "accel_sigma", "mag_sigma", "gate_sigmas",
                    "start_depth", "gnss_gain", "wave_filter")

    def params(self) -> dict:
        """The keyword arguments that rebuild this estimator (JSON-ready: lists, floats, None): what a run
        record keeps, so a replay runs the same filter whatever the defaults have become since."""
        out = {name: getattr(self, name) for name in self._PARAM_NAMES}
        out["lever_arm"] = list(self.lever_arm)
        if self.initial_attitude is not None:
            out["initial_attitude"] = list(self.initial_attitude)
        return out

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the state before the first message."""
        self.observation: Observation | None = None
        self.rejected = 0
        self._t: int | None = None          # time_usec of the last accepted HIL_SENSOR
        self._t0: int | None = None         # first accepted one: the alignment clock
        self._gap_t: int | None = None      # a refused jump's time: the stream may have moved on for real
        self._quat = None if self.initial_attitude is None else quat_from_euler(*self.initial_attitude)
        self._bias = (0.0, 0.0, 0.0)
        self._gyro = (0.0, 0.0, 0.0)        # last gyro sample (fields repeat between samples)
        self._acc: tuple[float, float, float] | None = None  # last accelerometer sample
        self._kf: list[float] | None = None  # [depth, down velocity, accel bias]
        self._P: tuple | None = None       # covariance: p00 p01 p02 p11 p12 p22
        self._dvl: tuple[float, float, int] | None = None   # smoothed DVL surge, sway; its time_usec
        self._dvl_pending: tuple[float, float, float, float, int] | None = None  # vx, vy, vz, variance, time
        self._ne = (0.0, 0.0)               # dead-reckoned north, east (pulled to the GNSS fixes)
        self._gnss = GnssBlend(self.gnss_gain)   # the horizontal position's fixes at the surface
        # Surface zeroing: (first sample's time_usec, sum of samples in Pa, count); None once decided.
        self._zeroing: tuple[int | None, float, int] | None = (None, 0.0, 0) if self.zero_s > 0.0 else None
        self._p_ref = self.atmosphere_pa    # the pressure taken as the surface's
        self._gated_us: int | None = None   # the first of the pressure readings the gate refuses in a row
        self.health.reset()
        self.waves.reset()
        self.water.reset()

    _STATE_KEYS = ("observation", "rejected", "_t", "_t0", "_gap_t", "_quat", "_bias", "_gyro", "_acc", "_kf", "_P",
                   "_dvl", "_dvl_pending", "_ne", "_zeroing", "_p_ref", "_gated_us")

    def get_state(self) -> dict:
        """Everything that changes with the messages, as plain values (copies)."""
        state = {**{k: getattr(self, k) for k in self._STATE_KEYS}, "_gnss": self._gnss.get_state()}
        state["_kf"] = None if self._kf is None else list(self._kf)
        state["health"] = self.health.get_state()
        state["waves"] = self.waves.get_state()
        state["water"] = self.water.get_state()
        return state

    def set_state(self, state: Mapping) -> None:
        missing = set(self._STATE_KEYS) - set(state)
        if missing:
            raise ValueError(f"SensorEstimator.set_state: missing {sorted(missing)}")
        for k in self._STATE_KEYS:
            setattr(self, k, state[k])
        self._kf = None if state["_kf"] is None else list(state["_kf"])
        if "health" in state:
            self.health.set_state(state["health"])
        if "waves" in state:
            self.waves.set_state(state["waves"])
        self.water.set_state(state.get("water"))
        self._gnss.set_state(state.get("_gnss", (None, None, 0)))

    # ------------------------------------------------------------------ input
    def update(self, sample) -> bool:
        """Take one sample (autopilot.estimation.sim_samples); True if the observation changed (on an accepted
        `ImuSample`, the frame's tick)."""
        if isinstance(sample, ImuSample):
            return self._on_sensor(sample)
        if isinstance(sample, DvlSample):
            self._on_dvl(sample)
        elif isinstance(sample, WaterTrackSample) and not self.water.update(sample):
            self.rejected += 1
        elif isinstance(sample, GnssSample) and not self._gnss.on_gps(sample, *self._ne):
            self.rejected += 1
        return False  # the simulator's truth and everything else: not ours

    def _on_dvl(self, sample: DvlSample) -> None:
        vx, vy, vz = sample.velocity
        t = sample.time_usec
        if not sample.body_frame:
            self.rejected += 1
            return
        if sample.quality < 1:
            self.health.good(sh.DVL, t, None)   # no bottom lock: the DVL is there and says so
            return
        if sample.quality > 100 or not self.health.screen(sh.DVL, t, (vx, vy, vz), DVL_RANGE):
            self.rejected += 1
            return
        var = sample.variance
        if not (math.isfinite(var) and var > 0.0):
            # The absolute and proportional parts are independent: their variances add.
            var = self.dvl_sigma_floor ** 2 + self.dvl_sigma_fraction ** 2 * (vx * vx + vy * vy + vz * vz)
        # Applied at the next HIL_SENSOR (the frame's tick), once the filters stand at the frame's time.
        self._dvl_pending = (vx, vy, vz, var, t)

    def _on_sensor(self, sample: ImuSample) -> bool:
        t, acc, gyr, mag, pressure = sample
        has_acc, has_gyr = acc is not None, gyr is not None
        has_mag, has_p = mag is not None, pressure is not None
        if self._t is not None and t == self._t:
            return False  # the SITL re-sent the frame: nothing new
        if self._t is not None:
            if t < self._t or t - self._t > MAX_GAP_US:
                # Refused; but if the next frame follows on from this one, the stream really moved
                # (a paused or restarted simulator): start again from there with the attitude kept.
                follows = self._gap_t is not None and 0 < t - self._gap_t <= MAX_GAP_US
                self._gap_t = t
                if not follows:
                    self.rejected += 1
                    return False
                self._t, self._t0, self._gap_t = None, None, None
                self._kf = self._P = None
                self._dvl_pending = None
        # A bad field drops that sensor's reading, not the frame (sensor_health): the rest is used.
        health = self.health
        has_acc = has_acc and health.screen(sh.ACCEL, t, acc, ACCEL_RANGE)
        has_gyr = has_gyr and health.screen(sh.GYRO, t, gyr, GYRO_RANGE)
        has_mag = has_mag and health.screen(sh.MAG, t, mag, MAG_RANGE, nonzero=True)
        lo, hi = PRESSURE_RANGE_HPA
        has_p = pressure is not None and health.screen(sh.PRESSURE, t, (pressure - (lo + hi) / 2,), (hi - lo) / 2)
        dt = 0.0 if self._t is None else (t - self._t) / USEC
        if self._quat is None:
            if not has_acc:
                return False  # no attitude to start from yet
            self._quat = align(acc, mag if has_mag else None, self.declination)
        if self._t0 is None:
            self._t0 = t
        self._gap_t = None
        if has_gyr and gyr is not None:     # (has_gyr says it; mypy needs the check)
            gyr_prev, self._gyro = (self._gyro if dt > 0.0 else gyr), gyr
        else:
            gyr_prev = self._gyro
        if has_acc:
            self._acc = acc
        u, v = self._dvl[:2] if self._dvl is not None else (self.cruise_speed, 0.0)
        self._attitude_step(dt, t, gyr_prev, acc if has_acc else None, mag if has_mag else None, u, v)
        if has_p and pressure is not None and self._zeroing is not None:
            self._zero(t, pressure * 100.0)
        self._vertical_step(t, dt, self._acc, pressure if has_p else None)
        self._t = t
        self.health.update(t)
        return self._publish(t)

    # ------------------------------------------------------------------ attitude (Mahony)
    def _attitude_step(self, dt, t, gyr_prev, acc, mag, u, v):
        aligning = (t - self._t0) / USEC < self.align_s
        kp_acc = self.kp_align if aligning else self.kp_acc
        kp_mag = self.kp_align if aligning else self.kp_mag
        w = self.observation.w if self.observation is not None else 0.0   # heave from the last estimate
        self._quat, self._bias = mahony_step(self._quat, self._bias, self._gyro, gyr_prev, acc, mag, u, v, w,
                                             dt, kp_acc, kp_mag, self.ki, not aligning, self.gravity,
                                             self.declination)

    # ------------------------------------------------------------------ depth (Kalman)
    def _vertical_step(self, t, dt, acc, pressure):
        if self._kf is None:
            if pressure is None:
                return
            self._kf = [self._pressure_depth(pressure), 0.0, 0.0]
            r = (self.pressure_sigma_pa / self._rho_g) ** 2
            self._P = (r, 0.0, 0.0, P0_VD, 0.0, self.accel_bias_sigma ** 2)  # p00 p01 p02 p11 p12 p22
            self._apply_dvl()
            return
        if dt > 0.0 and acc is not None:
            # Down acceleration = down row of R . f + g (the IMU's held sample between its samples).
            dx_, dy_, dz_ = down_row(self._quat)
            a = dx_ * acc[0] + dy_ * acc[1] + dz_ * acc[2] + self.gravity
            self._predict(dt, a)
        if pressure is not None:
            z, r = self._pressure_depth(pressure), (self.pressure_sigma_pa / self._rho_g) ** 2
            if self._gate(t, pressure, z, r):
                self._measure(0, z, r)
        self._apply_dvl()

    def _gate(self, t, pressure_hpa, z, r) -> bool:
        """The innovation gate: True to fuse the reading. Refused for GATE_S in a row, the sensor is
        inconsistent (sensor_health) and the depth restarts from the reading, as ArduPilot's EKF resets
        its height to the barometer after a timeout: an estimate kept away from its only depth sensor
        would drift on the accelerometer alone."""
        port_depth = (pressure_hpa * 100.0 - self._p_ref) / self._rho_g
        kf, cov = self._kf, self._P
        assert kf is not None and cov is not None     # the depth filter has started (_vertical_step)
        s = cov[0] + r
        aligning = (t - self._t0) / USEC < self.align_s     # the attitude, hence the prediction, not trusted
        if (not self.gate_sigmas or aligning or port_depth < GATE_MIN_PORT_DEPTH
                or (z - kf[0]) ** 2 <= max(self.gate_sigmas ** 2 * s, GATE_FLOOR_M ** 2)):
            self._gated_us = None
            return True
        self.health.dropped[sh.PRESSURE] += 1
        if self._gated_us is None:
            self._gated_us = t
        elif t - self._gated_us >= sh.GATE_S * USEC:
            self.health.bad(sh.PRESSURE, t, "inconsistent")
            self._gated_us = None
            kf[0] = z
            p00, p01, p02, p11, p12, p22 = cov
            self._P = (r, 0.0, 0.0, p11, p12, p22)
        return False

    def _pressure_depth(self, pressure_hpa):
        """Depth of the body origin: the port's pressure depth minus the port's depth below the origin
        (R l)_down."""
        port_depth = (pressure_hpa * 100.0 - self._p_ref) / self._rho_g
        dx_, dy_, dz_ = down_row(self._quat)
        lx, ly, lz = self.lever_arm
        return port_depth - (dx_ * lx + dy_ * ly + dz_ * lz)

    def _predict(self, dt, a):
        assert self._kf is not None and self._P is not None     # the depth filter has started
        self._kf, self._P = depth_filter.predict(self._kf, self._P, dt, a, self.accel_psd, self.bias_psd)

    def _measure(self, i, z, r):
        assert self._kf is not None and self._P is not None     # the depth filter has started
        self._kf, self._P = depth_filter.measure(self._kf, self._P, i, z, r)

    def _apply_dvl(self):
        if self._dvl_pending is None or self._kf is None:
            return
        vx, vy, vz, var, t = self._dvl_pending
        self._dvl_pending = None
        if self._dvl is None:
            self._dvl = (vx, vy, t)
        else:
            # Surge and sway through a first-order low-pass (DVL_TAU): their 1 % noise (10 mm/s at cruise)
            # is the largest error of a single sample, and the propeller changes u far more slowly.
            u, v, t_last = self._dvl
            gap = max(0.0, (t - t_last) / USEC)
            a = gap / (DVL_TAU + gap)
            self._dvl = (u + a * (vx - u), v + a * (vy - v), t)
        dx_, dy_, dz_ = down_row(self._quat)
        down = dx_ * vx + dy_ * vy + dz_ * vz
        # The rotation to NED carries the attitude error: |v| sigma_att adds to the DVL's own noise.
        att = ATTITUDE_SIGMA * math.sqrt(vx * vx + vy * vy + vz * vz)
        self._measure(1, down, var + att * att)

    # ------------------------------------------------------------------ output
    def _publish(self, t: int) -> bool:
        q = self._quat
        if self._kf is None or q is None:      # (q is None only before the depth filter starts)
            return False
        dx_, dy_, dz_ = down_row(q)
        u, v = self._dvl[:2] if self._dvl is not None else (self.cruise_speed, 0.0)
        # v_down = R31 u + R32 v + R33 w, solved for w (R33 = cos(phi) cos(theta), kept away from 0).
        r33 = dz_ if abs(dz_) > 0.1 else math.copysign(0.1, dz_)
        w = (self._kf[1] - dx_ * u - dy_ * v) / r33
        roll, pitch, yaw = euler_from_quaternion(*q)
        gx, gy, gz = self._gyro
        bx, by, bz = self._bias
        dt = 0.0 if self.observation is None else (t - self.observation.time_usec) / USEC
        if 0.0 < dt <= MAX_GAP_US / USEC:
            # Dead reckoning of the horizontal position (drifts: there is no position fix under water).
            qw, qx, qy, qz = q
            vn = (1 - 2 * (qy * qy + qz * qz)) * u + 2 * (qx * qy - qw * qz) * v + 2 * (qx * qz + qw * qy) * w
            ve = 2 * (qx * qy + qw * qz) * u + (1 - 2 * (qx * qx + qz * qz)) * v + 2 * (qy * qz - qw * qx) * w
            self._ne = (self._ne[0] + vn * dt, self._ne[1] + ve * dt)
        self._ne = self._gnss.correct(*self._ne)   # a fix at this frame (at the surface), if one came
        # The depth laws' inputs without the waves' frequencies while waves are seen, else as they are.
        depth, w, pitch, q_rate = self.waves.step(t, (self._kf[0], w, pitch, gy - by))
        self.observation = Observation(t, self._ne[0], self._ne[1], depth, roll, pitch, yaw,
                                       u, v, w, gx - bx, q_rate, gz - bz, q, *self._gnss.geodetic(*self._ne),
                                       self.water.speed(t))
        return True
