"""Definitions shared by the SITL, the autopilot and the tools.

Pure code only: no sockets, no clocks, no pymavlink. Everything here is the
project's one statement of a convention (quaternion order, geodesy, the ISA
atmosphere, the vehicle file, the parameter file, the wire's roundings), so the
two processes cannot disagree on it. The link and process plumbing they share
(MAVLink bytes, addresses and ports, waiting on sockets, signals) is
``mav6.link``.
"""

import os as _os

# Numba's LLVM optimisation level for every flight kernel, set before numba is first imported
# (each package's __init__ imports mav6 first). Level 1 compiles the kernels in 18 % less CPU than
# numba's default 3 (15.2 s against 18.5 s for the autopilot's, AMD EPYC 2 vCPU) and runs them as
# fast: the per-tick profile and a 1000-flight batch are the same within noise, and a flight is bit
# for bit the same (no fast-math flags, so LLVM may not reorder floating point at any level).
# README "Start-up" has the figures. A NUMBA_OPT already in the environment wins.
_os.environ.setdefault("NUMBA_OPT", "1")

