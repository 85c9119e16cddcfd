"""The one parameter-file parser (mav6/param_file.py), QGroundControl's .params format, and that the
autopilot's registry and ``gcs_tools params`` accept and refuse the same files."""

from __future__ import annotations

import pytest

from autopilot.params import ParamError
from autopilot.registry import build_registry
from gcs_tools.connect import ToolError
from gcs_tools.params import read_file
from mav6.param_file import ParamFileError, parse_param_file

# As QGroundControl saves it (ParameterManager::saveToStream)
QGC_FILE = """# Onboard parameters for Vehicle 1
#
# Stack: PX4 Pro
# Vehicle: Multi-Rotor
#
# Vehicle-Id Component-Id Name Value Type
1\t1\tMIS_TAKEOFF_ALT\t4.5\t9
1\t1\tNAV_DLL_ACT\t2\t6
"""


def test_qgc_lines_give_name_value_type_and_ids():
    lines = parse_param_file(QGC_FILE, "qgc.params")
    assert [(p.name, p.value, p.type, p.sysid, p.compid, p.line) for p in lines] == [
        ("MIS_TAKEOFF_ALT", 4.5, 9, 1, 1, 7), ("NAV_DLL_ACT", 2.0, 6, 1, 1, 8)]
    assert lines[0].text == "4.5"


def test_name_value_lines_with_spaces_or_a_tab():
    lines = parse_param_file("MIS_TAKEOFF_ALT 4.5\nNAV_DLL_ACT\t2\n\n   # indented comment\n")
    assert [(p.name, p.value, p.type) for p in lines] == [("MIS_TAKEOFF_ALT", 4.5, None), ("NAV_DLL_ACT", 2.0, None)]


@pytest.mark.parametrize("text, why", [
    ("ONLY_A_NAME\n", "line 1: expected 'NAME VALUE' or QGroundControl's 5 tab-separated fields"),
    ("1\t1\tMIS_TAKEOFF_ALT\t4.5\n", "found 4"),  # the type is missing: QGC refuses it too
    ("1\t1\tMIS_TAKEOFF_ALT\t4.5\t9\textra\n", "found 6"),
    ("# c\nMIS_TAKEOFF_ALT abc\n", "line 2: MIS_TAKEOFF_ALT = 'abc' is not a number"),
    ("MIS_TAKEOFF_ALT nan\n", "is not a finite number"),
    ("1\t1\tMIS_TAKEOFF_ALT\t4.5\tREAL32\n", "must be integers"),
])
def test_malformed_lines_are_refused_with_their_line(text, why):
    with pytest.raises(ParamFileError, match="f.params line") as e:
        parse_param_file(text, "f.params")
    assert why in str(e.value)


@pytest.mark.parametrize("text", [QGC_FILE, "MIS_TAKEOFF_ALT 4.5\n"])
def test_the_autopilot_and_the_tool_load_the_same_files(tmp_path, text):
    f = tmp_path / "p.params"
    f.write_text(text)
    reg = build_registry()
    assert reg.load(f) == []
    assert reg["MIS_TAKEOFF_ALT"] == 4.5
    assert read_file(f)["MIS_TAKEOFF_ALT"][0] == 4.5


@pytest.mark.parametrize("text", ["1\t1\tMIS_TAKEOFF_ALT\t4.5\n", "A B C\n", "MIS_TAKEOFF_ALT x\n"])
def test_the_autopilot_and_the_tool_refuse_the_same_files(tmp_path, text):
    f = tmp_path / "p.params"
    f.write_text(text)
    with pytest.raises(ParamError, match="line 1"):
        build_registry().load(f)
    with pytest.raises(ToolError, match="line 1"):
        read_file(f)


def test_the_autopilots_own_file_parses_back_to_its_values(tmp_path):
    reg = build_registry()
    reg.set("MIS_TAKEOFF_ALT", 7.25)
    reg.save(tmp_path / "saved.params")
    lines = {p.name: p for p in parse_param_file((tmp_path / "saved.params").read_text())}
    assert len(lines) == len(reg)
    assert lines["MIS_TAKEOFF_ALT"].value == 7.25 and lines["MIS_TAKEOFF_ALT"].type == 9
    assert lines["NAV_DLL_ACT"].type == 6
    again = build_registry()
    assert again.load(tmp_path / "saved.params") == [] and again.values() == reg.values()


def test_unknown_names_and_values_out_of_range_are_warnings_for_the_autopilot(tmp_path):
    f = tmp_path / "p.params"
    f.write_text("NOT_A_PARAM 1\nMIS_TAKEOFF_ALT 5000\n")
    warnings = build_registry().load(f)
    assert len(warnings) == 2 and "line 1: unknown parameter NOT_A_PARAM ignored" in warnings[0]
    assert "line 2:" in warnings[1]
