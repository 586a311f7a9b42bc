"""The figure of one recording (`taipan log plot`, `taipan run --plot`): what the vehicle did and held.

Read from the standard messages of a log (docs/recording.md "Tools"), the autopilot's view first:
- depth and pitch: the truth ODOMETRY (frame_id MAV_FRAME_LOCAL_NED; the DVL's ODOMETRY, in the body
  frame with NaN position, is not a state) or else HIL_STATE_QUATERNION;
- the setpoint the autopilot held: its POSITION_TARGET_LOCAL_NED echo and its law telemetry's
  ``z_ref`` (below). A request it refused (SET_POSITION_TARGET_* answered by a "setpoint rejected" STATUSTEXT)
  is a red cross, never a step of the setpoint; a log without the held setpoint (no autopilot
  telemetry in it) draws the requests, labelled as such;
- armed and flight mode: the autopilot's HEARTBEAT (base_mode's armed flag, custom_mode as ArduSub's
  mode) and its STATUSTEXT announcing a change ("armed", "disarmed", "mode ALT_HOLD"), so a change
  shows when it was made, not at the next 1 Hz HEARTBEAT; armed time shaded on every panel, both
  labelled in a strip at the top;
- fins: HIL_ACTUATOR_CONTROLS controls[0] (stern plane) and [1] (rudder) in degrees when the log gives
  the fin limit (the autopilot's FIN_MAX_DEG, the simulator's vehicle), else as the fraction of the
  limit they are sent as; the propeller controls[2] (fraction of RPM_MAX) on the right axis;
- sigma and u: the law telemetry (taipan_link.law_telemetry): the DEBUG_FLOAT_ARRAY when the log has
  it (every tick in `taipan run`'s logs), else the NAMED_VALUE_FLOAT of the same values.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

from groundstation.client import ARDUSUB_MODES as MODE_NUMBERS, MODE_NAMES
from taipan_link.law_telemetry import LAW_ARRAY_NAME, law_array_values
from taipan_link.reading.log_summary import summarize
from taipan_link.reading.reader import iter_records
from taipan_sitl.run_record import SitlRunRecord

# Which end a standard message is read from when a file has both (e.g. one process recording both
# links): the autopilot's view, state and setpoints received, commands, telemetry and internals sent.
PREFERRED_DIRECTION = {
    "ODOMETRY": "in", "HIL_STATE_QUATERNION": "in", "SET_POSITION_TARGET_LOCAL_NED": "in",
    "SET_POSITION_TARGET_GLOBAL_INT": "in", "HIL_ACTUATOR_CONTROLS": "out", "NAMED_VALUE_FLOAT": "out",
    "DEBUG_FLOAT_ARRAY": "out",
    "POSITION_TARGET_LOCAL_NED": "out", "STATUSTEXT": "out",
}
POSITION_TARGET_IGNORE_Z = 4   # MAVLink POSITION_TARGET_TYPEMASK_Z_IGNORE (bit 2)
MAV_FRAME_LOCAL_NED = 1        # the truth ODOMETRY's frame_id (the DVL's is MAV_FRAME_BODY_FRD)
MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID = 6, 8   # HEARTBEATs that are not the vehicle's autopilot
ARMED_FLAG = 128               # MAV_MODE_FLAG_SAFETY_ARMED
REFUSED_TEXT = "setpoint rejected"   # the autopilot's STATUSTEXT for a refused setpoint (autopilot.core)
FIN_CHANNELS = (("stern plane", 0), ("rudder", 1), ("propeller", 2))
# The stern plane's actual angle (deg) is on no message: `taipan run --plot` adds it from the run's
# trajectory (taipan.launch.run_logs: the simulator replayed on its recorded commands).
ACTUAL_FIN = "stern plane actual"


@dataclass
class PlotData:
    series: dict[str, tuple[list[float], list[float]]] = field(default_factory=dict)
    absent: dict[str, str] = field(default_factory=dict)
    time_label: str = ""
    armed: list[tuple[float, float, bool]] = field(default_factory=list)   # (start, end, armed)
    modes: list[tuple[float, float, str]] = field(default_factory=list)    # (start, end, mode name)
    fin_max_deg: float | None = None
    t_end: float = 0.0
    state_source: str = ""   # where depth and pitch come from: the simulator's truth, named by message


def time_axis(summary):
    """(axis label, record -> seconds) of a file: its simulation time when it has one (t = 0 at the
    simulation's start; in a file with the simulation clock in publish_time, a frame recorded before
    that clock started carries the wall clock and is put at t = 0), else the wall clock since its first
    message. `plot` draws against it and `export` writes it as the `t_s` column."""
    if summary.sim_log_time:   # a lockstep file of format 2: log_time is the simulation clock
        def sim_seconds(record):
            return record.log_time / 1e9
        return "simulation time [s]", sim_seconds
    if summary.sim_time:
        def stamped_seconds(record):
            return 0.0 if record.publish_time == record.log_time else record.publish_time / 1e9
        return "simulation time [s]", stamped_seconds

    def wall_seconds(record):
        return (record.log_time - summary.first_log_time) / 1e9
    return "wall time since first message [s]", wall_seconds


def _pitch_from_quaternion(q) -> float:
    """theta (rad, > 0 nose up) from MAVLink's [w, x, y, z] body-to-NED quaternion (ZYX Euler)."""
    w, x, y, z = q
    return math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))


State = TypeVar("State")     # what a span holds: armed (bool) or the mode's name (str)


def _choose_topics(topics, name):
    """The topic to read `name` from: the preferred direction if recorded, else any other."""
    candidates = sorted(t for t in topics if t.split("/")[-1] == name)
    preferred = [t for t in candidates if t.split("/")[2] == PREFERRED_DIRECTION[name]]
    return (preferred or candidates)[:1]


def _spans(samples: list[tuple[float, State]], t_end: float) -> list[tuple[float, float, State]]:
    """(t, state) samples as (start, end, state) spans: a state holds from the sample that first shows
    it to the next that shows another (the last to t_end)."""
    spans: list[list] = []
    for t, state in samples:
        if spans and spans[-1][0] == t:   # changed at once (e.g. before the simulation clock, all t = 0)
            spans[-1][2] = state
            if len(spans) > 1 and spans[-2][2] == state:
                spans.pop()
                spans[-1][1] = t_end
            continue
        if spans and spans[-1][2] == state:
            continue
        if spans:
            spans[-1][1] = t
        spans.append([t, t_end, state])
    return [tuple(s) for s in spans]


def _fin_max_deg(summary) -> float | None:
    """The fin limit the controls are normalised to: the autopilot's FIN_MAX_DEG, or in the simulator's
    log its vehicle's max_deg (the same number: taipan.launch.vehicle_setup.vehicle_params)."""
    try:
        value = float(summary.metadata.get("taipan.params", {}).get("FIN_MAX_DEG", ""))
    except ValueError:
        try:
            value = float(SitlRunRecord.from_metadata(summary.metadata).vehicle.params["max_deg"])
        except (ValueError, KeyError, TypeError):
            return None
    return value if math.isfinite(value) and value > 0 else None


def read_plot_data(path: Path | str, progress=None) -> PlotData:
    """Everything the figure draws, from one recording; ``progress`` (a taipan.progress.Progress over
    the recording's messages) is updated as they are read."""
    summary = summarize(path)
    chosen = {name: _choose_topics(summary.topics, name) for name in PREFERRED_DIRECTION}
    # The autopilot's HEARTBEAT from whichever link has it (in the SITL's log: the sim link's, received);
    # the simulator's own and a ground station's are told apart by their fields below.
    chosen["HEARTBEAT"] = sorted(t for t in summary.topics if t.split("/")[-1] == "HEARTBEAT")
    if chosen["DEBUG_FLOAT_ARRAY"]:   # the law's values, every one the named values have (or more often)
        chosen["NAMED_VALUE_FLOAT"] = []
    wanted = {topic for topics in chosen.values() for topic in topics}
    state_topic = (chosen["ODOMETRY"] or chosen["HIL_STATE_QUATERNION"])[:1]
    label, seconds = time_axis(summary)
    data = PlotData(time_label=label, fin_max_deg=_fin_max_deg(summary))
    series = data.series
    armed_at: list[tuple[float, bool]] = []   # (t, armed) from HEARTBEATs and the "armed" texts
    modes_at: list[tuple[float, str]] = []    # (t, mode) from HEARTBEATs and the "mode X" texts
    pending: list[tuple[float, float]] = []   # requests not yet known to be refused or not

    def add(name, t, value):
        ts, vs = series.setdefault(name, ([], []))
        ts.append(t)
        vs.append(math.nan if value is None else value)

    def request(t, depth):
        add("requested setpoint", t, depth)
        pending.append((t, depth))

    def refused(text):
        """The request a "setpoint rejected" text answers: the one with the depth it names (several
        requests may come in one datagram batch, answered after), else the oldest."""
        named = re.search(r"depth (\S+) m", text)
        match = next((p for p in pending if named and f"{p[1]:g}" == named[1]), pending[0])
        pending.remove(match)
        add("refused request", *match)

    for count, record in enumerate(iter_records(path, wanted)):
        if progress is not None and count % 5000 == 0:
            progress.update(count)
        t, msg, name = seconds(record), record.data, record.msg_name
        if record.topic in state_topic:
            data.state_source = f"truth, {name}"   # the simulator's exact state, not the estimate
            if name == "ODOMETRY":
                if msg["frame_id"] != MAV_FRAME_LOCAL_NED or msg["z"] is None or None in msg["q"]:
                    continue   # the DVL's, or no position
                add("depth", t, msg["z"])
                add("pitch_deg", t, math.degrees(_pitch_from_quaternion(msg["q"])))
            else:
                add("depth", t, -msg["alt"] / 1000.0)   # alt: mm, up
                add("pitch_deg", t, math.degrees(_pitch_from_quaternion(msg["attitude_quaternion"])))
        elif name == "SET_POSITION_TARGET_LOCAL_NED" and not msg["type_mask"] & POSITION_TARGET_IGNORE_Z:
            request(t, msg["z"])
        elif name == "SET_POSITION_TARGET_GLOBAL_INT" and not msg["type_mask"] & POSITION_TARGET_IGNORE_Z:
            request(t, -msg["alt"])              # ArduSub: alt = -depth
        elif name == "STATUSTEXT":
            text = msg["text"] or ""
            if pending and text.startswith(REFUSED_TEXT):
                refused(text)
            elif text in ("armed", "disarmed"):   # the autopilot's own announcements, at the change
                armed_at.append((t, text == "armed"))
            elif text.startswith("mode ") and text[5:] in MODE_NUMBERS:
                modes_at.append((t, text[5:]))
        elif name == "POSITION_TARGET_LOCAL_NED":
            add("setpoint", t, msg["z"])
            pending.clear()   # the echo follows the answer: a request not refused by now was held
        elif name == "HIL_ACTUATOR_CONTROLS":
            for label_, index in FIN_CHANNELS:
                add(label_, t, msg["controls"][index])
        elif name in ("NAMED_VALUE_FLOAT", "DEBUG_FLOAT_ARRAY"):
            values = ({msg["name"]: msg["value"]} if name == "NAMED_VALUE_FLOAT"
                      else law_array_values(msg["name"], msg["data"]))
            for key, value in values.items():
                if key in ("sigma", "u"):
                    add(key, t, value)
                elif key == "z_ref":
                    add("setpoint", t, value)
        elif name == "HEARTBEAT" and msg["type"] != MAV_TYPE_GCS and msg["autopilot"] != MAV_AUTOPILOT_INVALID:
            armed_at.append((t, bool(msg["base_mode"] & ARMED_FLAG)))
            modes_at.append((t, MODE_NAMES.get(msg["custom_mode"], f"mode {msg['custom_mode']}")))
    if "setpoint" in series:   # two sources of the same quantity (echo and telemetry): one step line
        ts, vs = series["setpoint"]
        ordered = sorted(zip(ts, vs), key=lambda p: p[0])
        series["setpoint"] = ([p[0] for p in ordered], [p[1] for p in ordered])
    data.t_end = max((ts[-1] for ts, _ in series.values() if ts), default=0.0)
    if armed_at:   # sorted by time, stably: a text and a HEARTBEAT at the same time keep their order
        data.t_end = max(data.t_end, armed_at[-1][0], modes_at[-1][0] if modes_at else 0.0)
        data.armed = _spans(sorted(armed_at, key=lambda x: x[0]), data.t_end)
        data.modes = _spans(sorted(modes_at, key=lambda x: x[0]), data.t_end)
    absent = data.absent
    if "depth" not in series:
        absent["depth"] = absent["pitch_deg"] = "no truth ODOMETRY or HIL_STATE_QUATERNION"
    if "setpoint" not in series:
        absent["setpoint"] = ("no POSITION_TARGET_LOCAL_NED or law telemetry z_ref (the setpoint held)"
                              + ("; requests drawn instead" if "requested setpoint" in series else ""))
    if FIN_CHANNELS[0][0] not in series:
        absent["fins"] = "no HIL_ACTUATOR_CONTROLS"
    for name in ("sigma", "u"):
        if name not in series:
            absent[name] = f"no DEBUG_FLOAT_ARRAY {LAW_ARRAY_NAME!r} or NAMED_VALUE_FLOAT named {name!r}"
    if not armed_at:
        absent["armed and mode"] = "no HEARTBEAT of the vehicle's autopilot"
    return data


ARMED_COLOUR = "#2ca02c"
MODE_COLOURS = ("#1f77b4", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22")


def draw(data: PlotData, output: Path | str, title: str) -> Path:
    """The figure as a PNG: a strip of armed and mode spans, then depth, pitch, fins, sigma and u."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series, absent = data.series, data.absent
    fig, axes = plt.subplots(5, 1, sharex=True, figsize=(11, 11),
                             gridspec_kw={"height_ratios": [0.5, 2, 1.3, 1.3, 1.3]})
    strip, depth_ax, pitch_ax, fin_ax, sigma_ax = axes
    _draw_state_strip(strip, data)
    for ax in axes[1:]:   # armed time shaded on every panel
        for start, end, armed in data.armed:
            if armed:
                ax.axvspan(start, end, color=ARMED_COLOUR, alpha=0.08, linewidth=0)

    source = f" ({data.state_source})" if data.state_source else ""
    if "depth" in series:
        depth_ax.plot(*series["depth"], label=f"depth{source}", linewidth=1.2, color="#1f77b4")
    if "setpoint" in series:
        ts, vs = series["setpoint"]
        depth_ax.step(ts + [data.t_end], vs + vs[-1:], where="post", linestyle="--", color="black",
                      linewidth=1, label="setpoint held")
        # The settling band of taipan.metrics: +-2 % of each step, from the depth held before it (the
        # surface before the first).
        steps = [abs(v - p) for p, v in zip([0.0] + vs[:-1], vs)]
        lower = [v - 0.02 * d for v, d in zip(vs, steps)]
        upper = [v + 0.02 * d for v, d in zip(vs, steps)]
        depth_ax.fill_between(ts + [data.t_end], lower + lower[-1:], upper + upper[-1:], step="post",
                              color="black", alpha=0.25, linewidth=0, label="±2 % of the step (settling)")
    elif "requested setpoint" in series:
        ts, vs = series["requested setpoint"]
        depth_ax.step(ts + [data.t_end], vs + vs[-1:], where="post", linestyle=":", color="gray",
                      label="setpoint requested (held one not in this log)")
    if "refused request" in series:
        ts, vs = series["refused request"]
        # Refused depths can be far off the dive (25 m against 2 m): marked at the panel's edge with
        # their value, so they neither stretch the axis nor hide.
        for t, v in zip(ts, vs):
            depth_ax.annotate(f"refused {v:g} m", (t, 1.0), xycoords=("data", "axes fraction"),
                              xytext=(0, -4), textcoords="offset points", ha="center", va="top",
                              fontsize="small", color="#d62728")
        depth_ax.plot(ts, [1.0] * len(ts), "v", color="#d62728", transform=depth_ax.get_xaxis_transform(),
                      label="refused request", clip_on=False)
    depth_ax.set_ylabel("depth [m]")
    depth_ax.invert_yaxis()   # depth grows downwards

    if "pitch_deg" in series:
        pitch_ax.plot(*series["pitch_deg"], label=f"pitch{source}", linewidth=1, color="#1f77b4")
    pitch_ax.set_ylabel("pitch θ [deg]\n(> 0 nose up)")

    scale = 1.0 if data.fin_max_deg is None else data.fin_max_deg
    for name, colour in (("stern plane", "#1f77b4"), ("rudder", "#ff7f0e")):
        if name in series:
            ts, vs = series[name]
            fin_ax.plot(ts, [v * scale for v in vs], label=f"{name} command", linewidth=1, color=colour)
    if ACTUAL_FIN in series and data.fin_max_deg:   # degrees, given by whoever knows it (`taipan run`)
        fin_ax.plot(*series[ACTUAL_FIN], label=ACTUAL_FIN, linewidth=1.2, color="#d62728")
    if data.fin_max_deg:   # the limits the actuator saturates at (FIN_MAX_DEG)
        for sign in (1, -1):
            fin_ax.axhline(sign * data.fin_max_deg, color="black", linestyle=":", linewidth=0.9,
                           label=f"fin limit ±{data.fin_max_deg:g} deg" if sign > 0 else None)
    fin_ax.set_ylabel("stern plane, rudder\n[deg]" if data.fin_max_deg else "fin command\n[fraction of limit]")
    if "propeller" in series:
        prop_ax = fin_ax.twinx()
        prop_ax.plot(*series["propeller"], label="propeller", linewidth=1, color="#7f7f7f")
        prop_ax.set_ylabel("propeller\n[fraction of RPM_MAX]", color="#7f7f7f")
        prop_ax.set_ylim(-0.05, 1.05)
    no_entries: tuple[list, list] = ([], [])
    handles, labels = (a + b for a, b in zip(fin_ax.get_legend_handles_labels(),
                                             prop_ax.get_legend_handles_labels() if "propeller" in series
                                             else no_entries))
    if handles:
        _legend_above(fin_ax, handles, labels)

    for name, colour in (("sigma", "#1f77b4"), ("u", "#ff7f0e")):
        if name in series:
            sigma_ax.plot(*series[name], label=name, linewidth=1, color=colour)
    sigma_ax.set_ylabel("σ [m/s], u [-]")

    for ax, quantities in ((depth_ax, ("depth", "setpoint")), (pitch_ax, ("pitch_deg",)),
                           (fin_ax, ("fins",)), (sigma_ax, ("sigma", "u"))):
        missing = [q for q in quantities if q in absent]
        if missing and not ax.lines:   # an empty panel: why, in its middle
            ax.text(0.5, 0.5, "absent\n" + "\n".join(f"{q}: {absent[q]}" for q in missing),
                    transform=ax.transAxes, ha="center", va="center", color="gray", fontsize="small")
        elif missing:                  # beside data: named above the panel's left corner, off the data
            ax.set_title("absent: " + ", ".join(missing), loc="left", fontsize="small", color="gray")
        ax.grid(True, alpha=0.3)
        if ax is not fin_ax and ax.get_legend_handles_labels()[0]:
            _legend_above(ax, *ax.get_legend_handles_labels())
    axes[-1].set_xlabel(data.time_label)
    axes[-1].set_xlim(0.0, max(data.t_end, 1e-3))
    fig.suptitle(title)
    fig.tight_layout()
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=100)
    plt.close(fig)
    return output


def _legend_above(ax, handles, labels) -> None:
    """A one-row legend over the panel's top right corner, between the panels: never on the data."""
    ax.legend(handles, labels, loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=len(labels),
              fontsize="small", frameon=False, borderaxespad=0.1)


def _draw_state_strip(ax, data: PlotData) -> None:
    """Two rows: armed / disarmed, and the flight mode, each span labelled."""
    names = sorted({m for _, _, m in data.modes})   # one colour per mode, the same in every span
    rows = (("armed", 1, [(s, e, "ARMED" if a else "disarmed", ARMED_COLOUR if a else "#d9d9d9")
                          for s, e, a in data.armed]),
            ("mode", 0, [(s, e, m, MODE_COLOURS[names.index(m) % len(MODE_COLOURS)])
                         for s, e, m in data.modes]))
    for _, y, spans in rows:
        for start, end, text, colour in spans:
            ax.broken_barh([(start, end - start)], (y + 0.1, 0.8), color=colour, alpha=0.6)
            if end - start >= 0.04 * max(data.t_end, 1e-9):   # a label only where it fits
                ax.text((start + end) / 2, y + 0.5, text, ha="center", va="center", fontsize="small",
                        clip_on=True)
    ax.set_ylim(0, 2)
    ax.set_yticks([0.5, 1.5], ["mode", "armed"])
    ax.tick_params(axis="y", length=0)
    if not data.armed:
        ax.text(0.5, 0.5, "absent: armed and mode (no HEARTBEAT of the vehicle's autopilot)",
                transform=ax.transAxes, ha="center", va="center", color="gray", fontsize="small")
