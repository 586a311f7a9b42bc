"""The sensor fit the autopilot is configured for: where its pressure port is, what its sensors' noise
and output steps are, the water it expects. These are the autopilot's own parameters, as an ArduSub
vehicle is configured for its frame and sensors: each figure is from the named part's datasheet or is an
assumption said as such (docs/estimator.md "Parameters"); none is read from the simulator, which keeps
its own (taipan_sitl/sensors/*.toml), so a mismatch between the two is a real mismatch.

`FITS` names the two fits a launcher can choose (`taipan-autopilot --sensor-fit`): `default`, the parts
below (MS5837-30BA, BMI088, RM3100, Water Linked A50), and `exact`, sensors that return the truth (the
ideal world's: the paper's exact observation), with the port at the body origin and no noise, so no
stuck check (autopilot.estimation.sensor_health) and no innovation gate.
"""
from __future__ import annotations

import math

GRAVITY = 9.80665                  # m/s^2, standard gravity (CGPM 1901)
# Sea water: 1025 kg/m^3, the textbook mean of the open ocean. The western Mediterranean is denser
# (salinity 37.5-38.5 psu at 13-15 degC: about 1028-1029 kg/m^3, UNESCO EOS-80), 0.3-0.4 % more, which
# a depth from pressure overstates by as much (7 mm at 2 m). Kept at 1025 because the simulator's worlds
# use 1025 too and its recorded golden logs depend on them (docs/estimator.md "Density").
SEAWATER_DENSITY = 1025.0          # kg/m^3
ATMOSPHERE_PA = 101325.0           # the standard sea-level atmosphere (ISA); zeroing takes the day's out
# Pressure port in body axes from the body origin (the centre of buoyancy, whose depth the truth
# ODOMETRY reports): assumption (TAIPAN's is not published): on top of the hull 0.5 m forward, z = -d/2
# with TAIPAN's equivalent diameter d = 0.183 m (docs/model.md §2). The estimate's depth is the origin's.
PORT_LEVER_ARM = (0.5, 0.0, -0.0915)
# Declination near Montpellier (NOAA WMM-2020 at 43.5 N, 3.9 E: field N 0.239, E 0.006 gauss -> atan2 =
# 1.44 deg east).
DECLINATION_RAD = math.atan2(0.006, 0.239)
CRUISE_SPEED = 1.0                 # m/s, paper §II.B u0; the autopilot passes its SPD_CRUISE instead
# Bosch BMI088 accelerometer: output noise density 175 ug/sqrt(Hz) (the figure commonly quoted from the
# BMI088 datasheet's table of specifications; not re-read for this file: an assumption to check).
ACCEL_NOISE_DENSITY = 1.716164e-3  # m/s^2/sqrt(Hz)
# TE MS5837-30BA at OSR 8192: resolution 0.2 mbar (20 Pa, the MS58xx datasheets give resolution as RMS
# noise) and the compensated output in 0.1 mbar steps (10 Pa; uniform rounding, variance Q^2 / 12): 20.2
# Pa, 2 mm of sea water. Its offset is constant, not noise: no filter can tell it from depth once under
# water, so it is taken out before the dive, by zeroing at the surface (below).
PRESSURE_NOISE_PA, PRESSURE_QUANTUM_PA = 20.0, 10.0
PRESSURE_SIGMA_PA = math.sqrt(PRESSURE_NOISE_PA ** 2 + PRESSURE_QUANTUM_PA ** 2 / 12.0)
# Per-sample noise of the gyro (BMI088 rate noise density 0.014 dps/sqrt(Hz), its datasheet, times
# sqrt(50 Hz)), the accelerometer (175 ug/sqrt(Hz) times sqrt(50 Hz)) and the magnetometer (PNI RM3100:
# 15 nT RMS at cycle count 200, PNI's figure): only to say they are noisy, which arms their stuck check
# (autopilot.estimation.sensor_health; 0: exact sensors, none). float32 on the wire resolves far finer than
# these.
GYRO_SIGMA = 1.728e-3              # rad/s
ACCEL_SIGMA = 1.214e-2             # m/s^2
MAG_SIGMA = 1.5e-4                 # gauss
# Innovation gate on the pressure: a reading further than GATE_SIGMAS standard deviations of the
# innovation from the prediction, and more than GATE_FLOOR_M, is refused (chi-square with one degree: 5
# sigma is 1 in 1.7 million for a sound reading). The filter's own sigma is millimetres, far less than
# what its model leaves out (an attitude error on the lever arm, the dynamic pressure of waves: +-0.18 m
# at 2 m under Hs 0.5 m, Tp 5 s), hence the floor: the gate is for glitches, a jump of a metre. Within
# GATE_MIN_PORT_DEPTH of the surface the port may be in the air (it reads the atmosphere, not a depth),
# so there is no gate there.
GATE_SIGMAS = 5.0
GATE_FLOOR_M = 0.3
GATE_MIN_PORT_DEPTH = 0.1          # m
# Zeroing at the surface, as ArduSub calibrates its depth sensor's ground pressure at boot: the mean
# pressure of the first ZERO_S of samples is the surface reference, which takes the sensor's offset and
# the day's atmosphere out of every later depth. 0.5 s is 5 samples at 10 Hz (noise / sqrt(5) = 0.9 mm)
# and it ends early at the first sample more than 3 sigma above the mean so far: the port getting wet as
# a dive from the surface begins (a vehicle started at the waterline sinks into the water at once). A
# start under water is recognised by a first reading more than
# ZERO_MAX_DEPTH below the nominal atmosphere: then the nominal atmosphere stays the reference, and the
# offset stays in the estimate.
ZERO_S = 0.5
ZERO_MAX_DEPTH = 0.3               # m of water over the port against the nominal atmosphere
# Water Linked DVL A50: its key specifications give +-0.1 cm/s long-term accuracy (a bound on the
# error of the mean, with 0.1 mm/s resolution) and, for the standard edition, about 1 % of the speed
# (a scale error; the performance edition 0.1 %). The per-ping noise is not published: these two,
# taken as independent per-ping standard deviations, are an assumption, and a pessimistic one for the
# floor (a real ping's noise is larger than its long-term accuracy but averages out).
DVL_SIGMA_FLOOR = 0.001            # m/s
DVL_SIGMA_FRACTION = 0.01
# Accelerometer offset left after calibration: assumption, 3 mg, what a six-position calibration before
# deployment leaves (ArduSub's accelerometer calibration): the vertical filter's initial bias uncertainty.
ACCEL_BIAS_SIGMA = 0.0294          # m/s^2
# Surge/sway smoothing: 1 s, five DVL samples at 5 Hz (noise down by ~2.2). The speed follows the
# propeller ten times more slowly: the model's surge answers a 20 % rpm step with a 10.8 s time constant
# (TaipanModel, 63 % of the final speed).
DVL_TAU = 1.0


# The fits, as SensorEstimator keyword arguments over its defaults (the default fit above).
FITS = {
    "default": {},
    # Exact sensors: the truth at the body origin. The filter's pressure sigma is 1 Pa (0.1 mm), float32's
    # rounding of hPa on the wire (0.01 Pa at 2 m) with margin; noise 0 disarms the stuck checks (a steady
    # exact reading repeats for good reason) and the gate is off (nothing to refuse).
    "exact": {"lever_arm": (0.0, 0.0, 0.0), "pressure_sigma_pa": 1.0, "pressure_noise_pa": 0.0,
              "pressure_quantum_pa": 0.0, "gyro_sigma": 0.0, "accel_sigma": 0.0, "mag_sigma": 0.0,
              "gate_sigmas": 0.0},
}
DEFAULT_FIT = "default"


class Settings:
    """The settings a SensorEstimator keeps, one float each (its __init__ checks the keywords in one loop
    and sets them by name): declared here, so that they are typed (the pressure zeroing's, in
    depth_filter.PressureZeroing; cruise_speed, in the estimator)."""
    density: float
    gravity: float
    declination: float
    kp_acc: float
    kp_mag: float
    ki: float
    kp_align: float
    align_s: float
    accel_psd: float
    bias_psd: float
    accel_bias_sigma: float
    dvl_sigma_floor: float
    dvl_sigma_fraction: float
    pressure_noise_pa: float
    pressure_quantum_pa: float
    gyro_sigma: float
    accel_sigma: float
    mag_sigma: float
    gate_sigmas: float
    gnss_gain: float
