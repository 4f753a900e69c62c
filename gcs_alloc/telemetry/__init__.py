"""Telemetry: MAVLink messages in, per-vehicle state with units, frames and uncertainty out.

``codec`` turns wire integers into values with units (the only place that does), ``state`` and
``registry`` keep the latest state of every (sysid, compid) and choose its covariance source,
``propagate`` brings a state to decision time. All of it is pure: time is injected as ``now_s``
(monotonic seconds), nothing here opens a socket or reads a clock.
"""
