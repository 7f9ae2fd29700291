"""In-process closed loop: the reference that MAVLink runs are checked against."""
