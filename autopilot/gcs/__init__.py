"""The autopilot's ground-station side: MAVLink to QGroundControl, MAVSDK, MAVProxy, pymavlink.

``interface`` is the seam the commander implements (no pymavlink there);
``link`` is the MAVLink endpoint (the only code here that imports pymavlink,
with its helper modules ``transport``, ``streams``, ``commands``,
``params_protocol``, ``mission_protocol``).
"""
