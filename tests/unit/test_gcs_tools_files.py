"""gcs_tools file formats without a vehicle: .plan / .waypoints, parameter files, the CLI's error sentences."""

from __future__ import annotations

import json
import math

import pytest

from gcs_tools.connect import ToolError
from gcs_tools.mission import read_mission, same_items, write_mission
from gcs_tools.params import Param, format_value, read_file, write_file
from tests.gcs_tools_support import one_sentence_error, run_tool
from tests.support import free_instance

HOME = (47.397742, 8.545594, 488.0)


def plan(items, home=HOME):
    return {"fileType": "Plan", "version": 1, "mission": {"version": 2, "items": items,
                                                          "plannedHomePosition": list(home)}}


def simple(command, frame, params, auto=True):
    return {"type": "SimpleItem", "command": command, "frame": frame, "params": params, "autoContinue": auto}


GOOD = [simple(22, 3, [0, 0, 0, None, 0, 0, 5]), simple(16, 3, [2, 0, 0, None, 47.397832, 8.545594, 5]),
        simple(21, 3, [0, 0, 0, None, 0, 0, 0])]


def test_plan_reads_and_writes_back_both_formats(tmp_path):
    f = tmp_path / "m.plan"
    f.write_text(json.dumps(plan(GOOD)))
    mf = read_mission(f)
    assert [it.command for it in mf.items] == [22, 16, 21] and mf.home == HOME
    assert mf.items[1].x == 473978320 and mf.items[1].param1 == 2 and math.isnan(mf.items[1].param4)
    for out in (tmp_path / "back.plan", tmp_path / "back.waypoints"):
        write_mission(out, mf.items, mf.home)
        again = read_mission(out)
        assert same_items(again.items, mf.items) and again.home == pytest.approx(HOME)
    lines = (tmp_path / "back.waypoints").read_text().splitlines()
    assert lines[0] == "QGC WPL 110" and lines[1].split("\t")[:4] == ["0", "1", "0", "16"]  # line 0 is home
    assert len(lines) == 5 and all(len(ln.split("\t")) == 12 for ln in lines[1:])


@pytest.mark.parametrize("items, where, why", [
    ([GOOD[0], simple(16, 3, [0, 0, 0, None, 47.4, 8.5, 5000])], "mission.items[1]", "altitude 5000"),
    ([simple(999, 3, [0, 0, 0, 0, 47.4, 8.5, 5])], "mission.items[0]", "command 999 is not supported"),
    ([GOOD[0], {"type": "ComplexItem", "complexItemType": "survey"}], "mission.items[1]", "only SimpleItem"),
    ([simple(16, 3, [0, 0, 0])], "mission.items[0]", "list of 7"),
])
def test_a_bad_plan_names_the_item(tmp_path, items, where, why):
    f = tmp_path / "bad.plan"
    f.write_text(json.dumps(plan(items)))
    with pytest.raises(ToolError) as e:
        read_mission(f)
    assert where in str(e.value) and why in str(e.value)


def test_a_bad_waypoints_file_names_the_line(tmp_path):
    home = "0\t1\t0\t16\t0\t0\t0\t0\t47.397742\t8.545594\t488\t1"
    cases = {
        "QGC WPL 110\n" + home + "\n1\t0\t3\t16\t0\t0\t0\n": "line 3: expected 12 tab-separated fields, found 7",
        "QGC WPL 110\n" + home + "\n1\t0\t3\t16\t0\t0\t0\t0\t47.4\t8.5\t-500\t1\n": "line 3: mission item 0",
        "QGC WPL 110\n" + home + "\n2\t0\t3\t16\t0\t0\t0\t0\t47.4\t8.5\t5\t1\n": "line 3: index 2, expected 1",
        "hello\n": "line 1: expected the header",
        "QGC WPL 110\n" + home + "\n1\t0\t3\t16\tabc\t0\t0\t0\t47.4\t8.5\t5\t1\n": "line 3: 'abc' is not a number",
    }
    for text, why in cases.items():
        f = tmp_path / "bad.waypoints"
        f.write_text(text)
        with pytest.raises(ToolError) as e:
            read_mission(f)
        assert why in str(e.value), text


def test_parameter_file_round_trips_float32_exactly(tmp_path):
    params = {"A_FLOAT": Param("A_FLOAT", 0.10000000149011612, 9), "AN_INT": Param("AN_INT", -7, 6)}
    write_file(tmp_path / "p.params", params, 1, 1)
    back = read_file(tmp_path / "p.params")
    assert back == {"A_FLOAT": (0.1, 9), "AN_INT": (-7.0, 6)}
    assert format_value(0.10000000149011612, False) == "0.1"
    (tmp_path / "bad.params").write_text("# c\nNAME\n")
    with pytest.raises(ToolError, match="line 2"):
        read_file(tmp_path / "bad.params")


def test_cli_errors_are_one_sentence(tmp_path):
    n = free_instance()  # nothing runs there
    err = one_sentence_error(run_tool("goto", "15", "20", "30", "-i", str(n), "--timeout", "0.5"))
    assert f"no heartbeat on udpin:0.0.0.0:{14550 + n} within 0.5 s" in err
    (tmp_path / "bad.waypoints").write_text("QGC WPL 110\n0\t1\t0\t16\n")
    err = one_sentence_error(run_tool("mission", "upload", str(tmp_path / "bad.waypoints"), "-i", str(n)))
    assert "bad.waypoints line 2: expected 12 tab-separated fields" in err
    err = one_sentence_error(run_tool("plot", str(tmp_path / "missing.tlog")))
    assert "missing.tlog: no such file" in err
    err = one_sentence_error(run_tool("mode", "WARP", "-i", str(n)))
    assert "unknown flight mode 'WARP'" in err


def test_every_subcommand_has_help():
    for cmd in (["stack"], ["goto"], ["mission", "run"], ["params", "diff"], ["log"], ["plot"], ["demo"], []):
        proc = run_tool(*cmd, "--help", timeout=30)
        assert proc.returncode == 0 and "usage: gcs_tools" in proc.stdout
