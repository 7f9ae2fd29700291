"""The MAVLink adapter layer: the only package that speaks MAVLink's codec, and nothing above
the product's base modules (docs/architecture.md, "Packages").

- :mod:`.frames`    -- the one place that converts the paper's z-up frame to MAVLink's NED/FRD,
  and the fault monitor's events to and from STATUSTEXT
- :mod:`.link`      -- UDP endpoints: pymavlink framing, robust parsing, drop counters, tlog
- :mod:`.signing`   -- MAVLink 2 signing with pymavlink's code (keys, timestamps, SETUP_SIGNING)
- :mod:`.ports`     -- the UDP ports of instance i (PX4's scheme)
- :mod:`.ids`       -- the component ids and sizes of the product's wire

The processes that use it: the vehicle (:mod:`qafttc_mav.sitl`), the companion
(:mod:`qafttc_mav.companion`), the scripted runs (:mod:`qafttc_mav.orchestration`).
"""
