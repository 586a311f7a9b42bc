"""The typed seams between the core and its parts: the sim link's messages become sensor samples at the
core's boundary (autopilot.estimation.sim_samples), the estimators have every member of the Estimator protocol
the core relies on, and the core every member the mission protocol reads (MissionHost)."""
import copy
import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.estimation import estimators
from autopilot.core import SIM, AutopilotCore
from autopilot.protocol.gcs import GcsHost
from autopilot.protocol.guided import GuidedHost
from autopilot.protocol.mission_protocol import MissionHost
from autopilot.protocol.telemetry import Reported
from autopilot.estimation.sim_samples import DvlSample, GnssSample, ImuSample, OriginSample, TruthSample, sample_of

NAN21 = [math.nan] * 21


def hil_sensor(t, bits):
    return mavlink.MAVLink_hil_sensor_message(t, 0.5, -0.25, -9.75, 0.125, 0.0, -0.5, 0.25, 0.0, 0.5,
                                              1013.25, 0.0, 0.0, 15.0, bits, 0)


def odometry(t, frame, child=mavlink.MAV_FRAME_BODY_FRD, v=(1.0, 0.0, 0.25), quality=100):
    return mavlink.MAVLink_odometry_message(t, frame, child, 0.5, -1.5, 2.0, [1.0, 0.0, 0.0, 0.0], *v,
                                            0.01, 0.02, 0.03, NAN21, [0.0004] + NAN21[1:], 0, 0, quality)


@pytest.mark.parametrize("bits, present", [(0x3FF, "agmp"), (0x007, "a"), (0x038, "g"), (0x1C0, "m"),
                                           (0x200, "p"), (0x003, ""), (0x000, "")])
def test_a_hil_sensor_is_an_imu_sample_with_the_fields_its_bits_mark(bits, present):
    """fields_updated decoded at the boundary: a sensor is in the sample only when all of its bits are
    set (an accelerometer with two of its three axes is no sample of it)."""
    s = sample_of(hil_sensor(40_000, bits))
    assert isinstance(s, ImuSample) and s.time_usec == 40_000
    assert s.accel == ((0.5, -0.25, -9.75) if "a" in present else None)
    assert s.gyro == ((0.125, 0.0, -0.5) if "g" in present else None)
    assert s.mag == ((0.25, 0.0, 0.5) if "m" in present else None)
    assert s.pressure_hpa == (1013.25 if "p" in present else None)


def test_odometry_is_truth_or_dvl_by_its_frame_and_nothing_in_another():
    truth = sample_of(odometry(20_000, mavlink.MAV_FRAME_LOCAL_NED))
    assert truth == TruthSample(20_000, (0.5, -1.5, 2.0), (1.0, 0.0, 0.25), (0.01, 0.02, 0.03), (1.0, 0.0, 0.0, 0.0))
    dvl = sample_of(odometry(20_000, mavlink.MAV_FRAME_BODY_FRD, quality=90))
    assert dvl == DvlSample(20_000, (1.0, 0.0, 0.25), 90, 0.0004, True)
    assert sample_of(odometry(0, mavlink.MAV_FRAME_BODY_FRD, child=mavlink.MAV_FRAME_LOCAL_NED)).body_frame is False
    assert sample_of(odometry(0, mavlink.MAV_FRAME_BODY_NED)) is None
    gps = mavlink.MAVLink_hil_gps_message(60_000, 3, 434500000, 39500000, 0, 100, 100, 0, 0, 0, 0, 0, 10)
    assert sample_of(gps) == GnssSample(60_000, 3, 434500000, 39500000)
    state = mavlink.MAVLink_hil_state_quaternion_message(0, [1, 0, 0, 0], 0, 0, 0, 434500000, 39500000, 0,
                                                         0, 0, 0, 0, 0, 0, 0, 0)
    assert sample_of(state) == OriginSample(434500000, 39500000)
    for msg in (mavlink.MAVLink_heartbeat_message(12, 0, 0, 0, 3, 3),
                mavlink.MAVLink_statustext_message(4, b"hi", 0, 0)):
        assert sample_of(msg) is None


@pytest.mark.parametrize("name", estimators.NAMES)
def test_each_estimator_has_every_member_the_core_relies_on(name):
    est = estimators.build(name)
    members = {*estimators.Estimator.__annotations__, "health", "update", "reset"}
    assert [m for m in sorted(members) if not hasattr(est, m)] == []
    assert est.update(None) is False and est.update(sample_of(hil_sensor(0, 0))) in (True, False)
    est.reset()


def test_each_estimator_ignores_the_others_samples():
    truth, sensors = estimators.build("truth"), estimators.build("sensors")
    assert not sensors.update(sample_of(odometry(0, mavlink.MAV_FRAME_LOCAL_NED))) and sensors.observation is None
    assert not truth.update(sample_of(hil_sensor(0, 0x3FF))) and truth.observation is None
    assert truth.update(sample_of(odometry(0, mavlink.MAV_FRAME_LOCAL_NED)))
    assert truth.observation.depth == 2.0 and truth.rejected == sensors.rejected == 0


def test_the_core_is_a_mission_host_and_a_copy_reports_its_own_state():
    core = AutopilotCore()
    members = {*MissionHost.__annotations__, "in_auto", "text"}
    assert [m for m in sorted(members) if not hasattr(core, m)] == []
    core.handle_message(SIM, odometry(0, mavlink.MAV_FRAME_LOCAL_NED))
    core.handle_message(SIM, hil_sensor(0, 0x3FF))
    twin = copy.deepcopy(core)
    twin.armed = True
    # The telemetry builders take the core they are called for: the copy's heartbeat says armed.
    assert twin.build("HEARTBEAT")[0].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert not core.build("HEARTBEAT")[0].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def protocol_members(protocol) -> set[str]:
    """A Protocol's own members: its annotated attributes, methods and properties."""
    methods = [name for name, value in vars(protocol).items()
               if not name.startswith("__") and (callable(value) or isinstance(value, property))]
    return {*protocol.__annotations__, *methods}


@pytest.mark.parametrize("protocol", [GcsHost, GuidedHost, Reported], ids=lambda p: p.__name__)
def test_the_core_has_every_member_the_gcs_protocol_and_the_telemetry_use(protocol):
    """What the GCS protocol, a reposition and the telemetry builders are given instead of the whole core;
    mypy checks the types (autopilot.core passes itself as each), this the names at run time."""
    core = AutopilotCore()
    members = protocol_members(protocol)
    assert len(members) >= 8 and [m for m in sorted(members) if not hasattr(core, m)] == []
