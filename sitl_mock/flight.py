"""Kinematics and flight logic of one mock multicopter, sans-I/O, in simulated seconds.

The vehicle is a point mass that flies straight legs at its cruise speed (climb and descent rates
bound the vertical component), holds, lands and disarms. :class:`Autopilot` owns the *truth*
(local ENU of the fleet home, metres) and the modes; it reads the stored mission from the
:class:`~sitl_mock.mission.MissionServer` and tells it the current item. It never sees messages:
the vehicle core turns MAVLink commands into calls here and :class:`FlightEvent` values into
MISSION_CURRENT / MISSION_ITEM_REACHED. Time advances only through :meth:`Autopilot.advance`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from .config import VehicleConfig
from .constants import Airframe, Flavour, FlightMode
from .geo import LocalFrame
from .mavlink_vocab import MavCmd, MavFrame, MavResult, MavVtolState, MissionState
from .mission import MissionItem, MissionServer

Vec3 = tuple[float, float, float]

_MAX_STEPS_PER_ITEM_START = 1000  # bounds DO_JUMP loops without a NAV item
# A QuadPlane's landing (ArduPlane defaults Q_LAND_FINAL_ALT 6 m, Q_LAND_SPEED 50 cm/s; SITL:
# "Land final started" then "SIM Hit ground at 0.49-0.51 m/s" 12 s later).
_QLAND_FINAL_ALT_M = 6.0
_QLAND_FINAL_SPEED_M_S = 0.5
_VTOL_STATE_MC, _VTOL_STATE_FW = int(MavVtolState.MC), int(MavVtolState.FW)
# A QuadPlane leaving forward flight brakes along its course before it hovers. SITL: QLAND at
# 25.6 m/s stopped 84 m on (3.7 m/s2); into VTOL flight at 26-27 m/s ("VTOL Overshoot") it ran
# 127 m past its task (2.6 m/s2; back on it 39.5 s after the waypoint), or 165 m on its course
# 190 m short of it (2.1 m/s2).
_QLAND_DECEL_M_S2 = 3.7
_VTOL_DECEL_M_S2 = 2.4


@dataclass(frozen=True, slots=True, kw_only=True)
class ItemReached:
    seq: int


@dataclass(frozen=True, slots=True, kw_only=True)
class CurrentChanged:
    seq: int


@dataclass(frozen=True, slots=True, kw_only=True)
class Landed:
    pass


@dataclass(frozen=True, slots=True, kw_only=True)
class AutoDisarmed:
    """Armed on the ground without taking off for ``disarm_delay_s``: it disarmed itself."""


FlightEvent = ItemReached | CurrentChanged | Landed | AutoDisarmed


@dataclass(slots=True)
class _Leg:
    target: Vec3
    radius_m: float
    rate_m_s: float | None = None  # its vertical rate (None: the climb or descent rate)


@dataclass(slots=True)
class _Goal:
    """Legs to fly, then a hold (None: forever), then what to do next."""

    legs: deque[_Leg]
    hold_s: float | None = 0.0
    seq: int | None = None  # mission item this goal flies, if any
    then: str = "next"  # "next" (mission), "hold", "land", "loiter_mode"
    reached_sent: bool = False
    lands: bool = False
    extra: dict[str, int] = field(default_factory=dict)
    target: Vec3 | None = None  # the mission item's place this goal flies to or holds at
    vtol: bool = False  # a QuadPlane flies it on its lift motors (take-off, landing)


class Autopilot:
    """Truth state and flight modes of one vehicle (see the module docstring)."""

    def __init__(self, cfg: VehicleConfig, *, frame: LocalFrame, mission: MissionServer) -> None:
        self.cfg = cfg
        self.flavour = cfg.flavour
        self.frame = frame
        self.mission = mission
        self.pos_enu_m: list[float] = list(cfg.start_enu_m)
        self.vel_enu_m_s: Vec3 = (0.0, 0.0, 0.0)
        self.heading_deg = 0.0
        self.home_enu_m: Vec3 = (cfg.start_enu_m[0], cfg.start_enu_m[1], cfg.start_enu_m[2])
        self.armed = False
        self.mode = FlightMode.STABILIZE if cfg.flavour is Flavour.ARDUPILOT else FlightMode.LOITER
        self.mission_state = MissionState.NO_MISSION
        self.speed_m_s = cfg.cruise_speed_m_s
        self.flight_time_s = 0.0
        self.distance_m = 0.0  # horizontal, while armed: what the battery pays beside the time
        self._goal: _Goal | None = None
        self._jumps_left: dict[int, int] = {}
        self._events: deque[FlightEvent] = deque()
        self._ground_idle_s = 0.0
        self.airframe = cfg.airframe
        self._leg_from: Vec3 | None = None  # a plane's leg: where it began (its finish line)
        # A QuadPlane: in VTOL flight by a DO_VTOL_TRANSITION (ArduPlane's auto_state.vtol_mode,
        # cleared by entering AUTO: ModeAuto::_enter); in forward flight, at what speed.
        self.vtol_mode = False
        self.forward = False
        self._forward_speed_m_s = 0.0

    # ------------------------------------------------------------------ state

    @property
    def landed(self) -> bool:
        return self.pos_enu_m[2] <= self.home_enu_m[2] + 1e-6

    @property
    def alt_rel_m(self) -> float:
        return self.pos_enu_m[2] - self.home_enu_m[2]

    @property
    def active(self) -> bool:
        """True while something moves (the core then updates the flight more often)."""
        return self.armed and (self._goal is not None or not self.landed
                               or self.airframe is Airframe.PLANE)

    @property
    def hovering(self) -> bool:
        """A QuadPlane on its lift motors now (False for every other airframe)."""
        if self.airframe is not Airframe.VTOL:
            return False
        goal = self._goal
        return (self.landed or self.vtol_mode or self.mode is FlightMode.LAND
                or (goal is not None and goal.vtol))

    @property
    def mission_target_enu_m(self) -> Vec3 | None:
        """Where its mission flies it now (the waypoint or loiter item it flies to or holds at,
        in AUTO), or None: what a test watches to see two vehicles sent to one place."""
        goal = self._goal
        if not self.armed or self.mode is not FlightMode.AUTO or goal is None:
            return None
        return goal.target

    def next_event(self) -> FlightEvent | None:
        return self._events.popleft() if self._events else None

    def first_item_seq(self) -> int:
        return 1 if self.flavour is Flavour.ARDUPILOT else 0

    # ------------------------------------------------------------------ commands

    def arm(self, *, booting: bool) -> MavResult:
        """Arm (the vehicle core decides about pre-arm checks and the modes that may not arm,
        per firmware; ``booting`` refuses)."""
        if self.armed:
            return MavResult.ACCEPTED
        if booting:
            return MavResult.TEMPORARILY_REJECTED
        self.armed = True
        self._ground_idle_s = 0.0
        self._enter_mode(self.mode)
        return MavResult.ACCEPTED

    def disarm(self, *, force: bool) -> MavResult:
        if not self.armed:
            return MavResult.ACCEPTED
        if not self.landed and not force:
            return MavResult.FAILED  # not landed
        self.armed = False
        self._goal = None
        self.vel_enu_m_s = (0.0, 0.0, 0.0)
        if not self.landed:  # forced in the air: it falls; the mock puts it on the ground
            self.pos_enu_m[2] = self.home_enu_m[2]
            self._events.append(Landed())
        return MavResult.ACCEPTED

    def set_mode(self, mode: FlightMode) -> MavResult:
        if mode is FlightMode.TAKEOFF and self.flavour is Flavour.ARDUPILOT:
            return MavResult.UNSUPPORTED
        if mode is FlightMode.AUTO and self.mode is not FlightMode.AUTO:
            self.vtol_mode = False  # ModeAuto::_enter (Q_ENABLE 1)
        self.mode = mode
        self._enter_mode(mode)
        return MavResult.ACCEPTED

    def takeoff(self, alt_rel_m: float) -> MavResult:
        if not self.armed:
            return MavResult.FAILED
        if self.flavour is Flavour.ARDUPILOT and self.mode is not FlightMode.GUIDED:
            return MavResult.FAILED  # ArduCopter takes off in GUIDED only
        alt = alt_rel_m if alt_rel_m > 0 else 2.5
        if self.flavour is Flavour.PX4:
            self.mode = FlightMode.TAKEOFF
        self._goal = _Goal(legs=deque([_Leg(self._here_at(self.home_enu_m[2] + alt), 0.0)]),
                           hold_s=None, then="hold")
        return MavResult.ACCEPTED

    def start_mission(self, first_seq: int | None) -> MavResult:
        if self.mission.stored_count <= self.first_item_seq():
            return MavResult.FAILED  # no mission
        seq = self.first_item_seq() if first_seq is None or first_seq <= 0 else first_seq
        if seq >= self.mission.stored_count:
            return MavResult.DENIED
        if (self.flavour is Flavour.ARDUPILOT and self.armed and self.landed
                and self.airframe is Airframe.COPTER
                and self.mission.stored_item(seq).command != MavCmd.NAV_TAKEOFF):
            return MavResult.FAILED  # "Auto: Missing Takeoff Cmd"
        if self.mode is not FlightMode.AUTO:
            self.vtol_mode = False  # ModeAuto::_enter (Q_ENABLE 1)
        self.mode = FlightMode.AUTO
        self.mission.set_current(seq)
        self._jumps_left.clear()
        self._enter_mode(FlightMode.AUTO)
        return MavResult.ACCEPTED

    def on_mission_changed(self) -> None:
        """A new mission was stored (or cleared).

        ArduCopter flying its mission keeps the nav command it has loaded: an upload during AUTO
        only rewrites storage (``AP_Mission::replace_cmd`` writes storage, ``update`` reloads
        nothing), so it flies on to the old item's place and takes the *next* item from the new
        mission when that one is done — unless the GCS sets the current item
        (``set_current_cmd`` reloads it). PX4's navigator takes the new mission at once.
        """
        self._jumps_left.clear()
        if (self.flavour is Flavour.ARDUPILOT and self.armed and self.mode is FlightMode.AUTO
                and self.mission_state is MissionState.ACTIVE and self._goal is not None
                and self._goal.seq is not None
                and self.mission.stored_count > self.first_item_seq()):
            return
        if self.mission.stored_count <= self.first_item_seq():
            self.mission_state = MissionState.NO_MISSION
        else:
            self.mission_state = MissionState.NOT_STARTED
        if self.mode is FlightMode.AUTO:
            self._enter_mode(FlightMode.AUTO)

    def on_current_set(self, seq: int) -> None:
        """The GCS moved the current item (MISSION_SET_CURRENT)."""
        if self.mode is FlightMode.AUTO and self.mission_state is MissionState.ACTIVE:
            self._start_item(seq)

    # ------------------------------------------------------------------ time

    def advance(self, dt_s: float) -> None:
        """Advance the truth by ``dt_s`` simulated seconds."""
        if dt_s <= 0:
            return
        if self.armed:
            self.flight_time_s += dt_s
        if self.airframe is Airframe.PLANE:
            self._advance_plane(dt_s)
            return
        if self.airframe is Airframe.VTOL:
            self._advance_vtol(dt_s)
            return
        delay = self.cfg.disarm_delay_s
        if self.armed and self.landed and self._goal is None and delay > 0 \
                and self.airframe is not Airframe.ROVER:  # a rover is at work on the ground
            # Copter::auto_disarm_check / PX4 COM_DISARM_PRFLT: on the ground, not taking off.
            self._ground_idle_s += dt_s
            if self._ground_idle_s >= delay:
                self.disarm(force=False)
                self._events.append(AutoDisarmed())
                return
        else:
            self._ground_idle_s = 0.0
        self._advance_point(dt_s, self.speed_m_s)

    def _advance_point(self, dt_s: float, speed_m_s: float) -> None:
        """A multicopter's flight (or a QuadPlane's on its lift motors): straight legs at
        ``speed_m_s``, the climb and descent rates bounding the vertical part, then the hold."""
        guard = 0
        while dt_s > 1e-12 and guard < 10000:
            guard += 1
            if self.airframe is Airframe.VTOL and not self.hovering:
                return  # a QuadPlane's next item is flown forward: not by this step
            goal = self._goal
            if goal is None or not self.armed:
                self.vel_enu_m_s = (0.0, 0.0, 0.0)
                return
            if goal.legs:
                leg = goal.legs[0]
                dx = [leg.target[i] - self.pos_enu_m[i] for i in range(3)]
                dist = math.sqrt(dx[0] ** 2 + dx[1] ** 2 + dx[2] ** 2)
                if dist <= leg.radius_m + 1e-9:
                    goal.legs.popleft()
                    if not goal.legs:
                        self._arrived(goal)
                    continue
                dh = math.hypot(dx[0], dx[1])
                speed = math.inf
                if dh > 1e-9:
                    speed = speed_m_s * dist / dh
                rate = self.cfg.climb_rate_m_s if dx[2] > 0 else self.cfg.descent_rate_m_s
                if leg.rate_m_s is not None:
                    rate = leg.rate_m_s
                if abs(dx[2]) > 1e-9:
                    speed = min(speed, rate * dist / abs(dx[2]))
                unit = [d / dist for d in dx]
                need_s = (dist - leg.radius_m) / speed
                step_s = min(dt_s, need_s)
                for i in range(3):
                    self.pos_enu_m[i] += unit[i] * speed * step_s
                self.distance_m += math.hypot(unit[0], unit[1]) * speed * step_s
                self.vel_enu_m_s = (unit[0] * speed, unit[1] * speed, unit[2] * speed)
                if dh > 1e-9:
                    self.heading_deg = math.degrees(math.atan2(dx[0], dx[1])) % 360.0
                dt_s -= step_s
                if step_s >= need_s:
                    goal.legs.popleft()
                    if not goal.legs:
                        self._arrived(goal)
                continue
            # Holding.
            self.vel_enu_m_s = (0.0, 0.0, 0.0)
            if goal.hold_s is None:
                return
            used = min(dt_s, goal.hold_s)
            goal.hold_s -= used
            dt_s -= used
            if goal.hold_s <= 1e-12:
                self._hold_done(goal)

    # ------------------------------------------------------------------ a plane's flight

    def _advance_plane(self, dt_s: float) -> None:
        """A fixed-wing aircraft: in the air it always flies at ``speed_m_s``, its heading
        turning at most ``speed_m_s / turn_radius_m`` rad/s toward where it goes; it reaches a
        waypoint within its radius or on passing the line through it square to its leg
        (ArduPlane's ``verify_nav_wp``: the finish line); it holds by circling (clockwise,
        ArduPlane's default) at the hold's radius. Stepped at 0.1 s."""
        while dt_s > 1e-12:
            step = min(0.1, dt_s)
            dt_s -= step
            if not self.armed:
                self.vel_enu_m_s = (0.0, 0.0, 0.0)
                return
            self._plane_step(step)

    def _advance_vtol(self, dt_s: float) -> None:
        """ArduPlane's QuadPlane: on its lift motors (:attr:`hovering`: a VTOL take-off or
        landing, VTOL flight after a DO_VTOL_TRANSITION, QLAND) it flies as a multicopter at
        ``vtol_speed_m_s``; otherwise as a plane, after a transition in which its speed grows
        from ``vtol_speed_m_s`` to ``cruise_speed_m_s`` over ``transition_s``. Stepped at
        0.1 s."""
        while dt_s > 1e-12:
            step = min(0.1, dt_s)
            dt_s -= step
            if not self.armed:
                self.vel_enu_m_s = (0.0, 0.0, 0.0)
                self.forward = False
                return
            goal = self._goal
            if goal is not None and goal.legs and goal.hold_s is not None and goal.extra.get(
                    "timer_on_start"):
                # ArduPlane's VTOL loiter timer, started on the point, runs through the
                # overshoot of its braking
                goal.hold_s = max(0.0, goal.hold_s - step)
                if goal.hold_s <= 1e-12:
                    goal.legs.clear()
                    self._arrived(goal)
                    continue
            if self.hovering:
                if self.forward and self._forward_speed_m_s > self.cfg.vtol_speed_m_s:
                    # out of forward flight: it slows down on its course
                    self._brake(step, _QLAND_DECEL_M_S2 if self.mode is FlightMode.LAND
                                else _VTOL_DECEL_M_S2)
                    continue
                self.forward = False
                self._leg_from = None
                self._advance_point(step, self.cfg.vtol_speed_m_s)
                continue
            if not self.forward:
                self.forward = True
                self._forward_speed_m_s = self.cfg.vtol_speed_m_s
            cruise = self.speed_m_s
            if self._forward_speed_m_s < cruise:
                gain = (cruise - self.cfg.vtol_speed_m_s) / max(self.cfg.transition_s, 1e-3)
                self._forward_speed_m_s = min(cruise, self._forward_speed_m_s + gain * step)
            self._plane_step(step, self._forward_speed_m_s)

    def _brake(self, h: float, decel_m_s2: float) -> None:
        v = max(self.cfg.vtol_speed_m_s, self._forward_speed_m_s - decel_m_s2 * h)
        mean = 0.5 * (v + self._forward_speed_m_s)
        psi = math.radians(self.heading_deg)
        self.pos_enu_m[0] += mean * math.sin(psi) * h
        self.pos_enu_m[1] += mean * math.cos(psi) * h
        self.distance_m += mean * h
        self._forward_speed_m_s = v
        self.vel_enu_m_s = (v * math.sin(psi), v * math.cos(psi), 0.0)

    def _stop_point(self) -> tuple[float, float]:
        """Where a QuadPlane in forward flight comes to hover if it brakes now."""
        if not self.forward:
            return self.pos_enu_m[0], self.pos_enu_m[1]
        v, low = self._forward_speed_m_s, self.cfg.vtol_speed_m_s
        run = max(0.0, v * v - low * low) / (2 * _QLAND_DECEL_M_S2)
        psi = math.radians(self.heading_deg)
        return self.pos_enu_m[0] + run * math.sin(psi), self.pos_enu_m[1] + run * math.cos(psi)

    def _plane_step(self, h: float, speed_m_s: float | None = None) -> None:
        goal = self._goal
        if goal is None:
            if self.landed:  # armed on the ground with nothing to fly: throttle held back
                self.vel_enu_m_s = (0.0, 0.0, 0.0)
                return
            goal = self._goal = _Goal(legs=deque(), hold_s=None, then="hold")
        x, y, z = self.pos_enu_m
        psi = math.radians(self.heading_deg)
        want_z = z
        if goal.legs:
            leg = goal.legs[0]
            tgt = leg.target
            if self._leg_from is None:
                self._leg_from = (x, y, z)
            start = self._leg_from
            dx, dy = tgt[0] - x, tgt[1] - y
            if math.hypot(tgt[0] - start[0], tgt[1] - start[1]) < 1.0:  # climb straight on
                desired = psi
                done = abs(tgt[2] - z) <= 0.5
            else:
                desired = math.atan2(dx, dy)
                fx, fy = tgt[0] - start[0], tgt[1] - start[1]
                done = math.hypot(dx, dy) <= max(leg.radius_m, 1.0) or dx * fx + dy * fy <= 0.0
            if done:
                goal.legs.popleft()
                self._leg_from = None
                if not goal.legs:
                    self._arrived(goal)
                return
            want_z = tgt[2]
        else:
            if goal.target is None:
                goal.target = (x, y, z)
            cx, cy, want_z = goal.target
            radius = float(goal.extra.get("radius_m", 0)) or self.cfg.loiter_radius_m
            d = math.hypot(x - cx, y - cy)
            theta = math.atan2(x - cx, y - cy)  # bearing of the aircraft from the centre
            inward = max(-1.0, min(1.0, (d - radius) / radius))
            desired = theta + math.pi / 2 + inward * math.pi / 2  # clockwise, onto the circle
            if goal.hold_s is not None:
                goal.hold_s -= h
                if goal.hold_s <= 1e-12:
                    self._hold_done(goal)
        turn = (desired - psi + math.pi) % (2 * math.pi) - math.pi
        v = self.speed_m_s if speed_m_s is None else speed_m_s
        most = v / self.cfg.turn_radius_m * h
        psi += max(-most, min(most, turn))
        rate = self.cfg.climb_rate_m_s if want_z > z else self.cfg.descent_rate_m_s
        vz = max(-rate, min(rate, (want_z - z) / h))
        self.pos_enu_m[0] += v * math.sin(psi) * h
        self.pos_enu_m[1] += v * math.cos(psi) * h
        self.pos_enu_m[2] = max(self.home_enu_m[2], z + vz * h)
        self.distance_m += v * h
        self.vel_enu_m_s = (v * math.sin(psi), v * math.cos(psi), vz)
        self.heading_deg = math.degrees(psi) % 360.0

    # ------------------------------------------------------------------ internals

    def _here_at(self, up_m: float) -> Vec3:
        return (self.pos_enu_m[0], self.pos_enu_m[1], up_m)

    def _enter_mode(self, mode: FlightMode) -> None:
        if not self.armed:
            self._goal = None
            return
        if mode is FlightMode.AUTO:
            if self.mission.stored_count <= self.first_item_seq():
                self._hold_here()
                return
            seq = self.mission.current_seq
            seq = max(seq, self.first_item_seq())
            self._start_item(seq)
        elif mode is FlightMode.RTL:
            self._goal = self._rtl_goal(seq=None)
        elif mode is FlightMode.LAND and self.airframe is Airframe.VTOL:
            # QLAND: down where it stops, on the lift motors (from forward flight it brakes
            # first: SITL landed 84 m on along its course)
            e, n = self._stop_point()
            self._goal = _Goal(legs=self._vtol_landing(e, n), lands=True, then="hold",
                               vtol=True)
        elif mode is FlightMode.LAND:
            self._goal = _Goal(legs=deque([_Leg(self._here_at(self.home_enu_m[2]), 0.0)]),
                               lands=True, then="hold")
        elif mode is FlightMode.TAKEOFF:
            self._goal = _Goal(legs=deque([_Leg(self._here_at(self.home_enu_m[2] + 2.5), 0.0)]),
                               hold_s=None, then="hold")
        elif self.landed:
            self._goal = None
        else:
            self._hold_here()

    def _hold_here(self) -> None:
        self._goal = None if self.landed else _Goal(legs=deque(), hold_s=None, then="hold")

    def _vtol_landing(self, east_m: float, north_m: float) -> deque[_Leg]:
        """A QuadPlane's landing at (east, north): over it at its altitude, down at the
        descent rate to Q_LAND_FINAL_ALT, then at Q_LAND_SPEED."""
        ground = self.home_enu_m[2]
        legs = deque([_Leg((east_m, north_m, self.pos_enu_m[2]), 0.5)])
        if self.pos_enu_m[2] > ground + _QLAND_FINAL_ALT_M:
            legs.append(_Leg((east_m, north_m, ground + _QLAND_FINAL_ALT_M), 0.0))
        legs.append(_Leg((east_m, north_m, ground), 0.0, rate_m_s=_QLAND_FINAL_SPEED_M_S))
        return legs

    def _rtl_goal(self, seq: int | None) -> _Goal:
        home = self.home_enu_m
        then = "next" if seq is not None else "hold"
        if self.airframe is Airframe.ROVER:  # Rover's RTL: drive home and stop there
            return _Goal(legs=deque([_Leg(home, self.cfg.acceptance_radius_m)]), hold_s=None,
                         seq=seq, then=then, target=home)
        climb_to = max(self.pos_enu_m[2], home[2] + self.cfg.rtl_alt_m)
        if self.airframe.is_arduplane:  # ArduPlane's RTL circles home at its altitude
            over = (home[0], home[1], climb_to)
            return _Goal(legs=deque([_Leg(over, self.cfg.loiter_radius_m)]), hold_s=None,
                         seq=seq, then=then, target=over,
                         extra={"radius_m": round(self.cfg.loiter_radius_m)})
        legs = deque([
            _Leg(self._here_at(climb_to), 0.0),
            _Leg((home[0], home[1], climb_to), 0.0),
            _Leg(home, 0.0),
        ])
        return _Goal(legs=legs, lands=True, seq=seq, then="next" if seq is not None else "hold")

    def _item_target(self, item: MissionItem) -> Vec3:
        if item.is_global and (item.x_int != 0 or item.y_int != 0):
            e, n, _ = self.frame.to_enu(item.lat_deg, item.lon_deg, self.frame.origin.alt_msl_m)
        else:
            e, n = self.pos_enu_m[0], self.pos_enu_m[1]
        if self.airframe is Airframe.ROVER:
            up = self.home_enu_m[2]  # on the ground, whatever the item's altitude
        elif item.frame in (MavFrame.GLOBAL, MavFrame.GLOBAL_INT):
            up = item.z - self.frame.origin.alt_msl_m
        else:
            up = self.home_enu_m[2] + item.z
        return (e, n, up)

    def _start_item(self, seq: int) -> None:
        """Make item ``seq`` current, stepping over non-NAV items."""
        for _ in range(_MAX_STEPS_PER_ITEM_START):
            if seq >= self.mission.stored_count:
                self._mission_complete()
                return
            self.mission.set_current(seq)
            self._events.append(CurrentChanged(seq=seq))
            self.mission_state = MissionState.ACTIVE
            item = self.mission.stored_item(seq)
            cmd = item.command
            if cmd == MavCmd.DO_CHANGE_SPEED:
                if item.param2 > 0:
                    self.speed_m_s = item.param2
                seq += 1
                continue
            if cmd == MavCmd.DO_JUMP:
                left = self._jumps_left.setdefault(seq, int(item.param2))
                if left != 0 and 0 <= int(item.param1) < self.mission.stored_count:
                    if left > 0:
                        self._jumps_left[seq] = left - 1
                    seq = int(item.param1)
                else:
                    seq += 1
                continue
            if cmd in (MavCmd.NAV_DELAY, MavCmd.CONDITION_DELAY):
                self._goal = _Goal(legs=deque(), hold_s=max(0.0, item.param1), seq=seq)
                return
            if cmd == MavCmd.DO_VTOL_TRANSITION and self.airframe is Airframe.VTOL:
                # QuadPlane::handle_do_vtol_transition: MC -> VTOL flight, FW -> forward
                if int(item.param1) in (_VTOL_STATE_MC, _VTOL_STATE_FW):
                    self.vtol_mode = int(item.param1) == _VTOL_STATE_MC
                # It completes in the loop that completed the item before it, and ArduPilot
                # sends one MISSION_ITEM_REACHED per loop, of the last item done
                # (GCS::send_mission_item_reached_message): SITL said 3, never 2.
                self._drop_reached_just_sent()
                self._events.append(ItemReached(seq=seq))
                seq += 1
                continue
            if cmd == MavCmd.NAV_TAKEOFF or (cmd == MavCmd.NAV_VTOL_TAKEOFF
                                             and self.airframe is Airframe.VTOL):
                # (a QuadPlane takes a NAV_TAKEOFF as a VTOL take-off: QuadPlane::is_vtol_takeoff)
                up = self._item_target(item)[2]
                legs = deque([_Leg(self._here_at(up), 0.0)]) if up > self.pos_enu_m[2] else deque()
                self._goal = _Goal(legs=legs, seq=seq, vtol=self.airframe is Airframe.VTOL)
                return
            if cmd in (MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_TIME,
                       MavCmd.NAV_LOITER_UNLIM, MavCmd.NAV_LOITER_TURNS):
                radius = item.param2 if (cmd == MavCmd.NAV_WAYPOINT and item.param2 > 0) \
                    else self.cfg.acceptance_radius_m
                hold: float | None = max(0.0, item.param1)
                if cmd == MavCmd.NAV_LOITER_UNLIM:
                    hold = None
                elif cmd == MavCmd.NAV_LOITER_TURNS:
                    r = abs(item.param3) or self.cfg.acceptance_radius_m
                    hold = max(0.0, item.param1) * 2 * math.pi * r / self.speed_m_s
                extra: dict[str, int] = {}
                if hold is None or hold > 0:
                    radius = 0.0  # it holds *at* the point; a pass-through uses the radius
                    if self.airframe is Airframe.PLANE or (
                            self.airframe is Airframe.VTOL and not self.vtol_mode):
                        # a plane holds on a circle round it; so does a QuadPlane in forward
                        # flight (SITL: LOITER_TIME circled ~71 m off its task)
                        given = abs(item.param3) if cmd == MavCmd.NAV_LOITER_UNLIM else 0.0
                        radius = given if given > 1.0 else self.cfg.loiter_radius_m
                        extra["radius_m"] = round(radius)
                target = self._item_target(item)
                if self.airframe is Airframe.VTOL and self.vtol_mode and hold is not None \
                        and cmd == MavCmd.NAV_LOITER_TIME and math.dist(
                            self.pos_enu_m[:2], target[:2]) < 3.0:
                    # ArduPlane's timer starts when within 3 m of the point (VTOL flight:
                    # reached_loiter_target): at once when it starts on the waypoint just
                    # passed, before its braking overshoot; else on arrival
                    extra["timer_on_start"] = 1
                self._goal = _Goal(legs=deque([_Leg(target, radius)]), hold_s=hold, seq=seq,
                                   target=target, extra=extra)
                return
            if self.airframe is Airframe.VTOL and cmd in (MavCmd.NAV_LAND, MavCmd.NAV_VTOL_LAND):
                # QuadPlane::is_vtol_land: both land vertically at the item's place
                e, n, _ = self._item_target(item)
                self._goal = _Goal(legs=self._vtol_landing(e, n), seq=seq, lands=True, vtol=True)
                return
            if cmd == MavCmd.NAV_LAND:
                e, n, _ = self._item_target(item)
                legs = deque([_Leg((e, n, self.pos_enu_m[2]), 0.5), _Leg((e, n, self.home_enu_m[2]), 0.0)])
                self._goal = _Goal(legs=legs, seq=seq, lands=True)
                return
            if cmd == MavCmd.NAV_RETURN_TO_LAUNCH:
                self._goal = self._rtl_goal(seq=seq)
                return
            seq += 1  # other DO_/CONDITION_ items: accepted, nothing to fly
        self._mission_complete()

    def _drop_reached_just_sent(self) -> None:
        """Forget the ItemReached queued just before (only CurrentChanged after it)."""
        for k in range(len(self._events) - 1, -1, -1):
            event = self._events[k]
            if isinstance(event, ItemReached):
                del self._events[k]
                return
            if not isinstance(event, CurrentChanged):
                return

    def _arrived(self, goal: _Goal) -> None:
        if goal.lands:
            self.pos_enu_m[2] = self.home_enu_m[2]
            self.vel_enu_m_s = (0.0, 0.0, 0.0)
        # ArduPlane and Rover say an item is reached when it is done (verify_command_callback),
        # so a hold is reached when its time is up, an unlimited one never (ArduCopter and PX4:
        # on arrival; Rover SITL: "MISSION_ITEM_REACHED 1 only after the hold").
        holds_on = goal.hold_s is None or goal.hold_s > 0
        # A QuadPlane's landing disarms before it is verified done: no MISSION_ITEM_REACHED
        # (SITL: none for the NAV_VTOL_LAND, "Land complete", "Throttle disarmed").
        vtol_landed = goal.lands and self.airframe is Airframe.VTOL
        if goal.seq is not None and not goal.reached_sent and not vtol_landed and not (
                self.airframe is not Airframe.COPTER and self.flavour is Flavour.ARDUPILOT
                and holds_on):
            goal.reached_sent = True
            self._events.append(ItemReached(seq=goal.seq))
        if goal.lands:
            self.armed = False  # both autopilots disarm after landing
            self._goal = None
            self._events.append(Landed())
            if goal.seq is not None:
                self._mission_complete()
            return
        if goal.then == "hold" and self.mode is FlightMode.TAKEOFF:
            self.mode = FlightMode.LOITER  # PX4 holds after a takeoff
        if goal.hold_s is not None and goal.hold_s <= 0:
            self._hold_done(goal)

    def _hold_done(self, goal: _Goal) -> None:
        if goal.seq is not None and not goal.reached_sent:
            goal.reached_sent = True
            self._events.append(ItemReached(seq=goal.seq))
        if goal.then == "next" and goal.seq is not None:
            self._start_item(goal.seq + 1)
        else:
            self._hold_here()

    def _mission_complete(self) -> None:
        self.mission_state = MissionState.COMPLETE
        if self.flavour is Flavour.PX4 and self.mode is FlightMode.AUTO:
            self.mode = FlightMode.LOITER  # PX4 switches to Hold at the end of a mission
        if self.armed:
            self._hold_here()
        else:
            self._goal = None
