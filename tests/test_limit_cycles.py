"""The describing-function prediction of the chattering variants' limit cycles (taipan.design.limit_cycles,
docs/controllers.md "Limit cycles predicted") against the in-process closed loop."""
import math

import pytest

from taipan.design import limit_cycles as lc
from taipan_sitl.files.vehicle import load_vehicle


def test_actuator_describing_function_is_the_servo_lag_when_nothing_limits_it():
    # 1 deg at 1 rad/s: 1 deg/s of rate against 60, no play: the first-order lag 1 / (1 + j w tau) exactly
    act = lc.Actuator(tau=0.1, rate_max=math.radians(60.0), fin_max=math.radians(20.0))
    gain, half_ptp = lc.actuator_response(act, math.radians(1.0), 1.0)
    assert abs(gain - 1.0 / (1.0 + 0.1j)) < 1e-3
    assert half_ptp == pytest.approx(math.radians(1.0) / abs(1.0 + 0.1j), rel=1e-3)


def test_rate_limit_and_play_lower_the_gain_and_add_lag():
    free = lc.Actuator(tau=0.1, rate_max=math.radians(60.0), fin_max=math.radians(20.0))
    played = lc.Actuator(tau=0.1, rate_max=math.radians(60.0), fin_max=math.radians(20.0),
                         deadband=math.radians(0.25), backlash=math.radians(0.5))
    w = 2.0 * math.pi * 2.0   # 2 Hz: 15 deg asks 117 deg/s of the 60 after the lag
    g_free = lc.actuator_response(free, math.radians(15.0), w)[0]
    g_play = lc.actuator_response(played, math.radians(1.0), w)[0]
    linear = 1.0 / (1.0 + 0.1j * w)
    assert abs(g_free) < 0.9 * abs(linear)
    assert abs(g_play) < abs(linear) and math.atan2(g_play.imag, g_play.real) < math.atan2(linear.imag, linear.real)


@pytest.mark.slow   # 4 closed-loop runs of 90 s: the acceptance's figure, on the cycle of the last 30 s
@pytest.mark.parametrize("law, with_play, delay_ms", [("twisting_i", True, 20.0), ("supertwisting_i", True, 20.0),
                                                      ("twisting_i", False, 40.0), ("supertwisting_i", False, 40.0)])
def test_predicted_limit_cycle_matches_the_simulated_one(law, with_play, delay_ms):
    """The acceptance's 20 % on the fin's amplitude (half peak-to-peak over the last 30 s of 90 s, exact
    state, 0.5 % light, the fin_play scenario's play or none); the frequency within 15 % (measured
    -12..+5 % on six cases, docs/controllers.md)."""
    r = lc.compare_case(load_vehicle("taipan2003"), law, with_play, delay_ms)
    assert r["simulated_deg"] > 1.0            # a cycle to predict
    assert r["predicted_deg"] == pytest.approx(r["simulated_deg"], rel=0.20)
    assert r["predicted_hz"] == pytest.approx(r["simulated_hz"], rel=0.15)


def test_supertwisting_chattering_predicted_from_its_own_cycle():
    """docs/controllers.md 'Gauss-Markov current': the loop's own cycle, with the paper's W and lambda,
    already travels more than the acceptance's 30 deg/s; a smaller lambda predicts less."""
    from dataclasses import replace

    from autopilot.laws.controllers import make_controller
    from taipan.comparison.inprocess import make_plant
    from taipan.comparison.scenarios import get_scenario

    vehicle = load_vehicle("taipan2003")
    plant = make_plant(vehicle, replace(get_scenario("gm_current"), sensors=None, estimator="truth"), "saturated")
    act = lc.Actuator.of(plant.model)
    chattering = []
    for lam in (1.0, 0.5):
        params = {**make_controller("supertwisting_i", 50.0).params, "ST_LAMBDA": lam}
        chattering.append(lc.predict("supertwisting_i", params, lc.Loop.of(vehicle, params, 1, 50.0), act)
                          .chattering_deg_s)
    assert chattering[0] == pytest.approx(33.4, abs=1.0) and chattering[1] == pytest.approx(19.7, abs=1.0)
