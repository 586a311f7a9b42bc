"""Sensor models: what TAIPAN's pressure sensor, IMU, magnetometer, thermometer and DVL would report.

`SensorSuite(config, seed)` is called once per frame with the frame's time and the truth it needs and
returns a `SensorSample`: the latest sample of every sensor and which sensors produced a new one at this
frame. It knows nothing of MAVLink; the bit masks it reports follow HIL_SENSOR's `fields_updated` layout
(docs/mavlink.md "Sim link") only so the process need not translate them.

Sensor files (taipan_sitl/sensors/*.toml) load through taipan_sitl.sensing.sensor_files (`load_sensors`, all
or nothing, `SensorError` naming ``section.key``). docs/sensors.md gives the equations and the sources.

Determinism: every sensor draws from its own PCG64 stream, spawned from `np.random.SeedSequence(seed)`
in a fixed order, and consumes a fixed number of draws per sample whatever the truth (a DVL dropout still
draws its velocity noise). So the same seed gives the same numbers bit for bit, and changing one
sensor's rate or noise leaves every other sensor's numbers unchanged. Noise is drawn in blocks and kept
as Python floats: the per-frame work is scalar arithmetic on floats.
"""
from __future__ import annotations

import math
from fractions import Fraction
from typing import NamedTuple

import numpy as np

from taipan_sitl.sensing.gnss import Gnss

# Sensor files load and validate in taipan_sitl.sensing.sensor_files; its names are importable from here too.
from taipan_sitl.sensing.sensor_files import (DEFAULT_SENSORS, SCHEMA, SENSOR_DIR, SensorConfig, SensorError,
                                      list_sensor_files, load_sensors, parse_sensors, sensors_path)
from taipan_sitl.sensing.time_units import USEC

# HIL_SENSOR fields_updated bits (docs/mavlink.md "Sim link"), as plain integers.
ACCEL_BITS = 0x007          # xacc, yacc, zacc
GYRO_BITS = 0x038           # xgyro, ygyro, zgyro
MAG_BITS = 0x1C0            # xmag, ymag, zmag
PRESSURE_BITS = 0x200 | 0x800   # abs_pressure and pressure_alt: one sensor, one sample
TEMPERATURE_BITS = 0x1000

# The order streams are spawned in: fixed forever, so adding a sensor at the end changes no other stream.
STREAMS = ("pressure", "gyro", "accel", "mag", "temperature", "dvl_noise", "dvl_dropout", "gnss", "water_track")
BLOCK_SAMPLES = 1024        # samples of noise drawn at once per stream

__all__ = ["DEFAULT_SENSORS", "SCHEMA", "SENSOR_DIR", "SensorConfig", "SensorError", "list_sensor_files",
           "load_sensors", "parse_sensors", "sensors_path", "SensorSample", "SensorSuite", "STREAMS",
           "BLOCK_SAMPLES", "USEC", "ACCEL_BITS", "GYRO_BITS", "MAG_BITS", "PRESSURE_BITS", "TEMPERATURE_BITS"]


class SensorSample(NamedTuple):
    """The latest sample of every sensor at one frame (SI units, body FRD axes; magnetic field in gauss).

    `updated` has the HIL_SENSOR fields_updated bits of the sensors that sampled at this frame; the
    others repeat their last sample. The DVL is not in HIL_SENSOR: `dvl_updated` says it sampled,
    `dvl_valid` that it had bottom lock (else its velocity is NaN); with a water track (`wt_*`, only in
    a suite with one) the same ping measured the velocity relative to the water, valid or NaN."""
    time_usec: int
    updated: int
    accel: tuple            # specific force, m/s^2
    gyro: tuple             # body rates, rad/s
    mag: tuple              # field in body axes, gauss
    pressure_pa: float      # absolute pressure at the port
    pressure_depth: float   # (pressure - atmosphere) / (rho g): the port's depth as the sensor says, m
    temperature_c: float    # NaN when the thermometer is disabled
    dvl_updated: bool
    dvl_valid: bool
    dvl_velocity: tuple     # velocity over the ground, body axes, m/s; NaN without lock
    dvl_sigma: float        # per-axis standard deviation of this sample's noise, m/s
    wt_valid: bool = False  # the water track had an echo from the water (depth, no dropout)
    wt_velocity: tuple = (math.nan, math.nan, math.nan)   # velocity through the water, body axes, m/s
    wt_sigma: float = math.nan


def _draws(seed: np.random.SeedSequence, per_sample: int, uniform: bool = False):
    """One sensor's noise: an endless iterator of per-sample lists of `per_sample` standard normal (or
    uniform [0, 1)) draws, drawn BLOCK_SAMPLES samples at a time; next() on it is the cheap path."""
    gen = np.random.Generator(np.random.PCG64(seed))
    shape = (BLOCK_SAMPLES, per_sample)
    while True:
        yield from (gen.random(shape) if uniform else gen.standard_normal(shape)).tolist()


def _turn_on(seed: np.random.SeedSequence, n: int) -> list[float]:
    """Draws made once (turn-on biases), from a stream of their own spawned from the sensor's."""
    return np.random.Generator(np.random.PCG64(seed)).standard_normal(n).tolist()


class _Clock:
    """A sample clock on the integer time: tick k = floor(t * rate / 1e6), exact in integers (no drift).

    A sensor samples at the first frame of each new tick. `next_us`, the first time of the next tick,
    makes a frame with nothing due one comparison; `steps` is the sample periods elapsed at this frame
    (0: nothing new; the first sample counts 1). SensorSuite.sample advances the clocks (inline: it is
    the per-frame path), and sensors of the same rate share one clock."""

    __slots__ = ("rate_hz", "num", "den", "last", "next_us", "steps")

    def __init__(self, rate_hz: float):
        rate = Fraction(rate_hz).limit_denominator(1_000_000)
        self.rate_hz = rate_hz
        self.num, self.den = rate.numerator, rate.denominator * USEC
        self.last: int | None = None
        self.next_us = -(1 << 62)       # the first frame always samples
        self.steps = 0


class SensorSuite:
    """Every sensor of one vehicle, sampled on its own clock. See the module docstring and docs/sensors.md."""

    def __init__(self, config: SensorConfig, seed: int, surface: bool = True):
        """`surface`: the world has a free surface at z = 0 (Environment.surface), so a port above it reads
        the atmosphere; without one the water goes on above z = 0 (the paper's always-submerged world) and
        the pressure stays hydrostatic there."""
        p = config.params
        self._surface = surface
        self.config = config
        env = p["environment"]
        self._rho_g = env["water_density"] * env["gravity"]
        self._atm = env["atmosphere_pa"]
        self._mag_ned = env["mag_ned_gauss"]
        self._water_t = env["water_temperature_c"]
        self._seabed = env["seabed_depth"]
        clocks: dict[float, _Clock] = {}

        def clock(rate_hz: float) -> _Clock:
            return clocks.setdefault(rate_hz, _Clock(rate_hz))

        seeds = np.random.SeedSequence(seed).spawn(len(STREAMS))
        st = dict(zip(STREAMS, seeds))

        pr = p["pressure"]
        self._p_clock = clock(pr["rate_hz"])
        p_noise, p_bias = st["pressure"].spawn(2)
        self._p_draws = _draws(p_noise, 1)
        self._p_lever = pr["port_lever_arm"]
        self._p_noise = pr["noise_std"]
        self._p_bias = pr["bias"] + pr["bias_sigma"] * _turn_on(p_bias, 1)[0]
        self._p_quantum = pr["quantum"]
        # Noiseless sensors return the truth itself, not truth + 0.0 (which turns -0.0 into 0.0).
        self._p_exact = self._p_noise == 0.0 and self._p_bias == 0.0 and self._p_quantum == 0.0

        g = p["gyro"]
        self._g_clock = clock(g["rate_hz"])
        # Kalibr's discrete IMU model: white sigma_d = density * sqrt(rate); random-walk step
        # sigma_b * sqrt(dt) per sample period elapsed.
        self._g_sigma = g["noise_density"] * math.sqrt(g["rate_hz"])
        self._g_walk = g["bias_random_walk"] / math.sqrt(g["rate_hz"])
        g_noise, g_bias = st["gyro"].spawn(2)
        self._g_draws = _draws(g_noise, 6)
        self._g_bias = [b + g["bias_sigma"] * n for b, n in zip(g["bias"], _turn_on(g_bias, 3))]
        self._g_exact = self._g_sigma == 0.0 and self._g_walk == 0.0 and not any(self._g_bias)

        a = p["accel"]
        self._a_clock = clock(a["rate_hz"])
        self._a_sigma = a["noise_density"] * math.sqrt(a["rate_hz"])
        a_noise, a_bias = st["accel"].spawn(2)
        self._a_draws = _draws(a_noise, 3)
        self._a_bias = tuple(b + a["bias_sigma"] * n for b, n in zip(a["bias"], _turn_on(a_bias, 3)))
        self._a_exact = self._a_sigma == 0.0 and not any(self._a_bias)

        m = p["mag"]
        self._m_clock = clock(m["rate_hz"])
        self._m_sigma = m["noise_std"]
        self._m_draws = _draws(st["mag"], 3)

        t = p["temperature"]
        self._t_enabled = t["enabled"]
        self._t_clock = clock(t["rate_hz"])
        self._t_sigma = t["noise_std"]
        self._t_draws = _draws(st["temperature"], 1)

        d = p["dvl"]
        self._d_clock = clock(d["rate_hz"])
        self._d_abs, self._d_prop = d["noise_abs"], d["noise_prop"]
        self._d_min_alt, self._d_max_alt = d["min_altitude"], d["max_altitude"]
        self._d_min_depth = d["min_depth"]
        self._d_dropout = d["dropout_probability"]
        self._d_draws = _draws(st["dvl_noise"], 3)
        self._d_drop_draws = _draws(st["dvl_dropout"], 1, uniform=True)
        # The water track (an optional [water_track]): its own streams, 3 normal noise draws and a uniform
        # dropout draw per ping, so the bottom track's numbers are those of a DVL without one.
        self.water_track = "water_track" in p
        if self.water_track:
            wt = p["water_track"]
            self._w_abs, self._w_prop, self._w_dropout = wt["noise_abs"], wt["noise_prop"], wt["dropout_probability"]
            w_noise, w_drop = st["water_track"].spawn(2)
            self._w_draws, self._w_drop_draws = _draws(w_noise, 3), _draws(w_drop, 1, uniform=True)

        # The GNSS receiver (taipan_sitl.sensing.gnss), if the suite has one; sampled by the process, on the
        # truth.
        self.gnss = Gnss(p["gnss"], st["gnss"]) if "gnss" in p else None

        self._clocks = tuple(clocks.values())
        nan3 = (math.nan, math.nan, math.nan)
        self._accel = self._gyro = self._mag = self._dvl_v = nan3
        self._pressure = self._pressure_depth = self._temp = math.nan
        self._dvl_valid, self._dvl_sigma = False, math.nan
        self._wt: tuple = (False, nan3, math.nan)

    @property
    def biases(self) -> dict:
        """The biases now (SI; the gyro's walks): for tests and logging, not for the autopilot."""
        return {"pressure": self._p_bias, "gyro": tuple(self._g_bias), "accel": self._a_bias}

    def sample(self, time_usec: int, quat, rates, specific_force, depth: float, velocity,
               altitude: float | None = None, water=None, water_velocity=None) -> SensorSample:
        """The sensors at frame time `time_usec` (integer us, non-decreasing).

        quat: (w, x, y, z) body -> NED; rates: (p, q, r) rad/s; specific_force: body m/s^2 (level at
        rest (0, 0, -g)); depth: depth of the body origin the lever arms start from (m, down);
        velocity: body velocity over the ground (m/s); altitude above the seabed (m), or None for
        environment.seabed_depth - depth; water: None in still water, else (taipan_sitl.dynamics.waves.Water,
        north, east of the origin), whose waves add their dynamic pressure at the port; water_velocity: the
        body velocity through the water (m/s; the water track's truth; None: velocity). Pass tuples or
        lists of floats: numpy scalars are slower."""
        updated = 0
        for c in self._clocks:
            if time_usec >= c.next_us:
                k = time_usec * c.num // c.den
                c.steps = 1 if c.last is None else k - c.last
                c.last = k
                c.next_us = -((-(k + 1) * c.den) // c.num)       # ceil((k + 1) / rate), in us
            else:
                c.steps = 0

        if self._a_clock.steps:
            if self._a_exact:
                self._accel = tuple(specific_force)
            else:
                n0, n1, n2 = next(self._a_draws)
                s, b = self._a_sigma, self._a_bias
                fx, fy, fz = specific_force
                self._accel = (fx + b[0] + s * n0, fy + b[1] + s * n1, fz + b[2] + s * n2)
            updated |= ACCEL_BITS

        steps = self._g_clock.steps
        if steps:
            if self._g_exact:
                self._gyro = tuple(rates)
            else:
                n0, n1, n2, w0, w1, w2 = next(self._g_draws)
                bias = self._g_bias
                walk = self._g_walk * math.sqrt(steps)     # steps > 1 when frames are slower than the gyro
                bias[0] += walk * w0
                bias[1] += walk * w1
                bias[2] += walk * w2
                s = self._g_sigma
                p, q, r = rates
                self._gyro = (p + bias[0] + s * n0, q + bias[1] + s * n1, r + bias[2] + s * n2)
            updated |= GYRO_BITS

        if self._m_clock.steps:
            w, x, y, z = quat
            mn, me, md = self._mag_ned
            # body = R^T m = m - w t + u x t with u = (x, y, z), t = 2 u x m: the conjugate rotation,
            # fewer operations than forming R.
            tx, ty, tz = 2.0 * (y * md - z * me), 2.0 * (z * mn - x * md), 2.0 * (x * me - y * mn)
            bx = mn - w * tx + (y * tz - z * ty)
            by = me - w * ty + (z * tx - x * tz)
            bz = md - w * tz + (x * ty - y * tx)
            if self._m_sigma:
                n0, n1, n2 = next(self._m_draws)
                s = self._m_sigma
                self._mag = (bx + s * n0, by + s * n1, bz + s * n2)
            else:
                self._mag = (bx, by, bz)
            updated |= MAG_BITS

        if self._p_clock.steps:
            w, x, y, z = quat
            lx, ly, lz = self._p_lever
            # Third row of R (body -> NED): the down component of the port's lever arm.
            port_depth = depth + (2.0 * (x * z - w * y) * lx + 2.0 * (y * z + w * x) * ly
                                  + (1.0 - 2.0 * (x * x + y * y)) * lz)
            if water is not None:             # the pressure head under the waves, at the port
                sea, north, east = water
                port_depth = sea.pressure_head(
                    time_usec / USEC, north + ((1.0 - 2.0 * (y * y + z * z)) * lx + 2.0 * (x * y - w * z) * ly
                                               + 2.0 * (x * z + w * y) * lz),
                    east + (2.0 * (x * y + w * z) * lx + (1.0 - 2.0 * (x * x + z * z)) * ly
                            + 2.0 * (y * z - w * x) * lz), port_depth)
            if port_depth < 0.0 and self._surface:
                port_depth = 0.0                      # out of the water: the atmosphere
            pa = self._atm + self._rho_g * port_depth
            if self._p_exact:
                self._pressure_depth = port_depth     # not (pa - atm) / rho g: that rounds
            else:
                (n0,) = next(self._p_draws)
                pa += self._p_bias + self._p_noise * n0
                if self._p_quantum > 0.0:
                    pa = round(pa / self._p_quantum) * self._p_quantum
                self._pressure_depth = (pa - self._atm) / self._rho_g
            self._pressure = pa
            updated |= PRESSURE_BITS

        if self._t_enabled and self._t_clock.steps:
            if self._t_sigma:
                (n0,) = next(self._t_draws)
                self._temp = self._water_t + self._t_sigma * n0
            else:
                self._temp = self._water_t
            updated |= TEMPERATURE_BITS

        dvl_updated = self._d_clock.steps > 0
        if dvl_updated:
            n0, n1, n2 = next(self._d_draws)
            (u,) = next(self._d_drop_draws)
            alt = self._seabed - depth if altitude is None else altitude
            vx, vy, vz = velocity
            lock = (depth >= self._d_min_depth and self._d_min_alt <= alt <= self._d_max_alt
                    and u >= self._d_dropout)
            if lock:
                # Proportional and absolute parts are independent, so their variances add.
                sd = math.hypot(self._d_abs, self._d_prop * math.sqrt(vx * vx + vy * vy + vz * vz))
                self._dvl_v = (vx + sd * n0, vy + sd * n1, vz + sd * n2) if sd else (vx, vy, vz)
                self._dvl_sigma = sd
            else:
                self._dvl_v = (math.nan, math.nan, math.nan)
                self._dvl_sigma = math.nan
            self._dvl_valid = lock
            if self.water_track:
                self._wt = self._water_track(depth, velocity if water_velocity is None else water_velocity)

        return SensorSample(time_usec, updated, self._accel, self._gyro, self._mag, self._pressure,
                            self._pressure_depth, self._temp if self._t_enabled else math.nan,
                            dvl_updated, self._dvl_valid, self._dvl_v, self._dvl_sigma, *self._wt)

    def _water_track(self, depth: float, velocity) -> tuple:
        """(valid, velocity, sigma) of one water-track ping: relative to the water around the vehicle
        (docs/sensors.md "DVL water track"); no bottom needed, only water under the surface's bubbles."""
        n0, n1, n2 = next(self._w_draws)
        (u,) = next(self._w_drop_draws)
        if depth < self._d_min_depth or u < self._w_dropout:
            return False, (math.nan, math.nan, math.nan), math.nan
        vx, vy, vz = velocity
        sd = math.hypot(self._w_abs, self._w_prop * math.sqrt(vx * vx + vy * vy + vz * vz))
        return True, ((vx + sd * n0, vy + sd * n1, vz + sd * n2) if sd else (vx, vy, vz)), sd

