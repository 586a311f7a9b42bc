"""An autopilot Observation from the few fields a test sets; the others: at the origin, level, at rest."""
from functools import lru_cache

from autopilot.estimation.observation import Observation

AT_REST = Observation(time_usec=0, north=0.0, east=0.0, depth=0.0, roll=0.0, pitch=0.0, yaw=0.0, u=0.0,
                      v=0.0, w=0.0, p=0.0, q=0.0, r=0.0, quaternion=(1.0, 0.0, 0.0, 0.0))


def observation(**fields) -> Observation:
    return AT_REST._replace(**fields)


@lru_cache(maxsize=1)
def _perfect():
    """The perfect suite's file, read once: parsing its TOML was 63 % of a closed-loop test's CPU when
    read every frame (the suite itself is still made anew each frame, so every call samples afresh)."""
    from taipan_sitl.sensing.sensors import load_sensors

    return load_sensors("perfect")


def perfect_suite(model):
    """A fresh perfect suite for `model`'s world: what taipan_sitl.frames.frame_messages builds when given
    none, without reading its file again."""
    from taipan_sitl.sensing.sensors import SensorSuite

    return SensorSuite(_perfect(), 0, model.environment.surface)


@lru_cache(maxsize=2)
def _shared_suite(surface: bool):
    """One perfect suite a kind of world, for frames whose sensor messages nobody reads (`truth`): making a
    suite draws its first block of noise for every stream, ~0.9 ms, which was 80 % of a closed-loop test's
    CPU when made every frame."""
    from taipan_sitl.sensing.sensors import SensorSuite

    return SensorSuite(_perfect(), 0, surface)


def _frame(model, state, command, time_usec: int, suite=None) -> list:
    """The simulator's frame for `state` (taipan_sitl.frames, the perfect suite: exact measurements)."""
    import numpy as np

    from taipan_sitl.frames import frame_messages

    return frame_messages(model, np.asarray(state, dtype=float), np.asarray(command, dtype=float), time_usec,
                          perfect_suite(model) if suite is None else suite)


def truth(model, state, time_usec: int = 0) -> Observation:
    """What the autopilot's truth estimator observes of `state`: the simulator's truth ODOMETRY of it
    (velocities over the ground) through GroundTruthEstimator, as a lockstep run has it. The estimator reads
    only HIL_STATE_QUATERNION and the truth ODOMETRY, which no sensor makes: the frame's suite is a shared
    one, so its sensor messages may be stale (`accelerometer` samples a fresh one)."""
    from autopilot.estimation.sim_samples import sample_of
    from autopilot.estimation.truth_estimator import GroundTruthEstimator

    estimator = GroundTruthEstimator()
    frame = _frame(model, state, model.trim_command(), time_usec, _shared_suite(model.environment.surface))
    for msg in frame:
        sample = sample_of(msg)
        if sample is not None:
            estimator.update(sample)
    return estimator.observation


def accelerometer(model, state, command, time_usec: int = 0) -> tuple[float, float, float]:
    """The accelerometer's reading of `state` under `command`, m/s^2 in body axes: the simulator's
    HIL_SENSOR of it (the perfect suite: the specific force itself)."""
    sensor = _frame(model, state, command, time_usec)[-1]
    return sensor.xacc, sensor.yacc, sensor.zacc
