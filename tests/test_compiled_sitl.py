"""taipan-sitl --compiled (taipan_sitl.__main__, taipan_sitl.batch.compiled_step): what each setting asks,
how the launcher passes it, and, through the real processes, the frames of a lockstep run with the compiled
step the golden logs' byte for byte (the compiled step from the first period: the cache is warmed first)."""
from __future__ import annotations

import pytest

from taipan.golden import DEPTH_M, DURATION_S, RATE_HZ, golden_logs
from taipan.launch.runs import RunConfig, run_sitl, sitl_argv
from taipan_sitl.__main__ import COMPILED_AUTO_MIN_PERIODS, compiled_wanted, parse_args
from taipan_sitl.dynamics.model import TaipanModel
from test_world import sitl_stream

LONG_S = COMPILED_AUTO_MIN_PERIODS / 50.0


@pytest.mark.parametrize("flags, wanted", [
    ([], None),                                                     # auto, no duration: open-ended (`up`)
    (["--duration", "60"], None),                                   # auto, too short to pay back the load
    (["--duration", f"{LONG_S:g}"], "cached"),                      # auto, long: if the cache holds it
    (["--duration", f"{LONG_S:g}", "--rate", "10"], None),          # the periods count, not the seconds
    (["--duration", f"{LONG_S:g}", "--realtime"], None),            # paced by the clock: nothing to gain
    (["--duration", "1", "--compiled", "on"], "compile"),
    (["--duration", f"{LONG_S:g}", "--compiled", "off"], None),
])
def test_what_each_compiled_setting_asks(flags, wanted):
    assert compiled_wanted(parse_args(["--no-log", *flags])) == wanted


def test_the_launcher_passes_compiled_only_when_not_auto():
    assert "--compiled" not in sitl_argv(RunConfig())
    argv = sitl_argv(RunConfig(compiled="on"))
    assert argv[argv.index("--compiled") + 1] == "on" and parse_args(argv[3:]).compiled == "on"


def test_run_and_compare_take_the_flag():
    from taipan.cli import build_parser
    for argv, value in ((["run", "--compiled", "off"], "off"), (["up", "--compiled", "on"], "on"),
                        (["compare", "--via-sitl", "--compiled", "on"], "on"), (["run"], "auto")):
        assert build_parser(argv).parse_args(argv).compiled == value
    with pytest.raises(SystemExit):
        build_parser(["run"]).parse_args(["run", "--compiled", "fast"])


@pytest.fixture(scope="module")
def warm_cache():
    step = TaipanModel().use_compiled(wait=True)   # compiles (in a child process) if the cache is empty
    assert step.ready, step.error


@pytest.mark.process
@pytest.mark.bitexact
@pytest.mark.parametrize("controller, world, estimator", [("smc", "ideal", "truth"), ("smc_i", "realistic", "sensors")])
def test_a_compiled_lockstep_run_sends_the_golden_frames(warm_cache, tmp_path, controller, world, estimator):
    said: list[str] = []
    cfg = RunConfig(controller=controller, depth_m=DEPTH_M, duration_s=DURATION_S, rate_hz=RATE_HZ, world=world,
                    estimator=estimator, seed=0, log_dir=str(tmp_path), echo_stderr=said.append, compiled="on")
    result = run_sitl(cfg)
    periods = round(DURATION_S * RATE_HZ)
    # Every period compiled: the frames below are the compiled step's, from frame 0.
    assert any(f"compiled step: {n} periods" in line for line in said for n in (periods, periods + 1)), said
    golden = golden_logs(controller, world=world)["sitl"]
    assert sitl_stream(result.logs["sitl"]) == sitl_stream(golden)


@pytest.mark.process
@pytest.mark.bitexact
def test_the_in_process_loop_on_the_compiled_step_gives_the_same_records(warm_cache, monkeypatch):
    """taipan compare in process: a comparison of AUTO_MIN_PERIODS or more steps its plants compiled (once
    loaded; the Python path until then), and its records are the Python path's bit for bit."""
    import dataclasses

    import numpy as np

    from taipan.comparison import inprocess
    from taipan.comparison.scenarios import get_scenario
    from taipan.trajectory import SERIES
    from taipan_sitl.files.vehicle import load_vehicle

    scenario = dataclasses.replace(get_scenario("realistic"), duration_s=12.0)
    models = []
    make_plant = inprocess.make_plant

    def loaded_plant(*args, **kwargs):  # the compiled pass loaded before its first period, whatever the load
        models.append(make_plant(*args, **kwargs))
        if inprocess.AUTO_MIN_PERIODS == 1:
            models[-1].model.use_compiled(wait=True)
        return models[-1]

    monkeypatch.setattr(inprocess, "make_plant", loaded_plant)
    runs = {}
    for threshold in (10**9, 1):       # the Python path, then compiled (every comparison long enough)
        monkeypatch.setattr(inprocess, "AUTO_MIN_PERIODS", threshold)
        runs[threshold] = inprocess.run_in_process(load_vehicle(), [scenario], controllers=("smc_i",),
                                                   modes=("saturated",))
    assert models[0].model.compiled is None and models[1].model.compiled.periods == 600
    for a, b in zip(runs[10**9], runs[1]):
        for name in SERIES:
            assert np.asarray(getattr(a, name)).tobytes() == np.asarray(getattr(b, name)).tobytes(), name
