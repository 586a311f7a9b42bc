"""The describing-function prediction of the chattering variants' limit cycles (taipan.design.limit_cycles,
docs/controllers.md "Limit cycles predicted") against the in-process closed loop."""
import math

import pytest

from taipan.design import limit_cycle_check as lcc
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
    r = lcc.compare_case(load_vehicle("taipan2003"), law, with_play, delay_ms)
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
        params = {**make_controller("supertwisting_i", 50.0).params, "STI_LAMBDA": lam}
        chattering.append(lc.predict("supertwisting_i", params, lc.Loop.of(vehicle, params, 1, 50.0), act)
                          .chattering_deg_s)
    assert chattering[0] == pytest.approx(33.4, abs=1.0) and chattering[1] == pytest.approx(19.7, abs=1.0)


@pytest.mark.slow   # some twenty harmonic balances (~40 s)
def test_supertwisting_i_lambda_default_is_the_derived_one():
    """STI_LAMBDA's default is what taipan.design.limit_cycles.derived_sti_lambda computes on taipan2003
    with the paper's W, rho, sigma0 (docs/controllers.md "supertwisting_i's own lambda"): the paper's
    lambda = 1 predicts a cycle beyond half the servo's rate, the derived one within it, and a lambda a
    hundredth larger beyond it (the largest that fits)."""
    from autopilot.laws.controllers import make_controller
    from autopilot.laws.integral_laws import STI_LAMBDA_DEFAULT

    vehicle = load_vehicle("taipan2003")
    params = make_controller("supertwisting_i", 50.0).params
    lam, cycle = lc.derived_sti_lambda(vehicle, {**params, "ST_LAMBDA": 1.0})
    assert lam == STI_LAMBDA_DEFAULT == params["STI_LAMBDA"]
    assert cycle["within"] and cycle["peak_rate_deg_s"] <= 30.0 and cycle["budget_deg_s"] == pytest.approx(30.0)
    loop, act = lc.design_loop(vehicle, params)
    assert not lc.design_cycle(vehicle, {**params, "STI_LAMBDA": 1.0}, loop, act)["within"]
    assert not lc.design_cycle(vehicle, {**params, "STI_LAMBDA": lam + 0.01}, loop, act)["within"]
    assert cycle["chattering_deg_s"] < 20.0     # the acceptance's 30 deg/s less the noise's few (measured 2-3)


def test_balance_above_the_surface_skips_the_stop_to_stop_solution():
    """With lambda 0.5 and the fin_play scenario's play the unbounded search lands on a 20 deg, 0.07 Hz
    balance (the fin from stop to stop, which no run shows); sought above the surface's fastest pole
    (0.11 Hz) the balance is the chattering cycle, 1-2 Hz and a few degrees."""
    from dataclasses import replace

    from autopilot.laws.controllers import make_controller
    from taipan.comparison.inprocess import make_plant
    from taipan.comparison.scenarios import get_scenario

    vehicle = load_vehicle("taipan2003")
    plant = make_plant(vehicle, replace(get_scenario("fin_play"), sensors=None, estimator="truth"), "saturated")
    params = {**make_controller("supertwisting_i", 50.0).params, "STI_LAMBDA": 0.5}
    loop, act = lc.Loop.of(vehicle, params, 1, 50.0), lc.Actuator.of(plant.model)
    assert lc.surface_hz(loop) == pytest.approx(0.7 / (2.0 * math.pi), rel=1e-3)
    slow = lc.predict("supertwisting_i", params, loop, act)
    fast = lc.predict("supertwisting_i", params, loop, act, min_hz=lc.surface_hz(loop))
    assert slow.frequency_hz < 0.1 and slow.fin_amplitude_deg > 19.0
    assert 1.0 < fast.frequency_hz < 2.0 and 2.0 < fast.fin_amplitude_deg < 5.0


@pytest.mark.slow   # five in-process runs of 120 simulated seconds
@pytest.mark.parametrize("law, params, chatters", [("pid", {}, False), ("smc_i", {}, False), ("twisting_i", {}, False),
                                                   ("supertwisting_i", {}, False),
                                                   ("supertwisting_i", {"STI_LAMBDA": 1.0}, True)])
def test_fin_play_holds_two_centimetres_and_chatters_below_thirty_deg_s(law, params, chatters):
    """docs/controllers.md "Fin play", over the last 30 s of the fin_play scenario (realistic world, 0.5 deg
    backlash + 0.25 deg deadband), seed 0: truth p95 |z - 2| < 2 cm (measured 2.5-9.5 mm) and chattering
    below 30 deg/s (measured 3.1-22.6) for every integral variant; supertwisting_i meets the chattering
    only with its own lambda (the paper's lambda 1: 38.5 deg/s)."""
    import numpy as np

    from taipan.comparison.inprocess import make_plant, run_one
    from taipan.comparison.scenarios import get_scenario, with_seed
    from taipan.comparison.seeds import seed_figures

    scenario = with_seed(get_scenario("fin_play"), 0)
    tr = run_one(make_plant(load_vehicle("taipan2003"), scenario, "saturated"), scenario, law, "saturated",
                 params=params or None)
    last = tr.t >= tr.t[-1] - 30.0
    assert np.percentile(np.abs(tr.z[last] - 2.0), 95) < 0.02
    assert (seed_figures(tr)["chattering_deg_s"] > 30.0) == chatters


@pytest.mark.parametrize("rho", [0.5, 0.3, 0.9])
@pytest.mark.parametrize("sigma0", [math.inf, 0.02, 1e-4])
def test_the_root_terms_closed_form_first_harmonic_is_the_quadrature(rho, sigma0):
    """harmonic.root_term_gain (an incomplete beta function) against the integral it stands for, taken by
    quadrature to 1e-13 on each side of the saturation's kinks; the amplitudes span the flat top's cases."""
    from scipy import integrate

    from taipan.design.harmonic import root_term_gain

    for a in (1e-5, 3e-3, 0.02, 0.5, 7.0):
        kinks = [math.asin(sigma0 / a), math.pi - math.asin(sigma0 / a)] if a > sigma0 else []
        edges = [0.0, *kinks, math.pi]
        integral = sum(integrate.quad(lambda th: min(a * math.sin(th), sigma0) ** rho * math.sin(th), lo, hi,
                                      epsabs=0.0, epsrel=1e-13, limit=200)[0] for lo, hi in zip(edges, edges[1:]))
        assert root_term_gain(a, 1.3, rho, sigma0) == pytest.approx(2.0 * 1.3 * integral / (math.pi * a), rel=1e-11)
