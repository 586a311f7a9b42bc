"""`taipan compare` on the nonlinear taipan2003 model: the comparison's outputs, the metrics on signals
with known answers, the disturbances' physics, determinism, and the command line."""
import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from taipan.comparison import compare
from taipan.cli import build_parser
from designs import DEFAULT_HEADING
from observations import truth as observe
from taipan.comparison.inprocess import MODES, make_plant, run_in_process, run_one
from taipan.metrics import TIE_MARGIN, less_margin, paper_claims, step_metrics, swings, verdict
from taipan.comparison.scenarios import HYDRO_KEYS, SCENARIOS, get_scenario, perturbed
from taipan.trajectory import Trajectory
from taipan_sitl.dynamics import model as mdl
from taipan_sitl.dynamics.model import TaipanModel
from taipan_sitl.dynamics.simulation import Simulation
from taipan_sitl.files.vehicle import load_vehicle

FOUR = ("pd", "smc", "twisting", "supertwisting")


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle("taipan2003")


@pytest.fixture(scope="module")
def paper_runs(vehicle):
    """The paper scenario, every controller, both modes: 10 runs of 60 s (about 6 s)."""
    runs = run_in_process(vehicle, [SCENARIOS["paper"]], compare.CONTROLLERS)
    return {(tr.controller, tr.mode): tr for tr in runs}


@pytest.fixture(scope="module")
def paper_metrics(paper_runs):
    return {key: step_metrics(tr) for key, tr in paper_runs.items()}


@pytest.fixture(scope="module")
def printed_pd(vehicle):
    """PD with the gains in the paper's printed order (G2 on theta), both modes."""
    return compare.printed_pd_runs(vehicle, SCENARIOS["paper"], MODES, 50.0)


# --- acceptance ----------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("mode", ["saturated", "paper"])
@pytest.mark.parametrize("controller", FOUR)
def test_four_controllers_reach_two_metres_and_settle(paper_metrics, controller, mode):
    m = paper_metrics[(controller, mode)]
    assert m["settled"], m
    # Settled in the 2 % band (4 cm) with 15 s of the paper's 60 s to spare (slowest: PD, 37.5 s).
    assert m["settling_time_s"] < 45.0
    # Mean error over the last 10 s within 1 cm (a quarter of the band; PD's slow pole leaves 6 mm).
    assert m["steady_state_error_m"] < 0.01
    assert abs(m["final_depth_m"] - 2.0) < 0.04


@pytest.mark.slow
def test_fin_limit_is_respected_in_saturated_mode_and_absent_in_paper_mode(paper_metrics):
    for c in FOUR:
        assert paper_metrics[(c, "saturated")]["peak_delta_s_deg"] <= 20.0 + 1e-9  # taipan2003 max_deg
    # Paper mode passes the PD's opening command G1 * 2 m = 4 rad = 229 deg straight to the fins.
    assert paper_metrics[("pd", "paper")]["peak_delta_s_deg"] == pytest.approx(math.degrees(4.0), rel=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("mode, reach_max", [("saturated", 20.0), ("paper", 5.0)])
def test_super_twisting_holds_sigma_in_a_small_band_after_finite_time(paper_runs, mode, reach_max):
    tr = paper_runs[("supertwisting", mode)]
    band = 0.01  # metrics.SIGMA_BAND: 1/150 of sigma(0) = -1.47
    outside = np.nonzero(np.abs(tr.sigma) > band)[0]
    reach = tr.t[outside[-1] + 1]
    assert abs(tr.sigma[0]) > 1.0 and reach < reach_max  # measured 14.7 s (fins saturated), 2.5 s
    after = tr.t >= reach
    assert np.abs(tr.sigma[after]).max() <= band
    # It keeps well inside: discrete super-twisting at 50 Hz holds |sigma| ~ 1e-3 (3e-3 with the servo).
    assert np.abs(tr.sigma[tr.t >= 50.0]).max() < 0.005


@pytest.mark.slow
def test_sign_smc_chatters_many_times_more_than_twisting_and_super_twisting(paper_metrics):
    def chat(c, mode):
        return paper_metrics[(c, mode)]["chattering_deg_s"]
    # Paper mode (ideal fins): +-2.5 rad flips every period against degree-sized HOSMC steps (measured
    # 13900 vs 45 and 136 deg/s).
    assert chat("smc_sign", "paper") > 50 * chat("twisting", "paper")
    assert chat("smc_sign", "paper") > 50 * chat("supertwisting", "paper")
    # With the vehicle's servo the sign law's fin runs at its 60 deg/s rate limit all the time (that
    # caps it); the HOSMC limit cycles use a third of it (measured 22 and 24 deg/s).
    assert chat("smc_sign", "saturated") == pytest.approx(60.0, rel=0.02)
    hosmc = max(chat("twisting", "saturated"), chat("supertwisting", "saturated"))
    assert chat("smc_sign", "saturated") > 2 * hosmc
    # The tanh boundary layer is what removes chattering (measured 1e-5 deg/s).
    assert chat("smc", "paper") < 0.01 and chat("smc", "saturated") < 0.01


# --- claims are computed from numbers ------------------------------------------------------------------
@pytest.mark.slow
def test_every_paper_claim_gets_a_verdict_with_its_numbers(paper_runs, printed_pd):
    report = compare.build_report(list(paper_runs.values()) + printed_pd)
    assert len(report["runs"]) == 12
    assert [r["pd_gains"] for r in report["runs"] if r["controller"] == "pd"] == ["swapped", "swapped",
                                                                                  "printed", "printed"]
    keys = [(c["id"], c["mode"], c["pd_gains"]) for c in report["claims"]]
    assert len(keys) == len(set(keys)) == 2 * (9 + 6)  # per mode: 9 claims, the 6 about PD again printed
    assert {("pd_oscillations", "paper", "printed"), ("pd_slow_exponential", "saturated", "swapped"),
            ("st_converges_faster", "saturated", None)} <= set(keys)
    for c in report["claims"]:
        assert c["verdict"] in ("holds", "fails", "tie") and any(ch.isdigit() for ch in c["evidence"]), c
        assert c["verdict"] == verdict(c["margin"]) and -1.0 <= c["margin"] <= 1.0
        assert c["holds"] == {"holds": True, "fails": False, "tie": None}[c["verdict"]]
    json.dumps(report, allow_nan=False)  # valid JSON, no NaN
    md = compare.markdown(report)
    assert "| pd (printed gains) |" in md and "| hosmc_faster | paper | printed | TIE | -4.97% |" in md


def _verdicts(paper_runs, printed_pd):
    report = compare.build_report(list(paper_runs.values()) + printed_pd)
    return {(c["id"], c["mode"], c["pd_gains"]): c for c in report["claims"]}


@pytest.mark.slow
@pytest.mark.parametrize("mode", MODES)
def test_real_verdicts_for_both_pd_gain_orders(paper_runs, printed_pd, mode):
    v = _verdicts(paper_runs, printed_pd)

    def get(cid, gains):
        return v[(cid, mode, gains)]
    # Swapped (default): a real dominant pole, no overshoot: slow and exponential by a wide margin
    # (measured +49 % saturated, +62 % paper), and no counter-swing of theta or q at all.
    assert get("pd_slow_exponential", "swapped")["verdict"] == "holds"
    assert get("pd_slow_exponential", "swapped")["margin"] > 0.4
    assert get("pd_oscillations", "swapped")["margin"] == -1.0
    # Printed: the complex dominant pair overshoots (3.5 / 6.7 % in depth: not exponential), and theta
    # swings back through level by more than its 0.5 deg band (0.74 / 1.43 deg), but q's counter-swing
    # is only 0.11 / 0.21 deg/s: the claim, which needs both, fails on q.
    assert get("pd_slow_exponential", "printed")["verdict"] == "fails"
    osc = get("pd_oscillations", "printed")
    assert osc["verdict"] == "fails" and -0.85 < osc["margin"] < -0.5
    assert "theta 0.742 deg" in osc["evidence"] or "theta 1.43 deg" in osc["evidence"]
    # SMC beats either PD clearly; the HOSMC against SMC is within 5 %: a tie (measured +2.0 % saturated,
    # -4.97 % paper), whichever PD order.
    for gains in ("swapped", "printed"):
        assert get("smc_faster_than_pd", gains)["verdict"] == "holds"
        assert get("hosmc_faster", gains)["verdict"] == "tie"
        assert abs(get("hosmc_faster", gains)["margin"]) < TIE_MARGIN
        assert get("hosmc_more_precise", gains)["verdict"] == "fails"
    assert get("st_converges_faster", None)["verdict"] == "holds"
    assert get("st_less_smooth", None)["margin"] > 0.09  # measured +9.3 % saturated, +67 % paper


@pytest.mark.slow
def test_a_margin_under_five_percent_is_a_tie(paper_metrics):
    metrics = {c: dict(paper_metrics[(c, "paper")]) for c in compare.CONTROLLERS}

    def smc_vs_pd(smc, pd):
        metrics["smc"]["settling_time_s"], metrics["pd"]["settling_time_s"] = smc, pd
        c = next(c for c in paper_claims(metrics, "paper", "paper") if c["id"] == "smc_faster_than_pd")
        return c["verdict"], c["margin"], c["holds"]
    # Margin of "a < b" is (b - a) / max(a, b).
    assert smc_vs_pd(97.0, 100.0) == ("tie", pytest.approx(0.03), None)
    assert smc_vs_pd(100.0, 97.0) == ("tie", pytest.approx(-0.03), None)
    assert smc_vs_pd(93.0, 100.0) == ("holds", pytest.approx(0.07), True)
    assert smc_vs_pd(100.0, 93.0) == ("fails", pytest.approx(-0.07), False)
    assert smc_vs_pd(None, 100.0)[:2] == ("fails", -1.0) and smc_vs_pd(None, None)[:2] == ("tie", 0.0)
    # A threshold claim: chattering at 0.1 x sign-SMC's, 3 % under and 7 % over the threshold.
    metrics["smc_sign"]["chattering_deg_s"] = 1000.0
    for c in compare.FOUR[2:]:
        metrics[c]["chattering_deg_s"] = 97.0
    chat = next(c for c in paper_claims(metrics, "paper", "paper") if c["id"] == "hosmc_no_chattering")
    assert (chat["verdict"], chat["margin"]) == ("tie", pytest.approx(0.03))
    metrics["supertwisting"]["chattering_deg_s"] = 100.0 / 0.93
    chat = next(c for c in paper_claims(metrics, "paper", "paper") if c["id"] == "hosmc_no_chattering")
    assert (chat["verdict"], chat["margin"]) == ("fails", pytest.approx(-0.07))
    assert less_margin(0.0, 0.0) == 0.0 and verdict(None) == "not evaluated"


@pytest.mark.slow
def test_verdicts_follow_the_numbers(paper_metrics):
    metrics = {c: dict(paper_metrics[(c, "paper")]) for c in compare.CONTROLLERS}
    verdict = {c["id"]: c["holds"] for c in paper_claims(metrics, "paper", "paper")}
    assert verdict["smc_faster_than_pd"] is True  # SMC 12.6 s, PD 35.3 s
    metrics["pd"]["settling_time_s"], metrics["smc"]["settling_time_s"] = 1.0, None  # swap the facts
    verdict = {c["id"]: c["holds"] for c in paper_claims(metrics, "paper", "paper")}
    assert verdict["smc_faster_than_pd"] is False and verdict["pd_slow_exponential"] is False
    del metrics["twisting"]
    missing = {c["id"]: c for c in paper_claims(metrics, "paper", "paper")}
    assert missing["st_converges_faster"]["holds"] is None
    assert "twisting" in missing["st_converges_faster"]["evidence"]


@pytest.mark.slow
def test_outputs_tables_and_figures(paper_runs, tmp_path):
    runs = [tr for (c, _), tr in paper_runs.items() if c in ("pd", "smc_sign")]  # two: PNGs are slow
    report = compare.build_report(runs)
    written = compare.write_outputs(report, runs, tmp_path)
    names = {p.name for p in written}
    assert names == {"compare.md", "compare.json", "overlay.png", "chattering.png", "pd.png", "smc_sign.png"}
    for p in written:
        if p.suffix == ".png":
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 20_000
    assert json.loads((tmp_path / "compare.json").read_text()) == json.loads(json.dumps(report))
    md = (tmp_path / "compare.md").read_text()
    assert "| pd |" in md and "| smc_sign |" in md
    assert "NOT EVALUATED" in md  # claims about controllers that were not run say so


# --- metrics on signals with known answers -------------------------------------------------------------
def _trajectory(t, z, delta=None, sigma=None, controller="smc"):
    zeros = np.zeros_like(t)
    delta = zeros if delta is None else delta
    return Trajectory(controller, "paper", "synthetic", t=t, z=z, z_ref=np.full_like(t, 2.0), theta=zeros,
                      q=zeros, w=zeros, u=zeros + 1.0, delta_s_cmd=delta, delta_s=delta,
                      sigma=zeros if sigma is None else sigma, u_switch=zeros)


def test_first_order_step_metrics_match_the_closed_forms():
    tau = 4.0
    t = np.arange(0.0, 60.0, 0.001)
    m = step_metrics(_trajectory(t, 2.0 * (1.0 - np.exp(-t / tau))))
    # 10-90 % rise of a first-order lag is tau ln 9; entering the 2 % band for good is tau ln 50.
    assert m["rise_time_s"] == pytest.approx(tau * math.log(9.0), abs=2e-3)
    assert m["settling_time_s"] == pytest.approx(tau * math.log(50.0), abs=2e-3)
    assert m["overshoot_pct"] == 0.0
    tail = t >= t[-1] - 10.0
    assert m["steady_state_error_m"] == pytest.approx(np.mean(2.0 * np.exp(-t[tail] / tau)), rel=1e-12)


def test_overshoot_and_never_settling():
    t = np.arange(0.0, 60.0, 0.01)
    zeta, wn = 0.5, 1.0  # second order: overshoot exp(-pi zeta / sqrt(1 - zeta^2)) = 16.3 %
    wd = wn * math.sqrt(1 - zeta ** 2)
    z = 2.0 * (1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2) * np.sin(wd * t)))
    assert step_metrics(_trajectory(t, z))["overshoot_pct"] == pytest.approx(16.30, abs=0.01)
    m = step_metrics(_trajectory(t, 1.5 * np.minimum(t / 10.0, 1.0)))  # stops at 1.5 m
    assert m["settling_time_s"] is None and m["settled"] is False and m["rise_time_s"] is None


def test_swings_count_the_counter_swing_beyond_the_band():
    t = np.arange(0.0, 60.0, 0.02)

    def bump(at, peak):
        return peak * np.exp(-((t - at) / 2.0) ** 2)
    dive = bump(10.0, -10.0)
    for back, count, counter in ((0.8, 2, 0.8), (0.3, 1, 0.3), (0.03, 1, 0.0)):
        # A swing through level after the dive: counted when beyond the 0.5 band, measured when beyond
        # the tenth-of-band hysteresis (0.05), invisible below it.
        n, swing = swings(dive + bump(25.0, back), 0.0, 0.5, natural=1)
        assert n == count and swing == pytest.approx(counter, abs=1e-3)
    # Ripple under the hysteresis is no swing, at level or inside the dive; a response that never
    # leaves the band has no swing, and nothing counts as a counter-swing.
    assert swings(dive + 0.04 * np.sin(7 * t), 0.0, 0.5, natural=1) == (1, 0.0)
    assert swings(0.4 * np.sin(t), 0.0, 0.5, natural=1) == (0, 0.0)
    # On a trajectory: theta's counter-swing in degrees, q's after its two natural swings.
    theta = np.radians(dive + bump(25.0, 0.8))
    tr = _trajectory(t, np.minimum(t / 5.0, 1.0) * 2.0)
    tr.theta, tr.q = theta, np.gradient(theta, t)
    m = step_metrics(tr)
    assert (m["theta_swings"], m["theta_counter_swing_deg"]) == (2, pytest.approx(0.8, abs=1e-3))
    # q: down, up (the dive's level-off and the rise of the swing back are one swing: q stays within
    # the hysteresis between them), down: its counter-swing is the bump's steepest slope,
    # 0.8 sqrt(2 / e) / 2 = 0.343 deg/s, under q's 0.5 deg/s band, as on the printed-gain PD.
    assert m["q_swings"] == 2 and m["q_counter_swing_deg_s"] == pytest.approx(0.8 * math.sqrt(2 / math.e) / 2, rel=1e-3)


@pytest.mark.slow
def test_pd_gain_order_comes_from_the_run_parameters(paper_runs, printed_pd):
    assert compare.pd_gain_order(paper_runs[("pd", "paper")]) == "swapped"
    assert [compare.pd_gain_order(tr) for tr in printed_pd] == ["printed", "printed"]
    assert compare.pd_gain_order(paper_runs[("smc", "paper")]) is None
    bare = dataclasses.replace(paper_runs[("pd", "paper")], meta={})  # no parameters: the default
    assert compare.pd_gain_order(bare) == "swapped"


def test_chattering_index_is_fin_travel_per_second_in_degrees():
    t = np.arange(0.0, 60.0, 0.02)
    amp = math.radians(1.0)
    square = amp * np.where(np.arange(len(t)) % 2 == 0, 1.0, -1.0)  # flips every 20 ms
    m = step_metrics(_trajectory(t, np.minimum(t / 5.0, 1.0) * 2.0, delta=square))
    # Every flip moves 2 deg, 50 flips per second: 100 deg/s (the 10 s window spans 499 of them in 9.98 s).
    assert m["chattering_deg_s"] == pytest.approx(100.0, rel=1e-9)
    assert m["fin_travel_deg"] == pytest.approx(2.0 * (len(t) - 1), rel=1e-9)


def test_sigma_metric_only_for_sliding_controllers():
    t = np.arange(0.0, 30.0, 0.02)
    sigma = -np.exp(-t)
    z = np.minimum(t / 5.0, 1.0) * 2.0
    assert step_metrics(_trajectory(t, z, sigma=sigma))["sigma_reach_time_s"] == pytest.approx(
        math.log(100.0), abs=0.02)
    assert step_metrics(_trajectory(t, z, sigma=sigma, controller="pd"))["sigma_reach_time_s"] is None


def test_trajectory_validates_and_round_trips():
    t = np.arange(0.0, 1.0, 0.1)
    tr = _trajectory(t, t.copy())
    back = Trajectory.from_dict(json.loads(json.dumps(tr.to_dict())))
    assert all(np.array_equal(getattr(back, k), getattr(tr, k)) for k in ("t", "z", "delta_s", "sigma"))
    with pytest.raises(ValueError, match="samples"):
        _trajectory(t, t[:-1])
    with pytest.raises(ValueError, match="increasing"):
        _trajectory(t[::-1].copy(), t.copy())


# --- scenarios: the disturbances do what they say ------------------------------------------------------
def test_vertical_current_carries_the_vehicle_and_shows_in_ground_heave(vehicle):
    model = TaipanModel(vehicle, ideal_fins=True, environment=SCENARIOS["current"].environment)
    rest = model.trim_state(depth=1.0)
    rest[mdl.VEL_U] = rest[mdl.PROP_RPM] = 0.0  # at rest, level, neutrally buoyant: an equilibrium
    sim = Simulation(model, 50.0, state=rest)
    for _ in range(250):
        sim.advance((0.0, 0.0, 0.0))
    assert sim.state[mdl.POS_D] == pytest.approx(1.0 + 0.05 * 5.0, abs=1e-9)  # drifts with the water
    assert abs(sim.state[mdl.VEL_W]) < 1e-12  # and feels nothing of it
    assert observe(model, sim.state).w == pytest.approx(0.05, abs=1e-12)  # over-ground heave


def test_pitch_moment_balances_the_hydrostatic_restoring_moment(vehicle):
    """At rest the only pitch moments are the disturbance and W BG sin(theta): the vehicle stays at
    theta = asin(M / (W BG)) nose up with the moment, and swings back without it."""
    moment = SCENARIOS["pitch_moment"].pitch_moment
    held_model = TaipanModel(vehicle, ideal_fins=True, environment=SCENARIOS["pitch_moment"].environment)
    free_model = TaipanModel(vehicle, ideal_fins=True)
    theta_eq = math.asin(moment / (vehicle["weight"] * vehicle["zg"]))  # 1.74 deg
    start = free_model.trim_state(depth=1.0)
    start[mdl.VEL_U] = start[mdl.PROP_RPM] = 0.0
    start[mdl.QUAT] = mdl.quaternion_from_euler(0.0, theta_eq, 0.0)
    held = Simulation(held_model, 50.0, state=start.copy())
    free = Simulation(free_model, 50.0, state=start.copy())
    for _ in range(100):
        held.advance((0.0, 0.0, 0.0))
        free.advance((0.0, 0.0, 0.0))
    # The moment is in the equations, so the equilibrium is one of the integrator too: it holds to
    # rounding (the former operator splitting drifted 3e-7 rad in 2 s).
    assert mdl.euler_angles(held.state)[1] == pytest.approx(theta_eq, abs=1e-12)
    assert mdl.euler_angles(free.state)[1] < theta_eq - 0.005  # nose comes down by > 0.3 deg in 2 s


def test_perturbed_vehicle_scales_only_hydrodynamic_coefficients(vehicle):
    plus = perturbed(vehicle, 1.3)
    for key in vehicle.params:
        expected = vehicle[key] * 1.3 if key in HYDRO_KEYS else vehicle[key]
        assert plus[key] == pytest.approx(expected, rel=1e-12), key
    assert plus.sha256 != vehicle.sha256 and vehicle["Zw"] == -160.87  # the original is untouched
    TaipanModel(plus)  # still a valid model (positive-definite mass matrix, calibrated lift)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError):
            perturbed(vehicle, bad)
    with pytest.raises(ValueError, match="unknown scenario"):
        get_scenario("tsunami")


def test_the_controller_keeps_the_nominal_cruise_rpm_on_a_perturbed_plant(vehicle):
    plant = make_plant(vehicle, SCENARIOS["hydro_plus30"], "saturated")
    assert plant.cruise_rpm == pytest.approx(TaipanModel(vehicle).cruise_rpm, rel=1e-12)
    assert plant.model.cruise_rpm != pytest.approx(plant.cruise_rpm, rel=1e-3)  # the plant's differs


@pytest.mark.slow
@pytest.mark.parametrize("name", ["pitch_moment", "current"])
def test_constant_disturbances_cost_every_controller_depth(vehicle, paper_metrics, name):
    """Neither the linear surface nor PD has integral action on depth: a constant current or pitch
    moment leaves an offset (paper mode, measured 0.038-0.47 m against 0.7-4.5 mm undisturbed)."""
    runs = run_in_process(vehicle, [SCENARIOS[name]], ("pd", "supertwisting"), modes=("paper",))
    for tr in runs:
        nominal = paper_metrics[(tr.controller, "paper")]["steady_state_error_m"]
        assert step_metrics(tr)["steady_state_error_m"] > 10 * nominal + 0.02, tr.controller


def test_noise_is_seeded_and_runs_are_deterministic(vehicle):
    short = dataclasses.replace(SCENARIOS["noise"], duration_s=12.0)
    plant = make_plant(vehicle, short, "saturated")
    a, b = run_one(plant, short, "twisting", "saturated"), run_one(plant, short, "twisting", "saturated")
    assert all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("z", "delta_s_cmd", "sigma"))
    other = run_one(plant, dataclasses.replace(short, seed=2), "twisting", "saturated")
    assert not np.array_equal(a.delta_s_cmd, other.delta_s_cmd)


# --- command line --------------------------------------------------------------------------------------
def _cli(argv):
    return build_parser().parse_args(["compare", *argv])


@pytest.mark.process
def test_taipan_compare_runs_as_a_process_and_prints_json(tmp_path):
    # One plant: the verdicts across plants are tests/test_designed_runs.py's.
    proc = subprocess.run([sys.executable, "-m", "taipan", "compare", "--scenario", "pitch_moment", "--plants", "paper",
                           "--duration", "12", "--no-figures", "--json", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    # The paper's four and their integral variants, both modes.
    assert len(report["runs"]) == 16 and {r["scenario"] for r in report["runs"]} == {"pitch_moment"}
    assert report["claims"] == []  # claims are about the paper scenario
    sweep = report["delay_sweep"]
    assert sweep["delays_ms"] == [0.0, 20.0, 60.0] and len(sweep["controllers"]) == 9
    assert "## Delay sweep" in (tmp_path / "compare.md").read_text()
    assert json.loads((tmp_path / "compare.json").read_text()) == report
    assert (tmp_path / "compare.md").exists() and not list(tmp_path.glob("*.png"))


@pytest.mark.parametrize("argv", [["--scenario", "nope"], ["--duration", "5"], ["--jobs", "0"],
                                  ["--duration", "nan"], ["--rate", "5"], ["--rate", "x"]])
def test_cli_rejects_bad_arguments(argv):
    with pytest.raises(SystemExit):
        _cli(argv)


def test_cli_unknown_vehicle_is_a_clear_error(tmp_path, capsys):
    args = _cli(["--vehicle", "no_such_vehicle", "--out", str(tmp_path)])
    assert args.func(args) == 2
    assert "no vehicle file" in capsys.readouterr().err
    assert not (tmp_path / "compare.json").exists()


# --- heading hold on the nonlinear model: the rudder sign ---------------------------------------------
def _heading_run(vehicle, rudder_sign, duration=20.0, heading_gains=None):
    from autopilot.laws.controllers import make_controller
    from autopilot.laws.depth_hold import DepthHold, Setpoint
    from taipan_sitl.dynamics.simulation import Simulation

    model = TaipanModel(vehicle)
    sim = Simulation(model, 50.0, state=model.trim_state(depth=1.0, heading=math.radians(20.0)))
    hold = DepthHold(make_controller("smc"), model.cruise_rpm, model.u0)
    if heading_gains is not None:
        hold.set_params(heading_gains)
    psi_log = []
    for _ in range(int(duration * 50)):
        obs = observe(model, sim.state)
        out = hold.step(obs, Setpoint(depth=1.0, heading=0.0))
        sim.advance((out.delta_s, rudder_sign * out.delta_r, out.rpm))
        psi_log.append(obs.yaw)
    return np.degrees(psi_log)


@pytest.mark.slow   # 2 runs of 20 s on the nonlinear model: the error after 15 s is the figure
def test_heading_hold_turns_towards_the_setpoint_on_the_model(vehicle):
    psi = _heading_run(vehicle, +1.0)
    # Designed heading poles -0.89 and -2.0 (docs/controllers.md); the sway coupling slows them a little:
    # from 20 deg the error is below 0.5 deg after 15 s, and it never overshoots by more than 2 deg.
    assert np.abs(psi[-250:]).max() < 0.5
    assert psi.min() > -2.0
    reversed_psi = _heading_run(vehicle, -1.0)  # the opposite rudder convention turns away
    assert np.abs(reversed_psi[-250:]).max() > 20.0


@pytest.mark.slow   # 2 runs of 40 s of remus100 on the nonlinear model
def test_remus100_heading_gains_are_its_own():
    """taipan2003's heading gains leave remus100's sway-yaw loop unstable (a 0.25 Hz cycle the fin limits
    hold); its designed ones (the same poles on its own yaw model) settle from 20 deg. Where they settle is
    0.9 deg off: remus100 rolls ~5.6 deg on its propeller's torque, and its stern planes, at ~-9 deg to hold
    its 7 N of lift, then push sideways as -0.9 deg of rudder would, which the PD hold answers with its
    own -0.9 deg (a steady error of that over HDG_KP, ~1)."""
    from taipan.design.gains import designed_params

    remus = load_vehicle("remus100")
    gains = designed_params(remus)
    designed = _heading_run(remus, +1.0, duration=40.0, heading_gains={k: gains[k] for k in ("HDG_KP", "HDG_KD")})
    assert np.ptp(designed[-1000:]) < 0.1             # settled: the last 20 s within 0.1 deg
    assert np.abs(designed[-1000:]).max() < 1.5       # the rolled stern planes' offset, ~0.9 deg
    assert designed.min() > -2.0                      # at most 2 deg past the setpoint
    borrowed = _heading_run(remus, +1.0, duration=40.0, heading_gains=DEFAULT_HEADING)
    assert np.ptp(borrowed[-1000:]) > 2.0             # still swinging +-4 deg, 20 s on


@pytest.mark.slow   # 2 runs of 40 s of taipan-physical on the nonlinear model
def test_taipan_physical_heading_gains_settle_without_taipan2003s_overshoot():
    """taipan2003's gains are stable on taipan-physical's sway-yaw model (-0.33 +- 1.26j) but swing 8 deg past
    the setpoint from a 20 deg error; its own settle with 0.26 deg and hold the heading exactly (no
    propeller torque, so no roll)."""
    from taipan.design.gains import designed_params

    physical = load_vehicle("taipan-physical")
    gains = designed_params(physical)
    designed = _heading_run(physical, +1.0, duration=40.0,
                            heading_gains={k: gains[k] for k in ("HDG_KP", "HDG_KD")})
    assert np.abs(designed[-1000:]).max() < 0.01 and designed.min() > -0.5
    borrowed = _heading_run(physical, +1.0, duration=40.0, heading_gains=DEFAULT_HEADING)
    assert borrowed.min() < -5.0


@pytest.mark.process
def test_worker_processes_give_the_same_runs(vehicle):
    cases = [dataclasses.replace(SCENARIOS[n], duration_s=12.0) for n in ("paper", "noise")]
    serial = run_in_process(vehicle, cases, ("smc", "twisting"), modes=("saturated",), jobs=1)
    pooled = run_in_process(vehicle, cases, ("smc", "twisting"), modes=("saturated",), jobs=2)
    assert [tr.label for tr in serial] == [tr.label for tr in pooled]
    for a, b in zip(serial, pooled):
        assert np.array_equal(a.z, b.z) and np.array_equal(a.delta_s_cmd, b.delta_s_cmd)
