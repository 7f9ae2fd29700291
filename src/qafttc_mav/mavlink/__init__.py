"""The MAVLink adapter layer: the only package that imports pymavlink.

- :mod:`.frames`    -- the one place that converts the paper's z-up frame to MAVLink's NED/FRD
- :mod:`.link`      -- UDP endpoints: pymavlink framing, robust parsing, drop counters, tlog
- :mod:`.ports`     -- the UDP ports of instance i (PX4's scheme)
- :mod:`.sitl`      -- ``qafttc-mav sitl``: the vehicle (truth model + an autopilot's MAVLink
  face), composed of the services :mod:`.router`, :mod:`.params_service`, :mod:`.commands`,
  :mod:`.missions`, :mod:`.streams` and :mod:`.clock` around the navigator
  (:mod:`qafttc_mav.autopilot.navigator`, no MAVLink in it)
- :mod:`.companion` -- ``qafttc-mav companion``: the AFTTCS as an offboard computer
- :mod:`.driver`    -- ``qafttc-mav run`` / ``inject``: scenario driver and process supervision
- :mod:`.pair`      -- a SITL + companion pair reset on the wire between lockstep flights
  (``campaign --transport mavlink``)
- :mod:`.signing`   -- MAVLink 2 signing with pymavlink's code (keys, timestamps, SETUP_SIGNING)
"""
