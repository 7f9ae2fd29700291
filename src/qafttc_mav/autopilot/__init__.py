"""The vehicle's autopilot logic, apart from MAVLink: arming, land detection, flight modes,
the navigator that turns modes and missions into the AFTTCS's position set-point."""
