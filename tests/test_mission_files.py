"""Mission files (groundstation.mission_files): QGC .plan and WPL 110 read into the items an upload sends,
written back from a download, and every bad file refused in one line naming the file and place."""
import json
import math

import pytest

from groundstation import cli
from groundstation.client import BadInput
from groundstation.mission_files import parse_plan, parse_wpl, plan_text, read_mission, wpl_text

WPL = ("QGC WPL 110\n"
       "0\t1\t0\t16\t0\t0\t0\t0\t43.52\t3.93\t584.0\t1\n"
       "1\t0\t3\t16\t2.5\t3\t0\t0\t43.5201\t3.9301\t-0.5\t1\n"
       "2\t0\t3\t178\t1\t0.7\t-1\t0\t0\t0\t0\t1\n"
       "3\t0\t3\t93\t4\t0\t0\t0\t0\t0\t0\t1\n")

PLAN = {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
        "mission": {"version": 2, "firmwareType": 3, "vehicleType": 12, "plannedHomePosition": [43.52, 3.93, 0],
                    "items": [{"type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": True,
                               "doJumpId": 1, "params": [0, 0, 0, None, 43.5201, 3.9301, -0.5]},
                              {"type": "SimpleItem", "command": 93, "frame": 2, "autoContinue": True,
                               "doJumpId": 2, "params": [4, 0, 0, 0, 0, 0, 0]}]}}


def test_wpl_reads_home_and_items_with_positions_in_deg_e7():
    items = parse_wpl(WPL, "dive.txt")
    assert [(i.seq, i.frame, i.command) for i in items] == [(0, 0, 16), (1, 3, 16), (2, 3, 178), (3, 3, 93)]
    assert (items[0].x, items[0].y, items[0].z, items[0].current) == (435200000, 39300000, 584.0, 1)
    assert (items[1].x, items[1].y, items[1].param1, items[1].param2) == (435201000, 39301000, 2.5, 3.0)
    assert (items[2].param2, items[2].x) == (0.7, 0)
    assert parse_wpl(wpl_text(items)) == items   # written as MAVProxy writes it, read back the same


def test_plan_reads_the_planned_home_as_item_0_and_null_as_nan():
    items = parse_plan(json.dumps(PLAN), "dive.plan")
    assert [(i.seq, i.command, i.x, i.y, i.z) for i in items] == [
        (0, 16, 435200000, 39300000, 0.0), (1, 16, 435201000, 39301000, -0.5), (2, 93, 0, 0, 0.0)]
    assert math.isnan(items[1].param4) and items[2].param1 == 4.0
    back = parse_plan(plan_text(items))
    assert [(i.command, i.x, i.y, i.z, i.param1) for i in back] == [(i.command, i.x, i.y, i.z, i.param1) for i in items]


def test_read_mission_tells_the_formats_apart_by_content(tmp_path):
    (tmp_path / "a.waypoints").write_text(WPL)
    (tmp_path / "b.txt").write_text(json.dumps(PLAN))
    assert len(read_mission(str(tmp_path / "a.waypoints"))) == 4
    assert len(read_mission(str(tmp_path / "b.txt"))) == 3


def plan_with(**changes):
    plan = json.loads(json.dumps(PLAN))
    item = plan["mission"]["items"][0]
    item.update(changes)
    return json.dumps(plan)


@pytest.mark.parametrize("text, message", [
    ("QGC WPL 100\n", "dive:1: expected 'QGC WPL 110'"),
    (WPL + "4\t0\t3\t16\t0\t0\t0\n", "dive:6: expected 12 columns"),
    (WPL + "5\t0\t3\t16\t0\t0\t0\t0\t0\t0\t-1\t1\n", "dive:6: seq 5, expected 4"),
    (WPL + "4\t0\t3\t16\t0\t0\t0\t0\tx\t0\t-1\t1\n", "dive:6: not numbers"),
    (WPL + "4\t0\t3\t16\t0\t0\t0\t0\t91\t0\t-1\t1\n", "dive:6: latitude 91.0 outside -90..90"),
    (WPL + "4\t0\t3\t16\t0\t0\t0\t0\t0\t0\tnan\t1\n", "dive:6: altitude nan is not finite"),
    ("QGC WPL 110\n", "dive: no waypoints"),
])
def test_bad_wpl_files_are_one_line_errors(text, message):
    with pytest.raises(BadInput) as err:
        parse_wpl(text, "dive")
    assert str(err.value).startswith(message) and "\n" not in str(err.value)


@pytest.mark.parametrize("text, message", [
    ("{", "dive:1: not JSON"),
    (json.dumps({"fileType": "Other"}), "dive: not a QGroundControl plan"),
    (plan_with(type="ComplexItem"), "dive: mission item 1: type 'ComplexItem' not supported"),
    (plan_with(params=[0, 0, 0]), "dive: mission item 1: params must be a list of 7 numbers"),
    (plan_with(params=[0, 0, 0, 0, 0, 0, "deep"]), "dive: mission item 1: param7 is not a number"),
    (plan_with(command="16"), "dive: mission item 1: command and frame must be integers"),
])
def test_bad_plan_files_are_one_line_errors(text, message):
    with pytest.raises(BadInput) as err:
        parse_plan(text, "dive")
    assert str(err.value).startswith(message) and "\n" not in str(err.value)


def test_taipan_gcs_refuses_a_bad_file_before_connecting(tmp_path, capsys):
    bad = tmp_path / "bad.plan"
    bad.write_bytes(b"\xff\xfe")
    # No vehicle listens: a file error must come first, exit 2, one line.
    assert cli.main(["--timeout", "0.1", "mission", "upload", str(bad)]) == cli.EXIT_BAD_INPUT
    assert capsys.readouterr().err == f"taipan-gcs: BadInput: {bad}: not a text file\n"
    assert cli.main(["--timeout", "0.1", "mission", "upload", str(tmp_path / "none.plan")]) == cli.EXIT_BAD_INPUT
    assert "cannot read mission" in capsys.readouterr().err
