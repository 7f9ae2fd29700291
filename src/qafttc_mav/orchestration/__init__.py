"""Processes working together: a scripted flight over MAVLink (:mod:`.driver`: start the SITL
and the companion, fly a scenario, record it) and a pair kept for many flights (:mod:`.pair`,
the campaigns' MAVLink transport)."""
