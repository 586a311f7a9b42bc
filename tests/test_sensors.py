"""Sensor models (taipan_sitl.sensing.sensors): truth in the perfect suite, noise statistics, bias random
walk, quantisation, the pressure port's lever arm, sample clocks, DVL lock, determinism, bad files refused."""
import copy
import math
import tomllib

import numpy as np
import pytest

from taipan_sitl import process
from taipan_sitl.sensing import sensors as sn

FRAME_US = 20_000                     # the 50 Hz frame of taipan_sitl.process
LEVEL = (1.0, 0.0, 0.0, 0.0)
AT_REST = (0.0, 0.0, -9.80665)
ZERO3 = (0.0, 0.0, 0.0)


def raw(name="default") -> dict:
    return tomllib.loads(sn.sensors_path(name).read_text(encoding="utf-8"))


def config(changes: dict, base="default") -> sn.SensorConfig:
    """A sensor config from a file with some values replaced: {"section.key": value}."""
    data = copy.deepcopy(raw(base))
    for dotted, value in changes.items():
        section, key = dotted.split(".")
        data[section][key]["value"] = value
    return sn.parse_sensors(data)


def pitch_quat(theta: float) -> tuple:
    return (math.cos(theta / 2), 0.0, math.sin(theta / 2), 0.0)


def run(suite, frames, quat=LEVEL, rates=ZERO3, force=AT_REST, depth=2.0, velocity=(1.0, 0.0, 0.0),
        altitude=None, start=0):
    return [suite.sample((start + k) * FRAME_US, quat, rates, force, depth, velocity, altitude)
            for k in range(frames)]


def test_both_files_load_with_a_source_for_every_value():
    from taipan_sitl.sensing.gnss import GNSS_SCHEMA
    from taipan_sitl.sensing.sensor_files import WATER_TRACK_SCHEMA
    default = {**sn.SCHEMA, "gnss": GNSS_SCHEMA, "water_track": WATER_TRACK_SCHEMA}
    for name, schema in (("default", default), ("perfect", sn.SCHEMA)):
        cfg = sn.load_sensors(name)   # the perfect suite has no GNSS receiver: the ideal world's link is unchanged
        assert set(cfg.params) == set(schema)
        assert all(src.strip() for src in cfg.sources.values())
        assert len(cfg.sources) == sum(len(keys) for keys in schema.values())


def test_environment_matches_the_process_constants():
    # One place for each idea: the files restate the process's constants, and must agree with them.
    for name in ("default", "perfect"):
        env = sn.load_sensors(name)["environment"]
        assert env["water_density"] == process.SEAWATER_DENSITY
        assert env["gravity"] == process.GRAVITY
        assert env["atmosphere_pa"] == process.ATMOSPHERE_PA
        assert env["mag_ned_gauss"] == process.MAG_NED_GAUSS
        assert env["water_temperature_c"] == process.WATER_TEMPERATURE_C


def test_perfect_suite_returns_the_truth_exactly():
    suite = sn.SensorSuite(sn.load_sensors("perfect"), seed=3)
    rng = np.random.default_rng(0)
    for k in range(200):
        q = rng.normal(size=4)
        q = tuple((q / np.linalg.norm(q)).tolist())
        rates = tuple(rng.normal(scale=0.3, size=3).tolist())
        force = tuple((rng.normal(size=3) + [0.0, 0.0, -9.8]).tolist())
        vel = tuple(rng.normal(size=3).tolist())
        depth = float(rng.uniform(0.0, 30.0)) if k else 0.0
        s = suite.sample(k * FRAME_US, q, rates, force, depth, vel)
        assert s.updated == process.SENSOR_FIELDS          # every sensor, every frame
        assert s.accel == force and s.gyro == rates
        assert s.pressure_pa == process.ATMOSPHERE_PA + process.SEAWATER_DENSITY * process.GRAVITY * depth
        assert s.pressure_depth == depth
        assert s.temperature_c == process.WATER_TEMPERATURE_C
        assert s.dvl_updated and s.dvl_valid and s.dvl_velocity == vel and s.dvl_sigma == 0.0
        # The process's numpy R^T m sums in another order: equal to the last bits.
        expected = process.rotation_body_to_ned(*q).T @ np.array(process.MAG_NED_GAUSS)
        np.testing.assert_allclose(s.mag, expected, rtol=0, atol=1e-15)


def test_perfect_suite_keeps_a_negative_zero():
    s = sn.SensorSuite(sn.load_sensors("perfect"), 0).sample(0, LEVEL, (-0.0, 0.0, 0.0), (-0.0, 0.0, -9.8),
                                                             1.0, (-0.0, 0.0, 0.0))
    assert math.copysign(1.0, s.gyro[0]) == -1.0 and math.copysign(1.0, s.accel[0]) == -1.0
    assert math.copysign(1.0, s.dvl_velocity[0]) == -1.0


def test_accelerometer_noise_std_and_constant_bias():
    cfg = sn.load_sensors("default")
    a = cfg["accel"]
    suite = sn.SensorSuite(cfg, seed=11)
    samples = run(suite, 20000)
    err = np.array([s.accel for s in samples]) - np.array(AT_REST)
    sigma = a["noise_density"] * math.sqrt(a["rate_hz"])       # sigma = density * sqrt(rate)
    np.testing.assert_allclose(err.std(axis=0, ddof=1), sigma, rtol=0.03)
    # The bias is one draw per run: every sample carries the same offset.
    bias = err.mean(axis=0)
    assert np.all(np.abs(bias - np.array(suite.biases["accel"])) < 5 * sigma / math.sqrt(len(err)))
    assert np.all(np.abs(bias) < 5 * a["bias_sigma"])


def test_turn_on_biases_spread_as_configured_over_seeds():
    cfg = sn.load_sensors("default")
    biases = np.array([sn.SensorSuite(cfg, seed).biases["accel"] for seed in range(600)])
    np.testing.assert_allclose(biases.std(axis=0, ddof=1), cfg["accel"]["bias_sigma"], rtol=0.12)
    np.testing.assert_allclose(biases.mean(axis=0), 0.0, atol=4 * cfg["accel"]["bias_sigma"] / math.sqrt(600))


def test_gyro_white_noise_std():
    cfg = config({"gyro.bias_random_walk": 0.0, "gyro.bias_sigma": 0.0})
    samples = run(sn.SensorSuite(cfg, seed=5), 20000, rates=(0.1, -0.2, 0.3))
    err = np.array([s.gyro for s in samples]) - np.array([0.1, -0.2, 0.3])
    sigma = cfg["gyro"]["noise_density"] * math.sqrt(cfg["gyro"]["rate_hz"])
    np.testing.assert_allclose(err.std(axis=0, ddof=1), sigma, rtol=0.03)
    np.testing.assert_allclose(err.mean(axis=0), 0.0, atol=5 * sigma / math.sqrt(20000))


@pytest.mark.parametrize("gyro_rate", [50.0, 200.0])
def test_gyro_bias_random_walk_grows_as_sqrt_t(gyro_rate):
    # White noise off: the gyro error is the bias alone. Its increments over a lag L have variance
    # K^2 L dt (a Wiener process): the spread grows as sqrt(t). At 200 Hz the gyro ticks 4 times per
    # 50 Hz frame and the walk must still advance by all four periods.
    cfg = config({"gyro.noise_density": 0.0, "gyro.bias_sigma": 0.0, "gyro.bias_random_walk": 1e-3,
                  "gyro.rate_hz": gyro_rate})
    suite = sn.SensorSuite(cfg, seed=21)
    bias = np.array([s.gyro for s in run(suite, 30000)])
    for lag in (1, 10, 100):
        steps = bias[::lag]
        increments = np.diff(steps, axis=0).ravel()
        expected = 1e-3 * math.sqrt(lag * FRAME_US / 1e6)
        assert increments.std(ddof=1) == pytest.approx(expected, rel=0.12), lag
    assert suite.biases["gyro"] == tuple(bias[-1])


def test_pressure_quantised_to_the_resolution_with_the_configured_noise():
    cfg = sn.load_sensors("default")
    p = cfg["pressure"]
    suite = sn.SensorSuite(cfg, seed=2)
    samples = [s for s in run(suite, 50000, depth=3.0) if s.updated & sn.PRESSURE_BITS]
    values = np.array([s.pressure_pa for s in samples])
    assert np.all(values / p["quantum"] == np.round(values / p["quantum"]))
    truth = 101325.0 + 1025.0 * 9.80665 * (3.0 + p["port_lever_arm"][2])     # level: the port's height
    # Uniform rounding error adds quantum^2 / 12 to the variance.
    expected = math.sqrt(p["noise_std"] ** 2 + p["quantum"] ** 2 / 12)
    assert values.std(ddof=1) == pytest.approx(expected, rel=0.05)
    offset = values.mean() - truth
    assert offset == pytest.approx(suite.biases["pressure"], abs=5 * expected / math.sqrt(len(values)))
    depths = np.array([s.pressure_depth for s in samples])
    np.testing.assert_allclose(depths, (values - 101325.0) / (1025.0 * 9.80665))


def _exact_pressure():
    return config({"pressure.noise_std": 0.0, "pressure.bias_sigma": 0.0, "pressure.quantum": 0.0,
                   "pressure.rate_hz": 50.0})


def test_pressure_at_the_port_of_a_pitched_vehicle():
    cfg = _exact_pressure()
    lx, _, lz = cfg["pressure"]["port_lever_arm"]
    assert lx > 0 and lz < 0                                   # forward, on top of the hull
    suite = sn.SensorSuite(cfg, seed=0)
    theta = math.radians(15.0)                                 # nose up: the forward port rises
    s = suite.sample(0, pitch_quat(theta), ZERO3, AT_REST, 2.0, (1.0, 0.0, 0.0))
    port_depth = 2.0 - lx * math.sin(theta) + lz * math.cos(theta)
    assert port_depth < 2.0 - 0.2
    assert s.pressure_depth == pytest.approx(port_depth, abs=1e-12)
    assert s.pressure_pa == pytest.approx(101325.0 + 1025.0 * 9.80665 * port_depth, abs=1e-8)
    nose_down = suite.sample(FRAME_US, pitch_quat(-theta), ZERO3, AT_REST, 2.0, (1.0, 0.0, 0.0))
    assert nose_down.pressure_depth == pytest.approx(2.0 + lx * math.sin(theta) + lz * math.cos(theta),
                                                     abs=1e-12)


def test_pressure_is_the_atmosphere_out_of_the_water():
    suite = sn.SensorSuite(_exact_pressure(), seed=0)
    s = suite.sample(0, LEVEL, ZERO3, AT_REST, 0.05, ZERO3)    # port 0.0915 m above the axis: in air
    assert s.pressure_pa == 101325.0 and s.pressure_depth == 0.0
    s = suite.sample(FRAME_US, LEVEL, ZERO3, AT_REST, -1.0, ZERO3)
    assert s.pressure_pa == 101325.0


def test_sample_rates_and_update_flags():
    cfg = config({"pressure.rate_hz": 10.0, "temperature.rate_hz": 10.0, "mag.rate_hz": 25.0,
                  "dvl.rate_hz": 5.0, "dvl.dropout_probability": 0.0})
    samples = run(sn.SensorSuite(cfg, seed=4), 100)
    for k, s in enumerate(samples):
        assert s.updated & sn.ACCEL_BITS == sn.ACCEL_BITS and s.updated & sn.GYRO_BITS == sn.GYRO_BITS
        assert bool(s.updated & sn.PRESSURE_BITS) == (k % 5 == 0)   # 10 Hz at 50 Hz: every 5th frame
        assert bool(s.updated & sn.TEMPERATURE_BITS) == (k % 5 == 0)
        assert bool(s.updated & sn.MAG_BITS) == (k % 2 == 0)
        assert s.dvl_updated == (k % 10 == 0)
        if k % 5:                                                    # held: the last sample repeated
            assert s.pressure_pa == samples[k - k % 5].pressure_pa
        if k % 10:
            assert s.dvl_velocity == samples[k - k % 10].dvl_velocity
        assert s.time_usec == k * FRAME_US
    bits = {s.updated for s in samples}
    assert max(bits) == process.SENSOR_FIELDS                         # never a bit HIL_SENSOR lacks


def test_an_incommensurate_rate_keeps_its_count_without_drift():
    # 37 Hz at 50 Hz frames: irregular gaps, but exactly 37 samples in every simulated second.
    cfg = config({"mag.rate_hz": 37.0})
    counts = np.zeros(20, dtype=int)
    suite = sn.SensorSuite(cfg, seed=0)
    for k in range(20 * 50):
        if suite.sample(k * FRAME_US, LEVEL, ZERO3, AT_REST, 2.0, ZERO3).updated & sn.MAG_BITS:
            counts[k // 50] += 1
    assert set(counts.tolist()) == {37}


def _dvl(**changes):
    values = {"dvl.rate_hz": 50.0, "dvl.dropout_probability": 0.0}
    values.update({f"dvl.{k}": v for k, v in changes.items()})
    return sn.SensorSuite(config(values), seed=8)


def test_dvl_bottom_lock_limits():
    suite = _dvl()
    d = suite.config["dvl"]
    cases = [  # depth, altitude, lock
        (1.0, d["min_altitude"] - 0.01, False), (1.0, d["min_altitude"], True), (1.0, 10.0, True),
        (1.0, d["max_altitude"], True), (1.0, d["max_altitude"] + 0.1, False),
        (d["min_depth"] - 0.05, 5.0, False), (d["min_depth"], 5.0, True),
    ]
    for k, (depth, altitude, lock) in enumerate(cases):
        s = suite.sample(k * FRAME_US, LEVEL, ZERO3, AT_REST, depth, (1.2, 0.1, 0.0), altitude)
        assert s.dvl_updated and s.dvl_valid == lock, (depth, altitude)
        if lock:
            assert s.dvl_velocity == pytest.approx((1.2, 0.1, 0.0), abs=0.1)
        else:
            assert all(math.isnan(v) for v in s.dvl_velocity) and math.isnan(s.dvl_sigma)
    # No altitude given: the seabed's depth minus the vehicle's.
    seabed = suite.config["environment"]["seabed_depth"]
    k = len(cases)
    assert suite.sample(k * FRAME_US, LEVEL, ZERO3, AT_REST, seabed - 0.5, ZERO3).dvl_valid
    assert not suite.sample((k + 1) * FRAME_US, LEVEL, ZERO3, AT_REST, seabed - 0.01, ZERO3).dvl_valid


def test_dvl_dropout_probability_and_noise():
    suite = _dvl(dropout_probability=0.2)
    v = (1.5, 0.0, 0.0)
    samples = run(suite, 20000, velocity=v)
    valid = np.array([s.dvl_valid for s in samples])
    assert (~valid).mean() == pytest.approx(0.2, abs=0.012)     # 4 sigma of a binomial mean
    err = np.array([s.dvl_velocity for s, ok in zip(samples, valid) if ok]) - np.array(v)
    d = suite.config["dvl"]
    sigma = math.hypot(d["noise_abs"], d["noise_prop"] * 1.5)
    np.testing.assert_allclose(err.std(axis=0, ddof=1), sigma, rtol=0.03)
    assert {s.dvl_sigma for s, ok in zip(samples, valid) if ok} == {sigma}


def _trace(suite, frames=1500):
    rng = np.random.default_rng(1)
    out = []
    for k in range(frames):
        q = tuple((lambda a: (a / np.linalg.norm(a)).tolist())(rng.normal(size=4)))
        out.append(suite.sample(k * FRAME_US, q, tuple(rng.normal(size=3).tolist()), AT_REST,
                                float(rng.uniform(0, 12)), tuple(rng.normal(size=3).tolist())))
    return out


def test_same_seed_same_numbers_bit_for_bit():
    a = _trace(sn.SensorSuite(sn.load_sensors("default"), seed=7))
    b = _trace(sn.SensorSuite(sn.load_sensors("default"), seed=7))
    assert repr(a) == repr(b)                   # repr round-trips floats exactly and compares NaN
    c = _trace(sn.SensorSuite(sn.load_sensors("default"), seed=8))
    assert [s.accel for s in a] != [s.accel for s in c]
    assert [s.pressure_pa for s in a] != [s.pressure_pa for s in c]
    assert [s.dvl_valid for s in a] != [s.dvl_valid for s in c]


def test_changing_one_sensor_leaves_the_others_noise_unchanged():
    base = _trace(sn.SensorSuite(sn.load_sensors("default"), seed=7))
    other = _trace(sn.SensorSuite(config({"pressure.rate_hz": 25.0, "dvl.noise_abs": 0.01,
                                          "dvl.rate_hz": 7.0}), seed=7))
    for field in ("accel", "gyro", "mag", "temperature_c"):
        assert [getattr(s, field) for s in base] == [getattr(s, field) for s in other], field
    assert [s.pressure_pa for s in base] != [s.pressure_pa for s in other]


@pytest.mark.parametrize("dotted, value, message", [
    ("gyro.noise_density", -1.0, "'gyro.noise_density': value must be >= 0"),
    ("pressure.rate_hz", 0.0, "'pressure.rate_hz': value must be positive"),
    ("accel.bias", [0.0, 1.0], "'accel.bias': value must be a list of 3 numbers"),
    ("mag.noise_std", True, "'mag.noise_std': value must be a number, got bool"),
    ("dvl.dropout_probability", 1.5, "'dvl.dropout_probability': value must be a probability"),
    ("environment.gravity", float("nan"), "'environment.gravity': value must be finite"),
    ("pressure.noise_std", float("inf"), "'pressure.noise_std': value must be finite"),
    ("temperature.enabled", 1, "'temperature.enabled': value must be true or false"),
    ("dvl.max_altitude", 0.01, "'dvl.max_altitude' must exceed dvl.min_altitude"),
])
def test_bad_values_are_refused_naming_the_key(dotted, value, message):
    with pytest.raises(sn.SensorError, match=message.replace("(", r"\(").replace(")", r"\)")):
        config({dotted: value})


def test_bad_structure_is_refused_naming_the_key(tmp_path):
    data = raw()
    del data["gyro"]["bias_random_walk"]
    with pytest.raises(sn.SensorError, match="'gyro.bias_random_walk' is missing"):
        sn.parse_sensors(data)
    data = raw()
    data["accel"]["rate"] = {"value": 1.0, "unit": "Hz", "source": "typo"}
    with pytest.raises(sn.SensorError, match="unknown key 'accel.rate'"):
        sn.parse_sensors(data)
    data = raw()
    data["dvl"]["noise_abs"]["source"] = " "
    with pytest.raises(sn.SensorError, match="'dvl.noise_abs': 'source' must be a non-empty string"):
        sn.parse_sensors(data)
    data = raw()
    del data["mag"]
    with pytest.raises(sn.SensorError, match="missing section 'mag'"):
        sn.parse_sensors(data)
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n[pressure\n")
    with pytest.raises(sn.SensorError, match="not valid TOML"):
        sn.load_sensors(bad)
    with pytest.raises(sn.SensorError, match="no sensor file .*known sensors: default, perfect"):
        sn.load_sensors("nonesuch")
