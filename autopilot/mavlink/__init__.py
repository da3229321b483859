"""The MAVLink ground-station endpoint (PX4-compatible for MAVSDK, MAVProxy, pymavlink).

- :mod:`.endpoint`: :class:`MavlinkEndpoint`, the UDP links and the wall-clock scheduling.
- :mod:`.telemetry`: autopilot state -> HEARTBEAT, SYS_STATUS, positions, ... (pure).
- :mod:`.params_proto`: the parameter protocol with PX4's bytewise int encoding (pure).
- :mod:`.commands`: COMMAND_LONG / COMMAND_INT -> autopilot calls -> COMMAND_ACK (pure).
"""
from autopilot.mavlink.endpoint import MavlinkEndpoint

__all__ = ["MavlinkEndpoint"]
