"""The bare lockstep exchange: what two Python processes speaking pymavlink over loopback UDP cost per
simulation step, with none of the simulator's or the autopilot's own work (no physics, no control, no
recording). It is the floor `taipan run` is measured against (benchmarks/bench_lockstep.py).

    python benchmarks/bench_exchange.py [--steps 20000] [--rate 50] [--repeats 5] [--json]

Per step the "simulator" (this process) sends what the SITL sends on the sim link of the realistic
world (taipan_sitl.process frame_messages): HIL_STATE_QUATERNION, the truth ODOMETRY, the DVL's ODOMETRY
when it samples (5 Hz, taipan_sitl/sensors/default.toml) and HIL_SENSOR last, each in its own datagram,
plus a HEARTBEAT once per simulated second; the "autopilot" (a child process) parses every datagram
with pymavlink and answers each HIL_SENSOR with a HIL_ACTUATOR_CONTROLS echoing its time_usec, which
the simulator waits for before the next step. Messages are built and packed every step, as the real
processes build theirs. Reported: wall microseconds per step (median of the repeats), steps per second
and the real-time factor at `--rate`.
"""
from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import socket
import statistics
import sys
import time

from pymavlink.dialects.v20 import common as mavlink

from taipan_sitl.sensing.time_units import USEC   # the simulator's frames, on its clock

DVL_RATE_HZ = 5.0            # taipan_sitl/sensors/default.toml [dvl] rate_hz
NAN21 = [math.nan] * 21
STOP_USEC = 2**64 - 1              # a HIL_SENSOR with this time tells the answerer to exit


def _mav(system: int, component: int) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    mav.robust_parsing = True
    return mav


def autopilot_side(port_pipe) -> None:
    """Child: parse every datagram, answer each HIL_SENSOR, exit on the stop frame."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    port_pipe.send(sock.getsockname()[1])
    mav = _mav(1, mavlink.MAV_COMP_ID_AUTOPILOT1)
    while True:
        data, sender = sock.recvfrom(65535)
        for msg in mav.parse_buffer(data) or ():
            if msg.get_type() != "HIL_SENSOR":
                continue
            if msg.time_usec == STOP_USEC:
                return
            answer = mavlink.MAVLink_hil_actuator_controls_message(
                msg.time_usec, [0.1, 0.0, 0.5] + [0.0] * 13, mavlink.MAV_MODE_FLAG_HIL_ENABLED, 0)
            sock.sendto(answer.pack(mav), sender)


def frame(t_us: int, dvl: bool) -> list:
    """One frame's messages, the sim link's (values are a level vehicle at 2 m, 1 m/s)."""
    q = [1.0, 0.0, 0.0, 0.0]
    out = [
        mavlink.MAVLink_hil_state_quaternion_message(t_us, q, 0.0, 0.0, 0.0, 435200000, 39300000, -2000,
                                                     100, 0, 0, 100, 100, 0, 0, -1000),
        mavlink.MAVLink_odometry_message(t_us, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                                         1.0, 0.0, 2.0, q, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, NAN21, NAN21, 0,
                                         mavlink.MAV_ESTIMATOR_TYPE_MOCAP, 100),
    ]
    if dvl:
        out.append(mavlink.MAVLink_odometry_message(
            t_us, mavlink.MAV_FRAME_BODY_FRD, mavlink.MAV_FRAME_BODY_FRD, math.nan, math.nan, math.nan,
            [math.nan] * 4, 1.0, 0.0, 0.0, math.nan, math.nan, math.nan, NAN21, [0.0] * 21, 0,
            mavlink.MAV_ESTIMATOR_TYPE_UNKNOWN, 100))
    out.append(mavlink.MAVLink_hil_sensor_message(t_us, 0.0, 0.0, -9.80665, 0.0, 0.0, 0.0, 0.239, 0.006,
                                                  0.399, 1214.4, 0.0, -2.0, 15.0, 0x1BFF, 0))
    return out


def exchange(steps: int, rate_hz: float) -> float:
    """Wall seconds of `steps` lockstep steps between this process and a fresh answerer process."""
    parent_end, child_end = multiprocessing.Pipe()
    child = multiprocessing.Process(target=autopilot_side, args=(child_end,), daemon=True)
    child.start()
    port = parent_end.recv()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.connect(("127.0.0.1", port))
    mav = _mav(1, mavlink.MAV_COMP_ID_IMU)
    dvl_every = max(1, round(rate_hz / DVL_RATE_HZ))
    beat_every = max(1, round(rate_hz))
    try:
        started = time.perf_counter()
        for k in range(steps):
            t_us = round(k * USEC / rate_hz)
            if k % beat_every == 0:
                sock.send(mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                    mavlink.MAV_STATE_ACTIVE, 3).pack(mav))
            for msg in frame(t_us, k % dvl_every == 0):
                sock.send(msg.pack(mav))
            while True:  # the answer echoing t_us
                answered = False
                for msg in mav.parse_buffer(sock.recv(65535)) or ():
                    answered |= msg.get_type() == "HIL_ACTUATOR_CONTROLS" and msg.time_usec == t_us
                if answered:
                    break
        elapsed = time.perf_counter() - started
        sock.send(frame(STOP_USEC, False)[-1].pack(mav))
    finally:
        child.join(5.0)
        if child.is_alive():
            child.terminate()
        sock.close()
    return elapsed


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--rate", type=float, default=50.0, help="simulation rate (Hz): timestamps, DVL")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    us = [exchange(args.steps, args.rate) / args.steps * 1e6 for _ in range(args.repeats)]
    median = statistics.median(us)
    result = {"rate_hz": args.rate, "steps": args.steps, "us_per_step": us, "median_us_per_step": median,
              "steps_per_s": 1e6 / median, "realtime_factor": 1e6 / median / args.rate, "cpus": os.cpu_count()}
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"bare exchange at {args.rate:g} Hz: {median:.0f} us per step (repeats "
              f"{', '.join(f'{u:.0f}' for u in us)}), {result['steps_per_s']:.0f} steps/s, "
              f"{result['realtime_factor']:.1f}x real time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
