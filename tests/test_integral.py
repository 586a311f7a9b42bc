"""The integral variants (pid, smc_i, twisting_i, supertwisting_i), their fin-limited anti-windup and the
depth reference model, on the nonlinear model in process, on truth (docs/controllers.md "Integral
variants")."""
import math

import numpy as np
import pytest

from autopilot.laws import design
from autopilot.parameters import params as paramdefs
from autopilot.laws.controllers import (DIVE_PER_RATE, INTEGRAL_K, INTEGRAL_OF, INTEGRAL_S,
                                   PID_G1_DEFAULT, PID_KI_DEFAULT, make_controller)
from autopilot.laws.depth_hold import DepthHold, Setpoint
from observations import observation, truth as observe
from taipan_sitl.dynamics import model as mdl
from taipan_sitl.dynamics.linearize import depth_plane_model
from taipan_sitl.dynamics.environment import Environment
from taipan_sitl.dynamics.model import TaipanModel
from taipan_sitl.dynamics.simulation import Simulation
from taipan_sitl.files.vehicle import load_vehicle

INTEGRAL = tuple(INTEGRAL_OF.values())
VEHICLE = load_vehicle()
NOMINAL = TaipanModel(VEHICLE, ideal_fins=True)


def plant(fraction=0.0, current=0.0):
    """The vehicle trimmed (1 + fraction) x weight of buoyancy (> 0: it wants to rise) in a vertical
    current (m/s, > 0 downward)."""
    return TaipanModel(VEHICLE, environment=Environment(buoyancy_trim=fraction, current_ned=(0.0, 0.0, current)))


def run(name, duration, fraction=0.0, current=0.0, rate=50.0, speed=1.0):
    """2 m step from the surface, saturated fins, cruising at ``speed`` (rpm in proportion, as steady
    speed is); (t, z, fin angle)."""
    model = plant(fraction, current)
    hold = DepthHold(make_controller(name, rate), NOMINAL.cruise_rpm * speed, speed)
    sim = Simulation(model, rate, state=model.trim_state(depth=0.0))
    n = int(round(duration * rate))
    z, fin = np.empty(n), np.empty(n)
    for k in range(n):
        obs = observe(model, sim.state)
        out = hold.step(obs, Setpoint(2.0))
        z[k], fin[k] = obs.depth, sim.state[mdl.FIN_S]
        sim.advance((out.delta_s, out.delta_r, out.rpm))
    return np.arange(n) / rate, z, fin


def last_10s_error(t, z):
    return float(np.abs(z[t >= t[-1] - 10.0] - 2.0).mean())


# --- the gains are the design procedure's ------------------------------------------------------------
def test_defaults_are_the_design_procedures_on_the_vehicle():
    A, B = depth_plane_model(NOMINAL)
    d = design.smc_integral_design(A, B)
    np.testing.assert_allclose(d.K, INTEGRAL_K, atol=1e-5)
    np.testing.assert_allclose(d.S, INTEGRAL_S, atol=1e-5)
    np.testing.assert_allclose(np.sort(d.closed_loop_poles.real), [-0.7, -0.6, -0.5, -0.4, 0.0], atol=1e-8)
    assert d.StB == pytest.approx(design.smc_design(A, B).StB, rel=1e-9)   # the paper's reaching gain
    g1, ki = design.pid_integral_gains(A, B, 12.963, 5.209)
    assert (g1, ki) == (pytest.approx(PID_G1_DEFAULT, abs=1e-3), pytest.approx(PID_KI_DEFAULT, abs=1e-3))
    poles = design.pid_closed_loop_poles(A, B, g1, 12.963, 5.209, ki)
    assert poles.real.max() == pytest.approx(-0.578, abs=2e-3)     # vs -0.056 with the paper's G1 = 2
    # The integral gain needs the larger depth gain: with the paper's G1 = 2 it is unstable (+0.021 +- 0.42j).
    assert design.pid_closed_loop_poles(A, B, 2.0, 12.963, 5.209, ki).real.max() > 0
    np.testing.assert_allclose(design.steady_dive(A, B), DIVE_PER_RATE, atol=1e-5)


def test_supertwisting_i_has_its_own_lambda_and_the_paper_law_keeps_its_own():
    """STI_LAMBDA (docs/controllers.md "supertwisting_i's own lambda") is supertwisting_i's root-term gain:
    the paper's ST_LAMBDA = 1 stays the paper law's, and changing it moves supertwisting only."""
    table = paramdefs.make_param_table()
    assert table.get("ST_LAMBDA") == 1.0 and table.get("STI_LAMBDA") == pytest.approx(0.46)
    assert "ST_LAMBDA" not in make_controller("supertwisting_i").params
    assert "STI_LAMBDA" not in make_controller("supertwisting").params
    with pytest.raises(ValueError):
        table.set("STI_LAMBDA", -0.1)
    x, outs = [0.01, 0.02, 0.03, 2.05], {}
    for name in ("supertwisting", "supertwisting_i"):
        for key, lam in (("ST_LAMBDA", 0.3), ("STI_LAMBDA", 0.3)):
            law = make_controller(name)
            if key in law.params:
                law.set_params({key: lam})
            outs[name, key] = law.step(x, 2.0).delta_s
    # each law moved by its own parameter only (the other one is not among its parameters)
    ref_st, ref_sti = make_controller("supertwisting").step(x, 2.0).delta_s, \
        make_controller("supertwisting_i").step(x, 2.0).delta_s
    assert outs["supertwisting", "ST_LAMBDA"] != ref_st and outs["supertwisting", "STI_LAMBDA"] == ref_st
    assert outs["supertwisting_i", "STI_LAMBDA"] != ref_sti and outs["supertwisting_i", "ST_LAMBDA"] == ref_sti


def test_names_are_appended_to_ctrl_type_and_in_the_parameter_table():
    assert paramdefs.CONTROLLER_NAMES[:5] == ("pd", "smc", "smc_sign", "twisting", "supertwisting")
    assert paramdefs.CONTROLLER_NAMES[5:] == INTEGRAL
    table = paramdefs.make_param_table()
    for n in ("PID_G1", "PID_KI", "SMCI_K1", "SMCI_S5", "FF_FIN", "REF_MODE", "REF_W_MAX", "REF_A_MAX"):
        assert n in table and len(n) <= 16
    assert table.get("FIN_MAX_DEG") == 20.0          # one entry, shared with the output scaling
    with pytest.raises(ValueError):
        table.set("REF_MODE", 3)
    hold = paramdefs.build_depth_hold({**table.values(), "CTRL_TYPE": 6}, 50.0)
    assert hold.controller.NAME == "smc_i" and hold.reference_on


# --- the paper's laws are untouched ------------------------------------------------------------------
@pytest.mark.parametrize("name", ["pd", "smc", "smc_sign", "twisting", "supertwisting"])
def test_paper_laws_through_depth_hold_are_the_bare_laws(name):
    """REF_MODE's default (2) leaves the paper's laws without the reference model: the command is the
    bare controller's on the raw setpoint, bit for bit, and the state has no reference keys."""
    hold = DepthHold(make_controller(name), NOMINAL.cruise_rpm, NOMINAL.u0)
    bare = make_controller(name)
    assert not hold.reference_on
    rng = np.random.default_rng(3)
    for _ in range(200):
        x = rng.normal(0.0, 0.3, 4)
        assert hold.step(observation(w=x[0], q=x[1], pitch=x[2], depth=x[3], u=1.0), Setpoint(2.0)).delta_s == bare.step(x, 2.0).delta_s
    assert hold.get_state() == bare.get_state()


# --- anti-windup tied to the fin limit ------------------------------------------------------------------
@pytest.mark.parametrize("name", INTEGRAL)
def test_integrator_stops_while_the_fin_is_pinned(name):
    """A depth error the fin cannot correct (the command held beyond +FIN_MAX): xi stops at once, and the
    twisting terms stay within the fin limit instead of the paper's 1 rad."""
    c = make_controller(name)
    for _ in range(50):
        c.step([0.0, 0.0, 0.0, 0.0], 2.0)     # 2 m short, the vehicle does not move
    xi = c.get_state()["xi"]
    for _ in range(3000):
        out = c.step([0.0, 0.0, 0.0, 0.0], 2.0)
    assert abs(out.delta_s) >= math.radians(20.0)
    assert c.get_state()["xi"] == pytest.approx(xi, abs=0.05)    # at most the steps before it pinned
    if name in ("twisting_i", "supertwisting_i"):   # their u integrates; the paper's band was 1 rad
        assert abs(out.u) <= math.radians(20.0) + 0.23   # band + ST's u2 (lambda sigma0^rho = 0.224)


def test_bad_input_changes_no_state():
    hold = DepthHold(make_controller("smc_i"), NOMINAL.cruise_rpm, NOMINAL.u0)
    hold.step(observation(u=1.0), Setpoint(2.0))
    before = hold.get_state()
    with pytest.raises(ValueError):
        hold.step(observation(w=math.nan, u=1.0), Setpoint(2.0))
    with pytest.raises(ValueError):
        hold.step(observation(u=1.0), Setpoint(math.inf))
    assert hold.get_state() == before
    hold.set_state(before)
    assert hold.get_state() == before


# --- acceptance on the nonlinear model ---------------------------------------------------------------
@pytest.mark.slow   # 8 runs of 90 s (4500 frames each, ~7 s of CPU): the acceptance figure, not shortened
@pytest.mark.parametrize("name", INTEGRAL)
@pytest.mark.parametrize("case", [dict(fraction=0.005), dict(current=0.05)], ids=["light0.5%", "current"])
def test_integral_variants_hold_two_metres_against_trim_and_current(name, case):
    t, z, fin = run(name, 90.0, **case)
    # Measured: <= 0.5 mm (Twisting's limit cycle), the paper's laws 13-28 cm (light) and 23-48 cm (current).
    assert last_10s_error(t, z) < 0.01
    assert abs(z[-1] - 2.0) < 0.01


@pytest.mark.slow
@pytest.mark.parametrize("name", INTEGRAL)
def test_integral_variants_hold_two_metres_one_percent_light_at_1_2_m_s(name):
    """1 % light needs 18.8 deg of the 20 deg fin just to hold depth at 1 m/s (see the next-but-one
    test); at 1.2 m/s (44 % more fin authority) it is feasible, and the variants hold it to 1 cm."""
    t, z, fin = run(name, 150.0, fraction=0.01, speed=1.2)
    assert last_10s_error(t, z) < 0.01     # measured <= 0.75 mm; paper laws 17-35 cm short
    assert abs(z[-1] - 2.0) < 0.01


@pytest.mark.slow   # 2 runs of 40 s (2000 frames each): the pinned time is the whole dive's
@pytest.mark.parametrize("name", ["smc", "smc_i"])
def test_reference_model_shortens_the_pinned_fin_on_the_paper_step(name):
    t, z, fin = run(name, 40.0)
    pinned = float((np.abs(fin) > math.radians(19.9)).sum() * (t[1] - t[0]))
    # Measured: smc 11.1 s at the limit, smc_i 2.8 s.
    assert (pinned > 10.0) if name == "smc" else (pinned < 4.0)
    assert abs(z[-1] - 2.0) < 0.04


def test_one_percent_light_cannot_dive_at_full_fin():
    """Why the 1 % case is not an acceptance run: with the stern plane held at +20 deg and the cruise rpm
    the 1 %-light vehicle climbs (measured 3 mm/s), so no law can take it from 0 to 2 m with these fins."""
    model = plant(0.01)
    sim = Simulation(model, 50.0, state=model.trim_state(depth=5.0))
    for _ in range(3000):
        sim.advance((math.radians(20.0), 0.0, NOMINAL.cruise_rpm))
    z0 = sim.state[mdl.POS_D]
    for _ in range(500):
        sim.advance((math.radians(20.0), 0.0, NOMINAL.cruise_rpm))
    assert sim.state[mdl.POS_D] < z0    # rising after 60 s at full dive fin
