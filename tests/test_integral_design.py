"""taipan.design.integral_design: the chattering integral variants' switching gains bounded by the limit
cycle the describing function predicts on the vehicle's realistic world (docs/controllers.md "Switching
gains for the hold"), and the hold they give on remus100 and taipan-physical."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from autopilot.laws.controllers import make_controller
from taipan.comparison.scenarios import SCENARIOS
from designs import design_of
from taipan.design import integral_design as idg
from taipan.design import limit_cycle_check as lcc
from taipan.design import limit_cycles as lc
from taipan_sitl.dynamics.environment import Environment
from taipan_sitl.dynamics.model import TaipanModel
from taipan_sitl.files.vehicle import load_vehicle

# One worker designs the three vehicles once for both modules (tests/designs.py): ~2 s a vehicle a worker.
pytestmark = pytest.mark.xdist_group("design")

DESIGNED = ("remus100", "taipan-physical")


def _paper_params() -> dict:
    return {**make_controller("twisting_i", 50.0).params, **make_controller("supertwisting_i", 50.0).params}


@pytest.fixture(scope="module", params=DESIGNED)
def design(request):
    vehicle = load_vehicle(request.param)
    return vehicle, design_of(vehicle)


def test_the_design_delay_is_the_realistic_worlds():
    assert SCENARIOS["realistic"].delay_ms == idg.DESIGN_DELAY_MS


def test_the_linear_chain_gives_the_actuator_describing_functions_cycle_where_nothing_limits_the_fin():
    """taipan2003, the paper's Vm 0.25, VM 0.8 and W, supertwisting_i's STI_LAMBDA, 20 ms, no play: the full
    actuator chain's balance (limit_cycles.predict: 8.1 deg at 0.74 Hz for twisting, rate limit not
    reached) and the linear lag's agree."""
    vehicle, params = load_vehicle("taipan2003"), _paper_params()
    loop = lc.Loop.of(vehicle, params, 1, 50.0)
    act = lc.Actuator.of(TaipanModel(vehicle, environment=Environment(buoyancy_trim=0.005)))
    tau = vehicle.params["servo_tau"]
    linear = {"twisting_i": idg.twisting_cycle(loop, tau, params["TW_VM"], params["TW_VMAX"]),
              "supertwisting_i": idg.super_twisting_cycle(loop, tau, params["ST_W"], params["STI_LAMBDA"],
                                                          params["ST_RHO"], params["ST_SIGMA0"])}
    for law, cycle in linear.items():
        full = lc.predict(law, params, loop, act, min_hz=lc.surface_hz(loop))   # the law's own cycle, above the surface
        assert cycle.frequency_hz == pytest.approx(full.frequency_hz, rel=0.01)
        assert cycle.sigma_amplitude == pytest.approx(full.sigma_amplitude, rel=0.02)
        assert cycle.fin_amplitude_deg == pytest.approx(full.fin_first_harmonic_deg, rel=0.02)
    assert linear["twisting_i"].fin_amplitude_deg == pytest.approx(8.1, abs=0.1)


def test_the_cycle_scales_with_the_gains_and_keeps_its_frequency():
    """The homogeneity the rule rests on: twisting (c Vm, c VM), super-twisting (c W, sqrt(c) lambda) with
    no sigma0 cap: every amplitude times c, the frequency unchanged."""
    vehicle, params = load_vehicle("remus100"), _paper_params()
    params.update(design_of(vehicle)["params"])
    loop, tau = lc.Loop.of(vehicle, params, 1, 50.0), vehicle.params["servo_tau"]
    for c in (0.1, 3.0):
        pairs = [(idg.twisting_cycle(loop, tau, 0.2, 0.9), idg.twisting_cycle(loop, tau, 0.2 * c, 0.9 * c)),
                 (idg.super_twisting_cycle(loop, tau, 0.3, 1.0, 0.5, math.inf),
                  idg.super_twisting_cycle(loop, tau, 0.3 * c, math.sqrt(c), 0.5, math.inf))]
        for one, scaled in pairs:
            assert scaled.frequency_hz == pytest.approx(one.frequency_hz, rel=1e-6)
            for field in ("sigma_amplitude", "depth_amplitude_m", "fin_amplitude_deg", "fin_rate_deg_s"):
                assert getattr(scaled, field) == pytest.approx(c * getattr(one, field), rel=1e-5)


def test_phi_covered_is_where_levants_conditions_become_equalities():
    gm, gM = 1.7, 2.5
    vm, vM = 0.2, 0.9
    phi = idg.twisting_phi(gm, gM, vm, vM)
    assert phi == pytest.approx(min(gm * vm, (gm * vM - gM * vm) / 2.0))
    assert idg.twisting_phi(gm, gM, 0.2, 0.2) == 0.0             # VM / Vm below Gamma_M / Gamma_m: nothing
    w, lam = 0.3, 1.1
    phi = idg.super_twisting_phi(gm, gM, w, lam)
    assert 0.0 < phi < min(gm * w, w)
    assert lam ** 2 == pytest.approx(4 * phi * gM * (w + phi) / (gm ** 3 * (w - phi)), rel=1e-9)


def test_levants_gains_cover_the_envelopes_phi_and_the_flown_ones_are_within_budget(design):
    vehicle, laws = design
    p, r = laws["params"], laws["report"]
    b, levant, hold = r["bounds"], r["levant_gains"], r["hold_gains"]
    assert idg.twisting_phi(b["gamma_m"], b["gamma_M"], levant["TW_VM"], levant["TW_VMAX"]) > b["phi"]
    assert idg.super_twisting_phi(b["gamma_m"], b["gamma_M"], levant["ST_W"], levant["ST_LAMBDA"]) > b["phi"]
    rate_budget = idg.RATE_SHARE * vehicle.params["rate_max_deg_s"]
    excess = lambda c: max(c["depth_amplitude_m"] / idg.DEPTH_AMPLITUDE_M, c["fin_rate_deg_s"] / rate_budget)  # noqa: E731
    st = hold["super_twisting"]
    assert st["levant"] is None or excess(st["levant"]) > 1.0
    assert excess(st["flown"]) == pytest.approx(1.0, abs=1e-3)    # on the budget: no gain left unused
    assert 0.0 < st["phi_covered"] < b["phi"]
    assert p["ST_W"] < levant["ST_W"] and p["ST_LAMBDA"] < levant["ST_LAMBDA"]
    # twisting: with the noise no gains meet the budget (docs); the flown cycle is the smallest found,
    # smaller than Levant's, at gains below Levant's
    tw = hold["twisting"]
    assert tw["levant_with_noise"] is None or excess(tw["flown"]) < excess(tw["levant_with_noise"])
    assert 1.0 < excess(tw["flown"]) < 3.0
    assert p["TW_VM"] < levant["TW_VM"] and p["TW_VMAX"] < levant["TW_VMAX"]
    assert tw["phi_covered"] == pytest.approx(idg.twisting_phi(b["gamma_m"], b["gamma_M"], p["TW_VM"], p["TW_VMAX"]))


def test_the_flown_gains_are_the_best_of_their_neighbours():
    """Super-twisting: other shapes lambda / sqrt(W) (x 0.7, x 1.4) scaled to the same budget cover less Phi.
    Twisting: with the noise, half the gains or a shape VM / Vm 0.7 times as large predict a larger cycle."""
    vehicle = load_vehicle("remus100")
    laws = design_of(vehicle)
    p, b = laws["params"], laws["report"]["bounds"]
    gm, gM = b["gamma_m"], b["gamma_M"]
    loop, tau = lc.Loop.of(vehicle, {**_paper_params(), **p}, 1, 50.0), vehicle.params["servo_tau"]
    rate = vehicle.params["rate_max_deg_s"]
    best_st = idg.super_twisting_phi(gm, gM, p["ST_W"], p["ST_LAMBDA"])
    beta = p["ST_LAMBDA"] / math.sqrt(p["ST_W"])
    for k in (0.7, 1.4):
        scale = 1.0 / idg._excess(idg.super_twisting_cycle(loop, tau, 1.0, k * beta, 0.5, math.inf), rate)
        assert idg.super_twisting_phi(gm, gM, scale, k * beta * math.sqrt(scale)) < best_st
    noise = idg.estimator_noise(loop.S)
    flown = idg._excess(idg.noisy_twisting_cycle(loop, tau, p["TW_VM"], p["TW_VMAX"], noise), rate)
    for vm, vM in ((p["TW_VM"] / 2, p["TW_VMAX"] / 2), (p["TW_VM"], 0.7 * p["TW_VMAX"])):
        assert idg._excess(idg.noisy_twisting_cycle(loop, tau, vm, vM, noise), rate) > flown


def test_the_noise_widens_and_slows_the_twisting_cycle():
    """The random-input describing function: 4 / (pi A) without noise, sqrt(2 / pi) / n in the noise; the
    noisy cycle of the flown gains is larger and slower than the noise-free one."""
    assert idg.noisy_relay_gain(0.3, 0.0) == pytest.approx(4.0 / (math.pi * 0.3))
    assert idg.noisy_relay_gain(0.3, 1e-6) == pytest.approx(4.0 / (math.pi * 0.3), rel=1e-4)
    assert idg.noisy_relay_gain(1e-4, 1.0) == pytest.approx(math.sqrt(2.0 / math.pi), rel=1e-4)
    hold = design_of(load_vehicle("remus100"))["report"]["hold_gains"]["twisting"]
    noisy, clean = hold["flown"], hold["flown_without_noise"]
    assert noisy["sigma_amplitude"] > 1.5 * clean["sigma_amplitude"]
    assert noisy["frequency_hz"] < clean["frequency_hz"]


HOLD_SEEDS = {"pid": 0, "smc_i": 1, "twisting_i": 2, "supertwisting_i": 3}   # one seed per law (docs: 0-3 each)
HOLD_S = 120.0


@pytest.mark.slow
@pytest.mark.parametrize("vehicle_name", DESIGNED)
@pytest.mark.parametrize("law", list(HOLD_SEEDS))
def test_the_integral_variants_hold_two_metres_within_a_centimetre_in_the_realistic_world(vehicle_name, law):
    """The realistic world (sensors through SensorEstimator, 20 ms, 0.5 % light, current), the vehicle's
    designed gains, 120 s: mean |z - 2| over the last 30 s under 1 cm."""
    from taipan.comparison.inprocess import make_plant, run_one

    scenario = dataclasses.replace(SCENARIOS["realistic"], duration_s=HOLD_S, seed=HOLD_SEEDS[law])
    tr = run_one(make_plant(load_vehicle(vehicle_name), scenario, "saturated"), scenario, law, "saturated")
    tail = tr.t >= tr.t[-1] - 30.0
    assert np.abs(tr.z[tail] - 2.0).mean() < 0.01


@pytest.mark.slow
def test_the_noisy_prediction_is_the_realistic_worlds_twisting_cycle_and_its_noise_the_estimators():
    """remus100, realistic world, seed 1, 90 s, designed gains: the fin's first harmonic (sqrt 2 x its std
    over the last 30 s) and dominant frequency against the noisy prediction (measured 6.1 against 7.3 deg,
    0.67 against 0.65 Hz; taipan-physical 8.0 against 7.4 deg, 0.50 against 0.56 Hz), and the estimator's
    errors against NOISE_STD and NOISE_DIFF_STD (measured within 26 %; the sample differences within 8 %)."""
    from taipan.comparison.inprocess import make_plant, run_one

    vehicle = load_vehicle("remus100")
    scenario = dataclasses.replace(SCENARIOS["realistic"], duration_s=90.0, seed=1)
    tr = run_one(make_plant(vehicle, scenario, "saturated"), scenario, "twisting_i", "saturated")
    predicted = design_of(vehicle)["report"]["hold_gains"]["twisting"]["flown"]
    _, hz = lcc.simulated(tr)
    fin = np.degrees(tr.delta_s[tr.t >= tr.t[-1] - 30.0])
    assert math.sqrt(2.0) * fin.std() == pytest.approx(predicted["fin_amplitude_deg"], rel=0.25)
    assert hz == pytest.approx(predicted["frequency_hz"], rel=0.15)
    e, after = tr.estimation_error, tr.t > 40.0
    errors = np.stack([e["w_est_error"], e["q_est_error"], e["theta_est_error"], e["z_est_error"]], axis=1)[after]
    assert errors.std(axis=0) == pytest.approx(idg.NOISE_STD, rel=0.35)
    assert np.diff(errors, axis=0).std(axis=0) == pytest.approx(idg.NOISE_DIFF_STD, rel=0.15)
