"""The DVL's water track and the speed hold on the speed through the water (docs/sensors.md "DVL water
track", docs/mavlink.md "Sim link" 3a, docs/estimator.md "Speed through the water"): the sensor, its
MAVLink form through real pymavlink bytes, the estimator's reading of it, and the speed hold's choice."""
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.estimation.navigation import SensorEstimator
from autopilot.estimation.sim_samples import DvlSample, WaterTrackSample, sample_of
from autopilot.estimation.water_speed import STALE_US, WaterSpeed
from autopilot.laws.controllers import make_controller
from autopilot.laws.depth_hold import DepthHold, Setpoint
from observations import observation
from taipan_sitl.sensing.sensor_files import parse_sensors, read_toml
from taipan_sitl.sensing.sensor_messages import dvl_message, is_water_track, water_track_message
from taipan_sitl.sensing.sensors import SENSOR_DIR, SensorSuite, load_sensors

G = 9.80665
PING_US = 200_000                        # the default DVL's 5 Hz
GROUND, WATER = (1.035, 0.035, 0.0), (1.0, 0.0, 0.0)   # 3.5 cm/s of current along and across the track


def on_the_wire(msg):
    mav = mavlink.MAVLink(None, 1, 1)
    return mav.parse_char(msg.pack(mav))


def pings(suite, n, depth=2.0):
    return [suite.sample(k * PING_US, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, -G), depth, GROUND,
                         water_velocity=WATER) for k in range(n)]


def test_the_water_track_measures_through_the_water_with_its_stated_noise():
    samples = pings(SensorSuite(load_sensors("default"), 3), 2000)
    wt = np.array([s.wt_velocity for s in samples if s.wt_valid])
    assert 0.97 * 2000 < len(wt) < 2000                       # 1 % dropouts
    sigma = math.hypot(0.01, 0.01 * 1.0)                      # sigma_abs 1 cm/s, 1 % of |v_r| = 1 m/s
    assert all(s.wt_sigma == pytest.approx(sigma) for s in samples if s.wt_valid)
    np.testing.assert_allclose(wt.mean(axis=0), WATER, atol=4 * sigma / math.sqrt(len(wt)))
    np.testing.assert_allclose(wt.std(axis=0), sigma, rtol=0.05)
    # The bottom track of the same pings is over the ground: the current is in it.
    bt = np.array([s.dvl_velocity for s in samples if s.dvl_valid])
    assert bt[:, 0].mean() == pytest.approx(GROUND[0], abs=0.002)


def test_no_water_track_at_the_surface_and_none_in_the_perfect_suite():
    shallow = pings(SensorSuite(load_sensors("default"), 0), 20, depth=0.1)   # above the 0.2 m min depth
    assert not any(s.wt_valid for s in shallow) and all(math.isnan(s.wt_velocity[0]) for s in shallow)
    perfect = SensorSuite(load_sensors("perfect"), 0)
    assert not perfect.water_track and not pings(perfect, 1)[0].wt_valid


def test_adding_the_water_track_changes_no_other_number():
    """Its own streams, a fixed number of draws per ping: a suite without [water_track] measures every
    other sensor, the bottom track included, bit for bit as the default does."""
    path, data = read_toml("default", SENSOR_DIR, "sensor", ValueError)
    without = parse_sensors({k: v for k, v in data.items() if k != "water_track"}, path)
    a, b = pings(SensorSuite(load_sensors("default"), 7), 300), pings(SensorSuite(without, 7), 300)
    assert [s[:-3] for s in a] == [s[:-3] for s in b]
    assert not any(s.wt_valid for s in b)


def test_the_water_track_on_the_wire_is_told_from_the_bottom_track():
    s = pings(SensorSuite(load_sensors("default"), 0), 1)[0]
    bottom, water = on_the_wire(dvl_message(s)), on_the_wire(water_track_message(s))
    assert bottom.frame_id == water.frame_id == water.child_frame_id == mavlink.MAV_FRAME_BODY_FRD
    assert bottom.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_UNKNOWN
    assert water.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_NAIVE and water.quality == 100
    assert is_water_track(water) and not is_water_track(bottom)
    assert math.isclose(water.velocity_covariance[0], s.wt_sigma ** 2, rel_tol=1e-6)
    assert type(sample_of(water)) is WaterTrackSample and type(sample_of(bottom)) is DvlSample
    assert sample_of(water).velocity == pytest.approx(s.wt_velocity, rel=1e-6)


def water_sample(t, vx, quality=100, body=True):
    return WaterTrackSample(t, (vx, 0.0, 0.0), quality, 1e-4, body)


def test_water_speed_smooths_holds_a_ping_without_echo_then_goes_stale():
    ws = WaterSpeed()
    assert ws.speed(0) is None
    assert ws.update(water_sample(0, 1.0)) and ws.speed(0) == 1.0
    assert ws.update(water_sample(PING_US, 1.12))
    assert ws.speed(PING_US) == pytest.approx(1.0 + 0.2 / 1.2 * 0.12)     # tau 1 s over a 0.2 s ping
    held = ws.speed(PING_US)
    assert ws.update(water_sample(2 * PING_US, math.nan, quality=-1))      # no echo: valid, nothing new
    assert ws.speed(2 * PING_US) == held
    assert ws.speed(PING_US + STALE_US) == held and ws.speed(PING_US + STALE_US + 1) is None


@pytest.mark.parametrize("bad", [water_sample(0, math.nan), water_sample(0, 11.0), water_sample(0, 1.0, body=False),
                                 water_sample(0, 1.0, quality=101)])
def test_water_speed_refuses_and_changes_nothing(bad):
    ws = WaterSpeed()
    ws.update(water_sample(0, 1.0))
    before = ws.get_state()
    assert not ws.update(bad._replace(time_usec=PING_US))
    assert ws.get_state() == before


def test_the_sensor_estimator_publishes_the_water_track_and_counts_what_it_refuses():
    est = SensorEstimator()
    nan21 = [math.nan] * 21

    def odometry(t, vx, estimator_type=mavlink.MAV_ESTIMATOR_TYPE_NAIVE):
        return mavlink.MAVLink_odometry_message(
            t, mavlink.MAV_FRAME_BODY_FRD, mavlink.MAV_FRAME_BODY_FRD, math.nan, math.nan, math.nan,
            [math.nan, 0, 0, 0], vx, 0.0, 0.0, math.nan, math.nan, math.nan, nan21, nan21, 0, estimator_type, 100)

    def tick(t):
        return mavlink.MAVLink_hil_sensor_message(t, 0.0, 0.0, -G, 0.0, 0.0, 0.0, 0.239, 0.006, 0.399,
                                                  1013.25 + 200.0, 0.0, 0.0, 15.0, 0x3FF, 0)

    for k in range(30):
        t = k * 20_000
        if k % 10 == 0:
            est.update(sample_of(odometry(t, 0.97)))
        est.update(sample_of(tick(t)))
    assert est.observation.u_water == pytest.approx(0.97)
    est.update(sample_of(odometry(600_000, 50.0)))           # out of range: refused, counted
    assert est.rejected == 1 and est.observation.u_water == pytest.approx(0.97)
    state = est.get_state()
    assert state["water"] is not None
    fresh = SensorEstimator()
    fresh.set_state(state)
    assert fresh.get_state()["water"] == state["water"]


def test_the_speed_hold_holds_the_speed_through_the_water_when_there_is_one():
    hold = DepthHold(make_controller("smc", 50.0), cruise_rpm=1000.0, cruise_speed=1.0)
    over_ground = observation(u=1.035)
    rpm_ground = hold.step(over_ground, Setpoint(2.0)).rpm
    rpm_water = hold.step(over_ground._replace(u_water=0.96), Setpoint(2.0)).rpm
    assert rpm_ground == pytest.approx(1000.0 * (1 + 0.5 * (1.0 - 1.035)))
    assert rpm_water == pytest.approx(1000.0 * (1 + 0.5 * (1.0 - 0.96)))


def test_without_a_water_track_the_speed_hold_takes_the_propeller_model():
    """The sensor estimator in the ideal world (no DVL): nothing measures the speed through the water, so
    the core gives the speed hold the propeller model's (autopilot.surface_launch), which at cruise rpm
    is the cruise speed: the propeller stays at RPM_CRUISE exactly."""
    from test_faults import Pair

    pair = Pair(world="ideal", duration=4.0)
    pair.run()
    assert pair.core.estimator.observation.u_water is None
    assert pair.core.command.rpm == pair.core.params.get("RPM_CRUISE")


def light_dive(current, duration, seed=0):
    """1 % light (3.9 N) at SPD_CRUISE 1 m/s in the realistic world, smc_i to 2 m: the truth depth."""
    from test_faults import Pair

    pair = Pair(seed=seed, duration=duration, environment={"buoyancy_trim": 0.01, "current_ned": current})
    rows, _, _ = pair.run()
    return rows[:, 0], rows[:, 1], pair


@pytest.mark.slow     # 300 simulated seconds
def test_one_percent_light_at_1_m_s_reaches_2_m_on_the_water_track_but_not_within_150_s():
    """docs/estimator.md "Speed through the water": the speed hold on the water track holds 0.94 m/s
    through the water (its P law's steady error against the pitched hull's drag), the fin sits at
    18.9 of its 20 deg, and the vehicle creeps down: 2 m reached and held within 1 cm from 266-271 s on
    seeds 0-3 (271.0 s on seed 0), 1.41-1.43 m at 150 s. On the bottom track it saturated at 1.21-1.24 m."""
    t, z, pair = light_dive((0.03536, 0.03536, 0.0), 300.0)
    z150 = z[np.searchsorted(t, 150.0)]
    assert 1.3 < z150 < 1.55
    off = np.nonzero(np.abs(z - 2.0) >= 0.01)[0]
    held_from = t[off[-1] + 1]
    assert 250.0 < held_from < 290.0 and abs(z[-1] - 2.0) < 0.01
    assert pair.core.estimator.observation.u_water == pytest.approx(0.943, abs=0.01)


@pytest.mark.slow     # 2 x 60 simulated seconds
def test_on_the_water_track_the_dive_does_not_depend_on_the_current_along_the_track():
    """The speed through the water is what the hold holds: with 0.1 m/s of current along the track
    (ten times the world's 3.5 cm/s component) the 1 % light dive is where it is in the world's current
    (measured: 1 mm apart at 60 s; on the bottom track the vehicle did not leave the surface)."""
    t, world, _ = light_dive((0.03536, 0.03536, 0.0), 60.0)
    _, along, pair = light_dive((0.1, 0.0, 0.0), 60.0)
    assert world[-1] > 0.5 and abs(along[-1] - world[-1]) < 0.02
    assert pair.core.estimator.observation.u_water == pytest.approx(0.932, abs=0.01)   # descending: 0.93 m/s
