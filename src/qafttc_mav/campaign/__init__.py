"""Fault-injection campaigns: many flights over faults, uncertainty and seeds, on a local
process pool or a Ray cluster, with the fault-tolerance envelope as the result."""
