"""The designed gains flown: a short closed loop per law on taipan-physical (in process, simulated time),
the plant comparison's table, the campaign and the launchers taking a vehicle's gains or a .parm file."""
from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from autopilot.parameters.param_file import write_parm
from taipan.comparison import compare_plants
from taipan.design import gains
from taipan.campaigns.campaign_file import load_campaign, with_gains
from taipan.comparison.inprocess import make_plant, run_one
from taipan.metrics import step_metrics
from taipan.launch.runs import RunConfig, autopilot_argv
from taipan.launch.vehicle_setup import designed_param_file
from taipan.comparison.scenarios import SCENARIOS
from taipan_sitl.files.vehicle import list_vehicles, load_vehicle

LAWS = ("pd", "smc", "twisting", "supertwisting", "pid", "smc_i", "twisting_i", "supertwisting_i")


@pytest.fixture(scope="module")
def physical_plant():
    return make_plant(load_vehicle("taipan-physical"), SCENARIOS["paper"], "saturated")


@pytest.mark.slow   # 9 closed-loop runs of 40 s: the dive and its last 5 s are the figure
@pytest.mark.parametrize("law", LAWS)
def test_each_law_dives_taipan_physical_to_two_metres_with_its_designed_gains(physical_plant, law):
    """40 simulated seconds of the paper's step, saturated fins: every law within 4 cm (the 2 % band) over
    the last 5 s and inside the fin limit (measured: within 2.6 cm, the two Twisting laws with a limit
    cycle of the whole fin)."""
    assert physical_plant.gains["SMC_S1"] == 1.0              # its own design, not the paper's surface
    short = dataclasses.replace(SCENARIOS["paper"], duration_s=40.0)
    tr = run_one(physical_plant, short, law, "saturated")
    tail = tr.t >= 35.0
    assert np.abs(tr.z[tail] - 2.0).max() < 0.04
    assert np.abs(tr.delta_s).max() <= np.radians(20.0) + 1e-9
    if law in ("smc", "pid", "smc_i"):                        # the smooth laws come to rest
        assert step_metrics(tr)["settling_time_s"] is not None


def _claim(cid, mode, verdict, margin, pd=None):
    return {"id": cid, "claim": cid.replace("_", " "), "mode": mode, "verdict": verdict, "margin": margin,
            "pd_gains": pd}


def test_across_plants_matches_each_plants_default_pd_and_flags_changes():
    rows = compare_plants.across_plants({
        "paper": [_claim("a", "paper", "holds", 0.3), _claim("pd_x", "paper", "holds", 0.2, "swapped"),
                  _claim("pd_x", "paper", "fails", -0.4, "printed")],
        "physical": [_claim("a", "paper", "fails", -0.3), _claim("pd_x", "paper", "holds", 0.1, "designed")]})
    by_id = {r["id"]: r for r in rows}
    assert by_id["a"]["changes"] and not by_id["pd_x"]["changes"]
    assert by_id["pd_x"]["pd_gains"] == {"paper": "swapped", "physical": "designed"}
    text = "\n".join(compare_plants.markdown(rows, [("paper", "taipan2003"), ("physical", "taipan-physical")]))
    assert "| a | paper | holds +30% | fails -30% | **changes** |" in text and "1 of 2 verdicts change" in text
    assert compare_plants.parse_plants("paper,physical,remus100") == [
        ("paper", "taipan2003"), ("physical", "taipan-physical"), ("remus100", "remus100")]
    for bad in ("", "paper,", "paper,paper"):
        with pytest.raises(ValueError):
            compare_plants.parse_plants(bad)


def test_a_campaign_on_another_vehicle_takes_its_design_under_the_files_overrides(tmp_path):
    campaign = load_campaign("nominal", vehicle="taipan-physical")
    assert campaign.vehicle.name == "taipan-physical"
    designed = with_gains(campaign, gains.designed_params(campaign.vehicle))
    p = gains.designed_params(campaign.vehicle)
    assert designed.controllers["twisting"]["TW_VM"] == p["TW_VM"]
    assert designed.controllers["smc"]["SMC_S1"] == 1.0 and "TW_VM" not in designed.controllers["smc"]
    assert designed.hold == {"REF_W_MAX": p["REF_W_MAX"], "REF_A_MAX": p["REF_A_MAX"],
                             "HDG_KP": p["HDG_KP"], "HDG_KD": p["HDG_KD"]}
    paper = load_campaign("nominal")
    assert with_gains(paper, gains.designed_params(paper.vehicle)).controllers == paper.controllers


def test_the_launcher_hands_a_vehicle_its_designed_parm_and_taipan2003_nothing(tmp_path):
    assert designed_param_file("taipan2003", str(tmp_path)) is None
    argv = autopilot_argv(RunConfig(vehicle=None, log_dir=str(tmp_path)), sim_port=1)
    assert "--param-file" not in argv                         # the paper's runs: the same command line
    path = designed_param_file("taipan-physical", str(tmp_path))
    argv = autopilot_argv(RunConfig(vehicle="taipan-physical", log_dir=str(tmp_path)), sim_port=1)
    assert argv[argv.index("--param-file") + 1] == path
    own = write_parm(tmp_path / "own.parm", {"TW_VM": 0.3})
    argv = autopilot_argv(RunConfig(vehicle="taipan-physical", log_dir=str(tmp_path), param_file=str(own)), 1)
    assert argv[argv.index("--param-file") + 1] == str(own)


@pytest.mark.process
@pytest.mark.parametrize("line, message", [("TW_VM -1", "TW_VM: -1 refused"), ("NOPE 1", "unknown parameter")])
def test_taipan_run_refuses_a_bad_param_file_before_starting_anything(tmp_path, line, message):
    bad = tmp_path / "bad.parm"
    bad.write_text(line + "\n")
    done = subprocess.run([sys.executable, "-m", "taipan", "run", "--param-file", str(bad), "--log-dir",
                           str(tmp_path / "logs")], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "--param-file" in done.stderr and message in done.stderr
    assert not (tmp_path / "logs").exists() or not list((tmp_path / "logs").iterdir())


@pytest.mark.slow
@pytest.mark.skipif("remus100" not in list_vehicles(),
                    reason="remus100 ships with issue 22's model structure")
def test_remus100_as_published_holds_the_offsets_its_linearisation_predicts():
    """Prestero's REMUS is 7 N light: without integral action each paper law holds a depth error, which
    the linear model with that drift predicts (autopilot.laws.design.steady_offsets). Measured, 120 s,
    saturated, with its own heading gains: PD -8.07 cm (linear -8.34), SMC +41.5 (+44.5), Super-Twisting
    +62.6 (+68.3), 3-8 % short: the linearisation is level, and remus100 holds ~5.6 deg of roll on its
    propeller's torque. Twisting's limit cycle (Levant's gains there are Vm 19.7, VM 74.8) keeps it off;
    the integral variants hold 2 m."""
    vehicle = load_vehicle("remus100")
    params = gains.designed_params(vehicle)
    predicted = gains.predicted_offsets(vehicle, params)
    plant = make_plant(vehicle, SCENARIOS["paper"], "saturated")
    long = dataclasses.replace(SCENARIOS["paper"], duration_s=120.0)
    for law, rel in (("pd", 0.05), ("smc", 0.10), ("supertwisting", 0.12)):
        tr = run_one(plant, long, law, "saturated")
        held = float(np.mean(tr.z[tr.t >= 110.0] - 2.0))
        assert held == pytest.approx(predicted[law], rel=rel), law
    tr = run_one(plant, long, "smc_i", "saturated")
    assert abs(float(np.mean(tr.z[tr.t >= 110.0] - 2.0))) < 0.005
