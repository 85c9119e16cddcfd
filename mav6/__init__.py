"""Definitions shared by the SITL, the autopilot and the tools.

Pure code only: no sockets, no clocks, no pymavlink. Everything here is the
project's one statement of a convention (quaternion order, geodesy, the ISA
atmosphere, port numbering), so the two processes cannot disagree on it.
"""
