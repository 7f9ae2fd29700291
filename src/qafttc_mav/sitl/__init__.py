"""The vehicle process (``qafttc-mav sitl``): the plant behind an autopilot's MAVLink face,
composed of services, one concern each (docs/architecture.md):

- :mod:`.vehicle`         the process: the plant, the navigator, the loops (lockstep, real time)
- :mod:`.router`          what arrives on the GCS and offboard links, and where it goes
- :mod:`.params_service`  the parameter protocol
- :mod:`.commands`        COMMAND_LONG / COMMAND_INT with truthful COMMAND_ACKs
- :mod:`.missions`        the mission protocol
- :mod:`.streams`         telemetry messages and their intervals
- :mod:`.clock`           simulated time and the lockstep hold
"""
