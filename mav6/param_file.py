"""The parameter file: QGroundControl's ``.params`` text, read by one function.

Used by the autopilot (``--params``, ``autopilot.params.ParamRegistry.load``) and by
``gcs_tools params load|diff``, so a file one accepts the other accepts too. The
reference is QGroundControl's ParameterManager (saveToStream / loadFromStream):

- a line starting with ``#`` is a comment; blank lines are skipped;
- a parameter line has 5 tab-separated fields: ``vehicle-id  component-id  name
  value  type``, ``type`` a MAV_PARAM_TYPE number (6 INT32, 9 REAL32);
- a plain ``NAME VALUE`` line (2 fields, tabs or spaces) is accepted too (hand-written
  files, MAVProxy's ``param save``);
- anything else is refused with its line number, as is a value that is not a finite
  number or a type that is not an integer.

Pure text handling: no sockets, no pymavlink.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9


class ParamFileError(ValueError):
    """A line could not be parsed; the message names the file and the line, in one sentence."""


@dataclass(frozen=True)
class ParamLine:
    line: int  # 1-based line number in the file
    name: str
    value: float  # finite
    text: str  # the value as written
    type: int | None  # MAV_PARAM_TYPE, None on a NAME VALUE line
    sysid: int | None = None
    compid: int | None = None


def parse_param_file(text: str, source: str = "<text>") -> list[ParamLine]:
    """Every parameter line of ``text`` in order (a name may repeat: the last one wins for a loader).
    Raises :class:`ParamFileError` at the first line that is not a comment, a QGC line or NAME VALUE."""
    out: list[ParamLine] = []
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        f = line.split("\t") if "\t" in line else line.split()
        f = [x.strip() for x in f]
        if len(f) == 5:
            sysid, compid, name, value, ptype = f
        elif len(f) == 2:
            name, value = f
            sysid = compid = ptype = None
        else:
            raise ParamFileError(f"{source} line {n}: expected 'NAME VALUE' or QGroundControl's 5 tab-separated "
                                 f"fields (vehicle-id, component-id, name, value, type), found {len(f)}")
        try:
            v = float(value)
        except ValueError:
            raise ParamFileError(f"{source} line {n}: {name} = {value!r} is not a number") from None
        if not math.isfinite(v):
            raise ParamFileError(f"{source} line {n}: {name} = {value} is not a finite number")
        try:
            ids = [None if x is None else int(x) for x in (ptype, sysid, compid)]
        except ValueError:
            raise ParamFileError(f"{source} line {n}: vehicle-id, component-id and type must be integers") from None
        out.append(ParamLine(n, name, v, value, *ids))
    return out


__all__ = ["MAV_PARAM_TYPE_INT32", "MAV_PARAM_TYPE_REAL32", "ParamFileError", "ParamLine", "parse_param_file"]
