"""MAVLink identities and sizes of the product's wire, named once (numpy- and pymavlink-free:
the command line reads them before anything heavy is imported)."""

AUTOPILOT_COMPID = 1          # the vehicle (MAV_COMP_ID_AUTOPILOT1)
COMPANION_COMPID = 191        # the AFTTCS companion (MAV_COMP_ID_ONBOARD_COMPUTER)
PREDICTED_BLOCKS = 3          # inputs predicted with each command (frames.encode_plan)
DRIVER_SYSID = 255            # the scripted-run driver, a ground station (MAVLink's GCS id)
DRIVER_COMPID = 190           # MAV_COMP_ID_MISSIONPLANNER
