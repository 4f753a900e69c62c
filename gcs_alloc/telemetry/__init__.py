"""Telemetry: MAVLink messages in, per-vehicle state with units, frames and uncertainty out.

``codec`` turns wire integers into values with units (the only place that does), ``state`` and
``registry`` keep the latest state of every (sysid, compid) and choose its covariance source,
``propagate`` brings a state to decision time, ``forecast`` learns from each vehicle's recent
covariances (and its GPS receiver's figure) how its uncertainty is changing and what to expect
in dt. All of it is pure: time is injected as ``now_s``
(monotonic seconds), nothing here opens a socket or reads a clock.
"""
