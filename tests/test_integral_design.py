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
from taipan.design import gains
from taipan.design import integral_design as idg
from taipan.design import limit_cycles as lc
from taipan_sitl.dynamics.environment import Environment
from taipan_sitl.dynamics.model import TaipanModel
from taipan_sitl.files.vehicle import load_vehicle

DESIGNED = ("remus100", "taipan-physical")


def _paper_params() -> dict:
    return {**make_controller("twisting_i", 50.0).params, **make_controller("supertwisting_i", 50.0).params}


@pytest.fixture(scope="module", params=DESIGNED)
def design(request):
    vehicle = load_vehicle(request.param)
    return vehicle, gains.design_laws(vehicle)


def test_the_design_delay_is_the_realistic_worlds():
    assert SCENARIOS["realistic"].delay_ms == idg.DESIGN_DELAY_MS


def test_the_linear_chain_gives_the_actuator_describing_functions_cycle_where_nothing_limits_the_fin():
    """taipan2003, the paper's Vm 0.25, VM 0.8 and W, lambda, 20 ms, no play: the full actuator chain's
    balance (limit_cycles.predict: 8.1 deg at 0.74 Hz, 3.6 deg at 2.3 Hz, rate limit not reached) and the
    linear lag's agree."""
    vehicle, params = load_vehicle("taipan2003"), _paper_params()
    loop = lc.Loop.of(vehicle, params, 1, 50.0)
    act = lc.Actuator.of(TaipanModel(vehicle, environment=Environment(buoyancy_trim=0.005)))
    tau = vehicle.params["servo_tau"]
    linear = {"twisting_i": idg.twisting_cycle(loop, tau, params["TW_VM"], params["TW_VMAX"]),
              "supertwisting_i": idg.super_twisting_cycle(loop, tau, params["ST_W"], params["ST_LAMBDA"],
                                                          params["ST_RHO"], params["ST_SIGMA0"])}
    for law, cycle in linear.items():
        full = lc.predict(law, params, loop, act)
        assert cycle.frequency_hz == pytest.approx(full.frequency_hz, rel=0.01)
        assert cycle.sigma_amplitude == pytest.approx(full.sigma_amplitude, rel=0.02)
        assert cycle.fin_amplitude_deg == pytest.approx(full.fin_first_harmonic_deg, rel=0.02)
    assert linear["twisting_i"].fin_amplitude_deg == pytest.approx(8.1, abs=0.1)


def test_the_cycle_scales_with_the_gains_and_keeps_its_frequency():
    """The homogeneity the rule rests on: twisting (c Vm, c VM), super-twisting (c W, sqrt(c) lambda) with
    no sigma0 cap: every amplitude times c, the frequency unchanged."""
    vehicle, params = load_vehicle("remus100"), _paper_params()
    params.update(gains.design_laws(vehicle)["params"])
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
    for law in ("twisting", "super_twisting"):
        assert hold[law]["levant"] is None or (hold[law]["levant"]["depth_amplitude_m"] > idg.DEPTH_AMPLITUDE_M
                                               or hold[law]["levant"]["fin_rate_deg_s"] > rate_budget)
        flown = hold[law]["flown"]
        assert flown["depth_amplitude_m"] <= idg.DEPTH_AMPLITUDE_M * (1 + 1e-6)
        assert flown["fin_rate_deg_s"] <= rate_budget * (1 + 1e-6)
        assert max(flown["depth_amplitude_m"] / idg.DEPTH_AMPLITUDE_M, flown["fin_rate_deg_s"] / rate_budget) \
            == pytest.approx(1.0, abs=1e-3)                        # on the budget: no gain left unused
        assert 0.0 < hold[law]["phi_covered"] < b["phi"]
    assert p["TW_VM"] < levant["TW_VM"] and p["TW_VMAX"] < levant["TW_VMAX"]
    assert p["ST_W"] < levant["ST_W"] and p["ST_LAMBDA"] < levant["ST_LAMBDA"]
    assert hold["twisting"]["phi_covered"] == pytest.approx(
        idg.twisting_phi(b["gamma_m"], b["gamma_M"], p["TW_VM"], p["TW_VMAX"]))


def test_the_flown_shape_covers_the_most_phi_the_budget_leaves():
    """Other shapes scaled to the same budget cover less: VM / Vm x 0.7 and x 1.4, lambda / sqrt(W) the same."""
    vehicle = load_vehicle("remus100")
    laws = gains.design_laws(vehicle)
    p, b = laws["params"], laws["report"]["bounds"]
    gm, gM = b["gamma_m"], b["gamma_M"]
    loop, tau = lc.Loop.of(vehicle, {**_paper_params(), **p}, 1, 50.0), vehicle.params["servo_tau"]
    rate = vehicle.params["rate_max_deg_s"]
    best_tw = idg.twisting_phi(gm, gM, p["TW_VM"], p["TW_VMAX"])
    best_st = idg.super_twisting_phi(gm, gM, p["ST_W"], p["ST_LAMBDA"])
    beta = p["ST_LAMBDA"] / math.sqrt(p["ST_W"])
    for k in (0.7, 1.4):
        ratio = k * p["TW_VMAX"] / p["TW_VM"]
        scale = 1.0 / idg._excess(idg.twisting_cycle(loop, tau, 1.0, ratio), rate)
        assert idg.twisting_phi(gm, gM, scale, scale * ratio) < best_tw
        scale = 1.0 / idg._excess(idg.super_twisting_cycle(loop, tau, 1.0, k * beta, 0.5, math.inf), rate)
        assert idg.super_twisting_phi(gm, gM, scale, k * beta * math.sqrt(scale)) < best_st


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
