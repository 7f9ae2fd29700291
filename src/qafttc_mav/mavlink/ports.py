"""UDP ports of instance ``i``, as in PX4 SITL (docs/architecture.md).

- ``gcs_remote`` 14550: where every instance sends its GCS link (a GCS tells vehicles apart by
  system id, ``1+i``); the only port instances share.
- ``gcs_local`` 18570+i: the SITL's GCS-link port (ground tools send to it).
- ``offboard_local`` 14580+i: the SITL's offboard-link port.
- ``companion`` 14540+i for i < 10 (PX4's offboard API port); from i = 10 on, 14540+i would
  reach 14550 and the offboard ports 14580+, so those instances use 14680+(i-10) (above every
  other range: 14580..14679 offboard, 18570..18669 GCS).
"""

from __future__ import annotations

from dataclasses import dataclass

GCS_REMOTE_PORT = 14550
MAX_INSTANCE = 99


@dataclass(frozen=True)
class InstancePorts:
    instance: int
    gcs_remote: int
    gcs_local: int
    offboard_local: int
    companion: int

    @property
    def sysid(self) -> int:
        return 1 + self.instance


def check_instance(i: int) -> int:
    """``i`` if it is a valid instance number (0..99); ValueError with a clear message if not."""
    if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i <= MAX_INSTANCE:
        raise ValueError(f"instance must be an integer in 0..{MAX_INSTANCE}, got {i!r}")
    return i


def instance_ports(i: int) -> InstancePorts:
    """The ports of instance ``i`` (0..99)."""
    check_instance(i)
    companion = 14540 + i if i < 10 else 14680 + (i - 10)
    return InstancePorts(instance=i, gcs_remote=GCS_REMOTE_PORT, gcs_local=18570 + i,
                         offboard_local=14580 + i, companion=companion)
