"""The vehicle's autopilot logic, apart from MAVLink: the commander (arming), the land
detector, the navigator (modes -> the AFTTCS's position set-point), missions and returns, and
the failsafe that lands when the companion falls silent."""
