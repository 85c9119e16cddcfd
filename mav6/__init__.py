"""Definitions shared by the SITL, the autopilot and the tools.

Pure code only: no sockets, no clocks, no pymavlink. Everything here is the
project's one statement of a convention (quaternion order, geodesy, the ISA
atmosphere, the vehicle file, the parameter file, the wire's roundings), so the
two processes cannot disagree on it. The link and process plumbing they share
(MAVLink bytes, addresses and ports, waiting on sockets, signals) is
``mav6.link``.
"""
