"""The plumbing the two programs and the tools share: MAVLink bytes, addresses, waiting, processes.

``mav6`` proper is conventions and pure math (quaternions, geodesy, the ISA
atmosphere, the vehicle file, the wire's roundings, the failure table): no
sockets, no clocks, no pymavlink. What does touch those lives here, so a reader
of ``mav6`` knows which is which:

- ``mavlink_io``: one datagram → messages, bounded (pymavlink's parser);
- ``fast_mavlink``: the small codec of the lockstep tick's messages, checked
  against pymavlink;
- ``urls``: ``udpin:``/``udpout:`` addresses from command lines;
- ``ports``: the default UDP ports and the ``-i N`` instance offset;
- ``waiting``: spin-then-block waiting for a datagram (``select``, the clock);
- ``process``: SIGTERM as Ctrl-C, and releasing LLVM's pages after the warm-up.
  It is no link code, but it is the same kind of thing (the operating system's,
  used by the same command lines that open the links), and 70 lines do not make
  a package of their own.
"""
