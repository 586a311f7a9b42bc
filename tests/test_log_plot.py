"""The figure of a run (`taipan log plot`, `taipan run --plot`) from a real lockstep run in which the
ground station asks for a depth the autopilot refuses and switches modes: the plot draws the setpoint
the autopilot held, marks the refused request, and spans the armed state and the modes."""
import pytest
from PIL import Image

from groundstation.client import CommandDenied
from taipan.cli import build_parser
from taipan.log_plot import ACTUAL_FIN, read_plot_data
from taipan.run_cmd import write_run_plot
from taipan.runs import RunConfig, run_sitl

EVENTS = ((2.0, "depth", 25.0), (3.0, "depth", 1.0), (4.0, "mode", "MANUAL"), (5.6, "mode", "ALT_HOLD"))
EVENT_GAP_S = 1.2


@pytest.fixture(scope="module")
def eventful_run(tmp_path_factory):
    sent = {}

    def act(gcs, procs):
        t = gcs.telemetry.vehicle_time_s or 0.0
        answered = [a for _, a in sent.values()]
        for at, kind, value in EVENTS:
            # An event waits EVENT_GAP_S of vehicle time past the last answer too: lockstep runs on while
            # an answer is awaited (tens of simulated seconds per wall second), and the SITL's log must
            # hear a 1 Hz heartbeat in every mode.
            if t >= at and t >= max(answered, default=0.0) + EVENT_GAP_S and (kind, value) not in sent:
                try:
                    gcs.set_depth(value) if kind == "depth" else gcs.set_mode(value)
                except CommandDenied:   # 25 m > DEPTH_MAX: refused, as it should be
                    pass
                # Lockstep goes on while the answer is awaited: the change is made between the two.
                sent[kind, value] = (t, gcs.telemetry.vehicle_time_s)
                t = gcs.telemetry.vehicle_time_s
                answered.append(t)
    cfg = RunConfig(duration_s=14.0, log_dir=str(tmp_path_factory.mktemp("logs")), echo_stderr=False,
                    world="ideal", estimator="truth")
    result = run_sitl(cfg, on_tick=act)
    assert len(sent) == len(EVENTS), "the run ended before every event was sent"
    return result, sent


def within(t, span, after=0.0):
    """t inside (sent, answered) as the station knew the vehicle's clock: from LOCAL_POSITION_NED, 5 Hz
    of simulated time, so up to 0.2 s behind, plus one 20 ms frame."""
    return span[0] - 0.02 <= t <= span[1] + 0.22 + after


@pytest.mark.process
def test_the_plot_draws_the_held_setpoint_and_marks_the_refused_request(eventful_run):
    result, sent = eventful_run
    data = read_plot_data(result.logs["autopilot"])
    ts, held = data.series["setpoint"]
    assert set(held) == {2.0, 1.0}                       # 25 m was never held
    assert within(ts[held.index(1.0)], sent["depth", 1.0], after=0.1)   # z_ref: at the next 50 Hz tick
    refused_t, refused = data.series["refused request"]
    assert set(refused) == {25.0} and within(refused_t[0], sent["depth", 25.0])
    assert {25.0, 1.0} <= set(data.series["requested setpoint"][1])
    # Armed before the first frame (t = 0) to the end; the modes in order, each change when it was made.
    assert [a for _, _, a in data.armed] == [True] and data.armed[0][:2] == (0.0, data.t_end)
    assert [m for _, _, m in data.modes] == ["ALT_HOLD", "MANUAL", "ALT_HOLD"]
    assert within(data.modes[1][0], sent["mode", "MANUAL"])
    assert within(data.modes[2][0], sent["mode", "ALT_HOLD"])
    assert data.fin_max_deg == 20.0 and "armed and mode" not in data.absent


@pytest.mark.process
def test_run_plot_writes_the_figure_with_the_actual_fin(eventful_run, tmp_path):
    result, _ = eventful_run
    png = write_run_plot(result, tmp_path / "run.png")
    with Image.open(png) as image:
        assert image.format == "PNG" and image.size == (1100, 1100)
    assert build_parser().parse_args(["run", "--plot", "x.png"]).plot == "x.png"
    data = read_plot_data(result.logs["autopilot"])
    assert ACTUAL_FIN not in data.series     # on no message: only `taipan run` knows it


@pytest.mark.process
def test_the_simulators_log_gives_the_spans_and_fins_in_degrees_too(eventful_run):
    """The SITL hears the autopilot's HEARTBEAT on the sim link; its vehicle gives the fin limit."""
    result, _ = eventful_run
    data = read_plot_data(result.logs["sitl"])
    assert [a for _, _, a in data.armed] == [True] and data.fin_max_deg == 20.0
    assert [m for _, _, m in data.modes] == ["ALT_HOLD", "MANUAL", "ALT_HOLD"]   # 1 Hz beats: one in MANUAL
    assert "setpoint" in data.absent and "requested setpoint" not in data.series
