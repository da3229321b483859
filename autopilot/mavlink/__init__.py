"""The MAVLink ground-station endpoint (PX4-compatible for MAVSDK, MAVProxy, pymavlink).

- :mod:`.endpoint`: :class:`MavlinkEndpoint`, the links' receive/answer/send loop on the wall
  clock; :mod:`.link`: one UDP link and its clients.
- :mod:`.framing`: the frames of one datagram, found and decoded with bounded work (pure).
- :mod:`.signing`: MAVLink 2 signing (key file, SETUP_SIGNING, MAV_SIGN_CFG) on pymavlink's.
- :mod:`.telemetry`: autopilot state -> HEARTBEAT, SYS_STATUS, positions, ... (pure).
- :mod:`.params_proto`: the parameter protocol with PX4's bytewise int encoding (pure).
- :mod:`.commands`: COMMAND_LONG / COMMAND_INT -> autopilot calls -> COMMAND_ACK (pure).
- :mod:`.missions`, :mod:`.race_encoding`, :mod:`.offboard`: mission/fence/rally protocol,
  races as mission items, offboard setpoints (pure); :mod:`.services` wires them in.

See docs/mavlink.md.
"""
from autopilot.mavlink.endpoint import MavlinkEndpoint

__all__ = ["MavlinkEndpoint"]
