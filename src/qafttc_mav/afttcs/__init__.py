"""The AFTTCS (offboard side): ATSKF fault diagnosis, MRAC, RBFNN, fault compensation.

Never imports :mod:`qafttc_mav.vehicle` (the truth model) nor :mod:`qafttc_mav.mavlink`.
"""
