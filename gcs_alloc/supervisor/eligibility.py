"""Which vehicles take part in a decision, and as what: one rule for the daemon and for replay.

A vehicle takes part when the registry has a position for it in the local frame, no other
vehicle claims its system id, and its fix is not stale; it enters the allocation propagated to
the decision time, covariance included. The supervisor adds its own conditions on top (the
startup read is done, no hold); replay (``gcs_alloc.replay.pipeline``) re-derives the logged
inputs with exactly these functions, so its tests guard the daemon's code.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping

import numpy as np
from numpy.typing import NDArray

from gcs_alloc.alloc.turning import course_enu_rad, enu_heading_rad
from gcs_alloc.errors import InputError
from gcs_alloc.supervisor.engine import VehicleInput
from gcs_alloc.telemetry.propagate import PropagationConfig, fix_age_s, propagate
from gcs_alloc.telemetry.registry import Motion, VehicleRegistry
from gcs_alloc.telemetry.state import VehicleKey, VehicleState

__all__ = ["eligible_inputs", "mean_of", "positioned", "positioned_motion",
           "travel_heading_rad", "vehicle_input"]


def positioned_motion(registry: VehicleRegistry, key: VehicleKey, now_s: float,
                      propagation: PropagationConfig) -> Motion | None:
    """:func:`positioned`'s verdict on ``key`` without building its state (the supervisor asks
    it of every vehicle at every tick, and most states change between two ticks): its motion
    if it may be allocated on, None otherwise."""
    motion = registry.motion(key)  # None exactly when the state is
    if motion is None or motion.position_enu_m is None \
            or registry.conflict(key.sysid, now_s) is not None:
        return None
    if fix_age_s(key, motion.time_s, now_s) > propagation.staleness_timeout_s:
        return None  # stale
    return motion


def positioned(registry: VehicleRegistry, key: VehicleKey, now_s: float,
               propagation: PropagationConfig) -> VehicleState | None:
    """``key``'s state if it may be allocated on: a local position, no system-id conflict, a
    fix that is not stale. None otherwise."""
    if positioned_motion(registry, key, now_s, propagation) is None:
        return None
    return registry.state(key, now_s)


def mean_of(key: VehicleKey, motion: Motion, now_s: float) -> NDArray[np.float64]:
    """``propagate.mean_at`` of ``key``'s state (the same numbers), from its motion."""
    if motion.position_enu_m is None:
        raise InputError(f"vehicle {key}: no local ENU position (the registry has no frame)")
    out: NDArray[np.float64] = (motion.position_enu_m
                                + motion.velocity_enu_m_s * fix_age_s(key, motion.time_s, now_s))
    return out


def vehicle_input(state: VehicleState, now_s: float, propagation: PropagationConfig,
                  speeds_m_s: Mapping[int, float]) -> VehicleInput:
    """The allocation's view of ``state``: propagated to ``now_s``, covariance included."""
    p = propagate(state, now_s, propagation)
    return VehicleInput(sysid=state.key.sysid, mean_enu_m=np.array(p.position_enu_m),
                        cov_enu_m2=np.array(p.cov_enu_m2), covariance_source=p.cov_source.value,
                        speed_m_s=speeds_m_s.get(state.key.sysid),
                        heading_rad=travel_heading_rad(state))


def travel_heading_rad(state: VehicleState) -> float | None:
    """Where ``state``'s vehicle is going, ENU radians counter-clockwise from east: its course
    over ground when it moves (>= 1 m/s: a fixed-wing's path starts along it, whatever the
    wind does to its nose), else its heading (a plane on the ground points where it will
    take off), else None."""
    course = course_enu_rad(state.velocity_enu_m_s, frame="enu")
    if course is not None:
        return course
    if state.heading_deg is None:
        return None
    return float(enu_heading_rad(state.heading_deg))


def eligible_inputs(registry: VehicleRegistry, now_s: float, *, fleet: Iterable[int] | None,
                    propagation: PropagationConfig, speeds_m_s: Mapping[int, float],
                    admitted: Callable[[int], bool] = lambda sysid: True) -> list[VehicleInput]:
    """Every vehicle of ``fleet`` (None: all heard) that is :func:`positioned` and
    ``admitted``, as :func:`vehicle_input` at ``now_s``, in system-id order."""
    members = None if fleet is None else frozenset(fleet)
    out = []
    for key in registry.keys():  # noqa: SIM118 - VehicleRegistry is no dict: keys() sorts
        if members is not None and key.sysid not in members:
            continue
        state = positioned(registry, key, now_s, propagation)
        if state is not None and admitted(key.sysid):
            out.append(vehicle_input(state, now_s, propagation, speeds_m_s))
    return out
