"""The paper's design procedures (autopilot.laws.design) and `taipan design` as a real process."""
import json
import subprocess
import sys

import numpy as np
import pytest

from autopilot.laws import design
from autopilot.laws.controllers import PAPER_K, PAPER_S
from designs import DEFAULT_HEADING

# docs/model.md §6's linearisation of the paper-calibrated vehicle (4-5 significant digits).
A = np.array([[-1.9191, -0.2941, 0.0155, 0.0],
              [-3.6168, -2.6839, -0.8354, 0.0],
              [0.0, 1.0, 0.0, 0.0],
              [1.0, 0.0, -1.0, 0.0]])
B = np.array([-0.2204, -0.8680, 0.0, 0.0])


def test_smc_design_places_the_poles_and_s_is_the_left_null_vector():
    d = design.smc_design(A, B)
    np.testing.assert_allclose(np.sort(d.closed_loop_poles.real), [-0.7, -0.6, -0.5, 0.0], atol=1e-9)
    np.testing.assert_allclose(d.S @ (A - np.outer(B, d.K)), 0.0, atol=1e-10)
    assert d.S[0] == -1.0
    assert d.StB == pytest.approx(2.353, abs=5e-3)          # positive: the switching term takes -sgn
    # From A printed to 4 decimals, K and S land within 0.2 % of the paper's (S is the more sensitive:
    # measured 0.02 % and 0.12 %); the model's own unrounded A does 1e-5 (test_taipan_design_json_...).
    assert design.paper_errors(d)["K"] < 2e-3 and design.paper_errors(d)["S"] < 2e-3


def test_pd_pitch_gains_place_minus_3_plus_minus_2j():
    A3 = np.array([[-2.7063, -0.8342, 0.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    B3 = np.array([-0.8848, 0.0, 0.0])
    g2, g3 = design.pd_pitch_gains(A3, B3)
    poles = design.pitch_closed_loop_poles(A3, B3, g2, g3)
    np.testing.assert_allclose(np.sort_complex(poles), [-3 - 2j, -3 + 2j], atol=1e-12)
    # Gains on theta and q are positive with delta_s > 0 diving (Mdelta < 0).
    assert g2 > 0 and g3 > 0


def test_pd_gain_vector_matches_the_law():
    x = np.array([0.3, 0.2, -0.1, 1.5])
    K = design.pd_gain_vector(2.0, 5.0, 12.0)
    assert -K @ x == pytest.approx(-2.0 * 1.5 + 5.0 * -0.1 + 12.0 * 0.2)


def test_heading_gains_place_the_poles_and_give_back_the_defaults_on_taipan2003():
    A2, B2 = np.array([[-2.706, 0.0], [1.0, 0.0]]), np.array([-0.885, 0.0])   # docs/controllers.md
    kp, kd = design.heading_gains(A2, B2)
    assert np.sort(design.heading_closed_loop_poles(A2, B2, kp, kd).real) == pytest.approx([-2.0, -0.89])
    # the defaults HDG_KP 2, HDG_KD 0.2 are these poles' gains, rounded
    assert kp == pytest.approx(DEFAULT_HEADING["HDG_KP"], rel=0.01)
    assert kd == pytest.approx(DEFAULT_HEADING["HDG_KD"], rel=0.05)


def test_heading_gains_hold_kd_at_its_floor_and_refuse_a_reversed_rudder():
    damped = np.array([[-4.0, 0.0], [1.0, 0.0]])     # more yaw damping than the poles' sum, 2.89
    kp, kd = design.heading_gains(damped, np.array([-1.0, 0.0]))
    assert kd == 0.0 and kp == pytest.approx(1.78)
    assert np.all(design.heading_closed_loop_poles(damped, np.array([-1.0, 0.0]), kp, kd).real < 0.0)
    with pytest.raises(ValueError, match="negative"):
        design.heading_gains(damped, np.array([0.5, 0.0]))


def test_relative_error_handles_the_zero_entry():
    assert design.relative_error([4.905, 1.9838, 0.5528, 0.0], PAPER_K) == 0.0
    assert design.relative_error([4.905, 1.9838, 0.5528, 0.049], PAPER_K) == pytest.approx(0.049 / 4.905)
    assert design.relative_error([-1.0, -2.4572, -2.2206, 0.7364 * 1.002], PAPER_S) == pytest.approx(0.002)


def run_design(*args):
    done = subprocess.run([sys.executable, "-m", "taipan", "design", *args], capture_output=True,
                          text=True, timeout=120)
    return done


@pytest.fixture(scope="module")
def taipan2003_json():
    done = run_design("--json")
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


@pytest.mark.process
def test_taipan_design_json_reproduces_the_paper_within_0_1_percent(taipan2003_json):
    r = taipan2003_json
    for key in ("vehicle", "A", "B", "open_loop_poles", "smc", "pd", "paper_error"):
        assert key in r
    assert r["vehicle"] == "taipan2003"
    assert {"K", "S", "closed_loop_poles"} <= set(r["smc"]) and {"G2", "G3"} <= set(r["pd"])
    assert r["paper_error"]["K"] < 1e-3 and r["paper_error"]["S"] < 1e-3
    np.testing.assert_allclose(r["smc"]["K"], PAPER_K, rtol=1e-3, atol=1e-6)
    np.testing.assert_allclose(r["smc"]["S"], PAPER_S, rtol=1e-3)
    assert r["paper_gains"]["smc"]["stable"]


@pytest.mark.process
def test_taipan_design_reports_both_pd_orders_and_the_surge_free_difference(taipan2003_json):
    pg = taipan2003_json["paper_gains"]
    printed = sorted(p[0] for p in pg["pd_printed"]["pitch_poles"])
    swapped = sorted(p[0] for p in pg["pd_swapped"]["pitch_poles"])
    # On (3.1) of the calibrated vehicle: printed order -13.8 and -0.39, swapped -4.7 and -2.6.
    assert printed == pytest.approx([-13.78, -0.395], abs=0.01)
    assert swapped == pytest.approx([-4.694, -2.621], abs=0.01)
    sf = taipan2003_json["surge_free"]
    # The m*zg coupling moves K by ~0.1 % (measured 0.13 %); S is more sensitive (measured 1.9 %).
    assert 5e-4 < sf["K_change"] < 3e-3
    assert 5e-3 < sf["S_change"] < 4e-2


@pytest.mark.process
def test_taipan_design_on_the_physical_vehicle_says_the_paper_gains_are_unstable():
    done = run_design("--vehicle", "taipan-physical", "--json")
    r = json.loads(done.stdout)
    assert r["vehicle"] == "taipan-physical"
    assert not r["paper_gains"]["smc"]["stable"]
    assert max(p[0] for p in r["paper_gains"]["smc"]["closed_loop_poles"]) > 1.0   # ~ +2.8
    assert r["paper_error"]["K"] > 0.5                                            # own K far off
    assert sorted(p[0] for p in r["smc"]["closed_loop_poles"]) == pytest.approx([-0.7, -0.6, -0.5, 0],
                                                                                 abs=1e-6)
    human = run_design("--vehicle", "taipan-physical").stdout
    assert "UNSTABLE" in human and "taipan-physical" in human


@pytest.mark.process
def test_taipan_design_refuses_a_bad_vehicle_naming_it(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\ndescription = "y"\n')
    done = run_design("--vehicle", str(bad))
    assert done.returncode == 2 and "missing section 'rigid_body'" in done.stderr
    assert done.stdout == ""
