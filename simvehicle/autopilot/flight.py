"""The flying side of the autopilot: one simulated multicopter stepped on a fixed grid.

Every step (``physics_rate_hz``): the commander's timers run (failsafes, auto-disarm); the
mode's behaviour (offboard follower or navigator) gives an NED velocity + yaw-rate command,
limited by the PX4 parameters; it is rotated into body FRD by the current yaw and given to
:class:`simvehicle.physics.BatchedMulticopter`, which answers with the vehicle's motion and
any collision. In the air the command is first reduced by the estimate's velocity error
b (:mod:`simvehicle.autopilot.estimate`): PX4's velocity controller tracks its estimated
velocity, so the true vehicle flies setpoint - b. Then landing, takeoff and crashes are
detected:

* On the ground (z = 0) an armed vehicle stays put until its command climbs (like PX4,
  which keeps the motors at idle until a climb setpoint); it counts as taken off once it
  is 5 cm up. In the air it touches down when it is within 1 cm of the floor and not
  commanded to climb.
* A collision (physics ``collided``) is a crash when SIM_COLLIDE = 1: the vehicle is put on
  the floor at the contact point (moved CRASH_REST_GAP_M clear of the surface, so it can
  be armed again and fly on), disarmed, and the crash counted. With SIM_COLLIDE = 0 it is
  stopped there, moved CONTACT_REST_GAP_M clear of the surface, and flies on.
* Walkers (``people``, :class:`simvehicle.world.people.ScenePeople`) walk on the same
  clock, whether or not the vehicle flies. A vehicle in the air that touches one collides
  as with a wall (a crash with SIM_COLLIDE = 1; counted, with a STATUSTEXT saying whose
  fault it was, either way); the walker walks on.
* A disarmed vehicle in the air (forced disarm, Disarm/Terminate failsafe) falls freely;
  hitting the floor faster than 1 m/s counts as a crash.

Battery (PX4 SITL's simulated battery): while armed it drains from 100 % at 100 % per
SIM_BAT_DRAIN seconds down to SIM_BAT_MIN_PCT; disarmed it is full again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from simvehicle.autopilot.commander import Commander
from simvehicle.autopilot.control import Limits, ned_to_body
from simvehicle.autopilot.estimate import EstimateErrorConfig, VelocityBias
from simvehicle.autopilot.geo import FlatEarth
from simvehicle.autopilot.mission_nav import MissionParams, MissionRunner
from simvehicle.autopilot.modes import FlightMode
from simvehicle.autopilot.navigator import Navigator, NavParams
from simvehicle.autopilot.offboard import Gains, OffboardFollower, OffboardSignal, Setpoint
from simvehicle.autopilot.params import ParamStore
from simvehicle.disturbance import DisturbanceConfig
from simvehicle.physics import BatchedMulticopter, DynamicsConfig
from simvehicle.world.people import ScenePeople
from simvehicle.world.scenario import Scenario

LIFTOFF_M = 0.05
"""Height (m) above the floor at which an armed vehicle counts as taken off."""
TOUCHDOWN_M = 0.01
"""Height (m) below which a vehicle not commanded to climb counts as landed."""
CLIMB_CMD_M_S = 0.05
"""An upward command faster than this (m/s) lifts a landed vehicle off."""
BRAKE_FRACTION = 0.5
"""Share of the vehicle's acceleration limit the position/yaw braking profiles plan with."""
GRAVITY_M_S2 = 9.80665
CRASH_REST_GAP_M = 0.05
"""A crashed vehicle lies this far clear of the surface it hit (m)."""
CONTACT_REST_GAP_M = 0.01
"""With SIM_COLLIDE = 0 a vehicle that touches a surface is stopped this far clear of it (m),
so that a command away from the surface moves it again (the physics counts a vehicle that
starts a step inside the radius band as colliding at once, which would pin it)."""


@dataclass
class FlightCounters:
    """What happened to the vehicle (read-only for callers)."""

    collisions: int = 0
    person_collisions: int = 0
    steps: int = 0


class Flight:
    """Physics, mode behaviours and the vehicle-side state of one autopilot."""

    def __init__(
        self,
        scenario: Scenario,
        params: ParamStore,
        commander: Commander,
        *,
        dynamics: DynamicsConfig,
        disturbance: DisturbanceConfig,
        rng: np.random.Generator,
        start_ne_m: tuple[float, float],
        start_yaw_rad: float,
        estimate: EstimateErrorConfig | None = None,
        estimate_rng: np.random.Generator | None = None,
        geo: FlatEarth | None = None,
        people_per_400m2: float = 0.0,
        people_seed: int = 0,
    ) -> None:
        self.params = params
        self.geo = geo or FlatEarth(47.397742, 8.545594, 488.0)
        """Local NED <-> global conversion (mission items, reposition targets)."""
        self.mission = MissionRunner()
        self.mission_events: list[tuple[str, int]] = []
        """("reached" | "current" | "finished", seq) since the core last took them."""
        self._reposition: tuple | None = None
        self.commander = commander
        self.dynamics = dynamics
        self.disturbance = disturbance
        self.rng = rng
        self.nav = Navigator()
        self.follower = OffboardFollower()
        self.signal = OffboardSignal()
        self.setpoint: Setpoint | None = None
        self.command_ned = (0.0, 0.0, 0.0, 0.0)
        self.battery_frac = 1.0
        self.frozen = False
        self.counters = FlightCounters()
        self.bias = VelocityBias(estimate or EstimateErrorConfig.preset("off"),
                                 estimate_rng or np.random.default_rng(0))
        """The estimate's velocity error (NED m/s), stepped with the physics."""
        self.takeoff_alt_override_m: float | None = None
        self._nav_serial = -1
        self._hold_after_takeoff: tuple[float, float, float] | None = None
        self._limits_cache: tuple | None = None
        self._contact_cache: tuple | None = None
        self.scenario = scenario
        self.physics = self._make_physics(scenario)
        problem = self.check_point(start_ne_m[0], start_ne_m[1])
        if problem:
            raise ValueError(f"start position {start_ne_m}: {problem}")
        self.physics.reset(0, np.array([start_ne_m[0], start_ne_m[1], 0.0]), start_yaw_rad)
        self._people_density = float(people_per_400m2)
        self._people_seed = int(people_seed) + 7817  # its own draws: the rest stay as they were
        self.people = self._make_people(scenario, start_ne_m)
        self.home_ned = (float(start_ne_m[0]), float(start_ne_m[1]), 0.0)
        self.home_time_s = 0.0
        """When home was last set (HOME_POSITION.time_usec, as PX4)."""

    def set_home(self, t_s: float) -> None:
        """Home = the current position (PX4 sets it when arming)."""
        self.home_ned = self.pos
        self.home_time_s = float(t_s)

    # ------------------------------------------------------------------ setup
    def _make_physics(self, scenario: Scenario) -> BatchedMulticopter:
        # The autopilot applies the PX4 speed limits (parameters); the physics' own setpoint
        # clipping is opened up to the parameters' maxima so the parameters decide.
        dyn = replace(
            self.dynamics,
            vel_max_xy_m_s=max(self.dynamics.vel_max_xy_m_s, self.params.spec("MPC_XY_VEL_MAX").maximum),
            vel_max_up_m_s=max(self.dynamics.vel_max_up_m_s, self.params.spec("MPC_Z_VEL_MAX_UP").maximum),
            vel_max_down_m_s=max(self.dynamics.vel_max_down_m_s, self.params.spec("MPC_Z_VEL_MAX_DN").maximum),
            yaw_rate_max_rad_s=max(self.dynamics.yaw_rate_max_rad_s,
                                   math.radians(self.params.spec("MC_YAWRATE_MAX").maximum)),
        )
        return BatchedMulticopter(
            1, scenario.geometry, vehicle_radius_m=scenario.vehicle_radius_m, config=dyn,
            disturbance=self.disturbance, rng=self.rng,
        )

    def _make_people(self, scenario: Scenario, avoid_ne_m) -> ScenePeople | None:
        if not (self._people_density > 0 or scenario.people):
            return None
        return ScenePeople(scenario, self._people_density or scenario.people_per_400m2,
                           self._people_seed, np.asarray(avoid_ne_m, dtype=np.float64))

    def set_scenario(self, scenario: Scenario) -> None:
        """Swap the room (and its walkers); the vehicle keeps its pose if it fits there,
        else it is put on the floor at the room's first candidate point."""
        old = self.physics.state.copy()
        self.scenario = scenario
        self.physics = self._make_physics(scenario)
        self.people = self._make_people(scenario, old.pos_ned_m[0, :2])
        n, e, d = (float(v) for v in old.pos_ned_m[0])
        if self.check_point(n, e):
            n, e = (float(v) for v in scenario.points_ne_m[0])
            d = 0.0
        self.physics.reset(0, np.array([n, e, d]), float(old.yaw_rad[0]))

    def _person_contact(self, before_ne: np.ndarray, after_ne: np.ndarray,
                        people_before: np.ndarray, dt_s: float) -> bool:
        """A new contact with a walker this step: counted, and said in a STATUSTEXT (whose
        fault it was: the vehicle's, or a walker's that it could not get away from)."""
        new, by_person = self.people.contact(before_ne, after_ne, people_before, dt_s,
                                             self.scenario.vehicle_radius_m)
        if not new:
            return False
        self.counters.person_collisions += 1
        n, e = (float(v) for v in after_ne)
        # STATUSTEXT holds 50 characters: "walker's fault" = it could not get away; the
        # vehicle's = it flew into the person or stood in its way with room to move
        why = "walker's fault" if by_person else "vehicle's fault"
        self.commander.sink.text(mavlink2.MAV_SEVERITY_CRITICAL,
                                 f"Person hit N {n:.1f} E {e:.1f}: {why}")
        return True

    def check_point(self, north_m: float, east_m: float) -> str:
        """Why the vehicle cannot stand at (north, east) ('' when it can)."""
        s = self.scenario
        if not (0.0 <= north_m <= s.size_n_m and 0.0 <= east_m <= s.size_e_m):
            return (f"({north_m:g}, {east_m:g}) is outside the room [0, {s.size_n_m:g}] x "
                    f"[0, {s.size_e_m:g}] m")
        clearance = float(s.geometry.clearance(np.array([[north_m, east_m]]))[0])
        if clearance < s.vehicle_radius_m:
            return (f"({north_m:g}, {east_m:g}) is {clearance:.2f} m from a wall or obstacle, "
                    f"closer than the vehicle radius {s.vehicle_radius_m:g} m")
        return ""

    def _clear_of_contact(self, n: float, e: float, gap_m: float) -> tuple[float, float]:
        """Where a vehicle that touched a surface comes to rest: the contact point (n, e)
        (m, NED) moved straight away from the surface until ``gap_m`` is left beyond the
        vehicle radius (CRASH_REST_GAP_M after a crash, so it can be armed and fly on as
        after a crash in PX4 SITL; CONTACT_REST_GAP_M when it only stopped), or the contact
        point if no such spot is within 1 m."""
        geo = self.scenario.geometry
        need = self.scenario.vehicle_radius_m + gap_m
        h = 0.01
        grad = np.array([
            geo.clearance([[n + h, e]])[0] - geo.clearance([[n - h, e]])[0],
            geo.clearance([[n, e + h]])[0] - geo.clearance([[n, e - h]])[0]])
        norm = float(np.hypot(*grad))
        if norm < 1e-9:
            return n, e
        step_m = min(0.01, 0.5 * gap_m)
        step = grad / norm * step_m
        pn, pe = n, e
        for _ in range(int(math.ceil(1.0 / step_m))):  # up to 1 m
            if geo.clearance([[pn, pe]])[0] >= need:
                return float(pn), float(pe)
            pn, pe = pn + step[0], pe + step[1]
        return n, e

    def invalidate_params(self) -> None:
        self._limits_cache = None

    # ------------------------------------------------------------------ state views
    @property
    def pos(self) -> tuple[float, float, float]:
        p = self.physics.state.pos_ned_m[0]
        return float(p[0]), float(p[1]), float(p[2])

    @property
    def vel(self) -> tuple[float, float, float]:
        v = self.physics.state.vel_ned_m_s[0]
        return float(v[0]), float(v[1]), float(v[2])

    @property
    def est_vel(self) -> tuple[float, float, float]:
        """The velocity the autopilot believes (true + the estimate's error)."""
        v = self.physics.state.vel_ned_m_s[0]
        b = self.bias.value
        return float(v[0]) + b[0], float(v[1]) + b[1], float(v[2]) + b[2]

    @property
    def yaw(self) -> float:
        return float(self.physics.state.yaw_rad[0])

    @property
    def idle(self) -> bool:
        """Disarmed on the floor and no walkers: nothing moves, steps may be skipped."""
        return not self.commander.armed and self.commander.landed and self.people is None

    @property
    def in_contact(self) -> bool:
        """Touching a wall or obstacle (e.g. where it crashed)."""
        p = self.physics.state.pos_ned_m[0]
        key = (float(p[0]), float(p[1]), id(self.scenario))
        if self._contact_cache is None or self._contact_cache[0] != key:
            clearance = self.scenario.geometry.clearance(p[None, :2])[0]
            self._contact_cache = (key, bool(clearance < self.scenario.vehicle_radius_m))
        return self._contact_cache[1]

    @property
    def descending(self) -> bool:
        return self.commander.armed and self.nav.is_descending(self.commander.mode)

    def offboard_fresh(self, t_s: float) -> bool:
        return self.signal.fresh(t_s, self.params.get("COM_OF_LOSS_T"))

    def prearm_failures(self, t_s: float) -> list[str]:
        """Failed pre-arm checks in the current mode (PX4 health report wording)."""
        failures = []
        mode = self.commander.mode
        if mode.prevents_arming:
            failures.append("Mode not suitable for arming")
        if mode is FlightMode.OFFBOARD and not self.offboard_fresh(t_s):
            failures.append("No offboard signal")
        if mode is FlightMode.AUTO_MISSION and not self.mission.valid:
            failures.append("No valid mission")
        if self.in_contact:
            failures.append(
                "vehicle touches a wall or obstacle (crashed): place it elsewhere with sim "
                "control MAV_CMD_USER_1 or restart the simulator"
            )
        return failures

    def accept_setpoint(self, sp: Setpoint, t_s: float) -> None:
        self.setpoint = sp
        self.signal.feed(t_s)

    # ------------------------------------------------------------------ parameters
    def _limits(self) -> tuple[Limits, Gains, NavParams]:
        if self._limits_cache is None:
            p = self.params.get
            rate_max = math.radians(p("MC_YAWRATE_MAX"))
            limits = Limits(p("MPC_XY_VEL_MAX"), p("MPC_Z_VEL_MAX_UP"), p("MPC_Z_VEL_MAX_DN"),
                            rate_max)
            # Braking decelerations: half of what the vehicle can do (it answers with a lag).
            dyn = self.dynamics
            brake_xy = BRAKE_FRACTION * min(p("MPC_ACC_HOR"), dyn.acc_max_xy_m_s2)
            brake_z = BRAKE_FRACTION * dyn.acc_max_z_m_s2
            brake_yaw = BRAKE_FRACTION * dyn.yaw_acc_max_rad_s2
            gains = Gains(p("MPC_XY_P"), p("MPC_Z_P"), p("MC_YAW_P"), brake_xy, brake_z,
                          brake_yaw)
            nav = NavParams(
                xy_p=gains.xy, z_p=gains.z, yaw_p=gains.yaw,
                cruise_m_s=min(p("MPC_XY_CRUISE"), p("MPC_XY_VEL_MAX")),
                acc_hor_m_s2=p("MPC_ACC_HOR"),
                up_m_s=p("MPC_Z_VEL_MAX_UP"), down_m_s=p("MPC_Z_VEL_MAX_DN"),
                takeoff_speed_m_s=min(p("MPC_TKO_SPEED"), p("MPC_Z_VEL_MAX_UP")),
                land_speed_m_s=min(p("MPC_LAND_SPEED"), p("MPC_Z_VEL_MAX_DN")),
                yaw_rate_auto_rad_s=min(math.radians(p("MPC_YAWRAUTO_MAX")), rate_max),
                brake_xy_m_s2=brake_xy, brake_z_m_s2=brake_z, brake_yaw_rad_s2=brake_yaw,
                xy_max_m_s=p("MPC_XY_VEL_MAX"),
            )
            self._limits_cache = (limits, gains, nav)
        return self._limits_cache

    def _mission_params(self) -> MissionParams:
        p = self.params.get
        return MissionParams(p("NAV_ACC_RAD"), p("NAV_MC_ALT_RAD"), math.radians(p("MIS_YAW_ERR")),
                             p("MIS_TAKEOFF_ALT"))

    # ------------------------------------------------------------------ stepping
    def step(self, t_s: float, dt_s: float) -> None:
        """Advance the vehicle from t_s - dt_s to t_s."""
        if self.frozen:
            return
        self.counters.steps += 1
        people_before = None
        if self.people is not None:
            people_before = self.people.crowd.pos_ne_m.copy()
            self.people.step(dt_s)
        c = self.commander
        p = self.params.get
        c.update(t_s, self.offboard_fresh(t_s), int(p("COM_OBL_RC_ACT")),
                 p("COM_DISARM_LAND"), p("COM_DISARM_PRFLT"))
        self.bias.step(dt_s, not c.landed)
        self._battery(dt_s)
        if c.mode_serial != self._nav_serial:
            self._enter_mode()
        if self._reposition is not None and c.mode is FlightMode.AUTO_LOITER and c.armed:
            target, yaw, speed = self._reposition
            self.nav.reposition(target, self.pos, yaw, speed)
        self._reposition = None
        if c.armed and c.mode is FlightMode.AUTO_MISSION:
            rtl = self.mission.step(self.nav, self.pos, self.yaw, c.landed, t_s, self.geo,
                                    self.home_ned, self._mission_params())
            self.collect_mission_events()
            if rtl:
                c.set_mode(FlightMode.AUTO_RTL, t_s, False)
                c.sink.text(mavlink2.MAV_SEVERITY_INFO, "Returning to launch")
        if not c.armed:
            self.command_ned = (0.0, 0.0, 0.0, 0.0)
            if not c.landed:
                self._fall(t_s, dt_s)
            return
        cmd = self._mode_command(dt_s)
        self.command_ned = cmd
        vn, ve, vd, rate = cmd
        if c.landed and vd >= -CLIMB_CMD_M_S:
            return  # idle on the floor
        bn, be, bd = self.bias.value  # (0, 0, 0) on the ground and with the error off
        fwd, right = ned_to_body(self.yaw, vn - bn, ve - be)
        before_ne = np.array(self.pos[:2])
        result = self.physics.step(np.array([[fwd, right, vd - bd, rate]]), dt_s)
        n, e, d = self.pos
        if people_before is not None and not c.landed and not bool(result.collided[0]) \
                and self._person_contact(before_ne, np.array([n, e]), people_before, dt_s):
            self.counters.collisions += 1
            if int(p("SIM_COLLIDE")) == 1:
                self.physics.reset(0, np.array([n, e, 0.0]), self.yaw)
                self.bias.reset()
                c.on_crash(t_s, (n, e))
                return
        if bool(result.collided[0]):
            self.counters.collisions += 1
            if int(p("SIM_COLLIDE")) == 1:
                rn, re_ = self._clear_of_contact(n, e, CRASH_REST_GAP_M)
                self.physics.reset(0, np.array([rn, re_, 0.0]), self.yaw)
                self.bias.reset()
                c.on_crash(t_s, (n, e))
                return
            # Stopped at the contact point (velocity already zero): a step clear of it.
            rn, re_ = self._clear_of_contact(n, e, CONTACT_REST_GAP_M)
            self.physics.state.pos_ned_m[0, :2] = (rn, re_)
            n, e = rn, re_
        if c.landed:
            if d < -LIFTOFF_M:
                c.on_takeoff(t_s)
        elif d >= -TOUCHDOWN_M and vd >= 0.0:
            self.physics.reset(0, np.array([n, e, 0.0]), self.yaw)
            c.on_touchdown(t_s)
            return
        if c.mode is FlightMode.AUTO_TAKEOFF and self.nav.takeoff_reached(self.pos):
            self._hold_after_takeoff = self.nav.target_ned
            c.on_takeoff_complete(t_s)

    def _enter_mode(self) -> None:
        c = self.commander
        self._nav_serial = c.mode_serial
        _, _, nav = self._limits()
        alt = self.takeoff_alt_override_m
        if alt is None:
            alt = self.params.get("MIS_TAKEOFF_ALT")
        self.takeoff_alt_override_m = None
        hold = self._hold_after_takeoff if c.mode is FlightMode.AUTO_LOITER else None
        self._hold_after_takeoff = None
        self.nav.enter(c.mode, self.pos, self.est_vel, self.yaw, nav,
                       home_ne=(self.home_ned[0], self.home_ned[1]), takeoff_alt_m=alt,
                       hold_target=hold, rtl_alt_m=self.params.get("RTL_RETURN_ALT"),
                       home_down_m=self.home_ned[2])
        if c.mode is FlightMode.AUTO_MISSION:
            self.mission.enter(c.landed)
            self.collect_mission_events()
        self.follower = OffboardFollower()

    def collect_mission_events(self) -> None:
        """Move the runner's events to ``mission_events`` (for the core's messages) and the
        event log, in the order they happened."""
        for kind, seq in self.mission.drain():
            self.mission_events.append((kind, seq))
            if kind == "reached":
                self.commander.sink.event(f"mission item {seq} reached")
            elif kind == "finished":
                self.commander.sink.event("mission finished")

    def reposition(self, target_ned: tuple[float, float, float], yaw_rad: float | None,
                   speed_m_s: float | None) -> None:
        """DO_REPOSITION: Hold flies to ``target_ned`` (local NED m) from the next step, if
        the vehicle is armed and in Hold then (PX4's navigator ignores it otherwise)."""
        self._reposition = (target_ned, yaw_rad, speed_m_s)

    def _mode_command(self, dt_s: float) -> tuple[float, float, float, float]:
        mode = self.commander.mode
        limits, gains, nav = self._limits()
        if mode is FlightMode.OFFBOARD:
            if self.setpoint is None:
                return 0.0, 0.0, 0.0, 0.0
            return self.follower.command(self.setpoint, self.pos, self.yaw, gains, limits)
        if mode is FlightMode.TERMINATION:
            return 0.0, 0.0, 0.0, 0.0
        return self.nav.command(mode, self.pos, self.yaw, nav, dt_s)

    def _fall(self, t_s: float, dt_s: float) -> None:
        """Unpowered: free fall straight down until the floor."""
        s = self.physics.state
        vz = float(s.vel_ned_m_s[0, 2]) + GRAVITY_M_S2 * dt_s
        z = float(s.pos_ned_m[0, 2]) + vz * dt_s
        s.vel_ned_m_s[0, :2] = 0.0
        s.acc_ned_m_s2[0, :] = 0.0
        s.yaw_rate_rad_s[0] = 0.0
        if z >= 0.0:
            n, e, _ = self.pos
            self.physics.reset(0, np.array([n, e, 0.0]), self.yaw)
            self.commander.on_fall_impact(t_s, vz)
            return
        s.pos_ned_m[0, 2] = z
        s.vel_ned_m_s[0, 2] = vz

    def _battery(self, dt_s: float) -> None:
        if not self.commander.armed:
            self.battery_frac = 1.0
            return
        floor = self.params.get("SIM_BAT_MIN_PCT") / 100.0
        drained = self.battery_frac - dt_s / self.params.get("SIM_BAT_DRAIN")
        self.battery_frac = max(min(self.battery_frac, max(drained, floor)), 0.0)

    # ------------------------------------------------------------------ sim control
    def place(self, north_m: float, east_m: float, yaw_rad: float | None, hovering: bool,
              altitude_m: float | None, t_s: float) -> str:
        """Put the vehicle at (north, east) landed/disarmed or hovering/armed (sim control)."""
        problem = self.check_point(north_m, east_m)
        if problem:
            return problem
        yaw = self.yaw if yaw_rad is None else float(yaw_rad)
        c = self.commander
        if hovering:
            alt = self.scenario.altitude_m if altitude_m is None else float(altitude_m)
            self.physics.reset(0, np.array([north_m, east_m, -alt]), yaw)
            keep_offboard = c.user_mode is FlightMode.OFFBOARD and self.offboard_fresh(t_s)
            mode = FlightMode.OFFBOARD if keep_offboard else FlightMode.AUTO_LOITER
            c.reset_flight(armed=True, landed=False, mode=mode, now_s=t_s)
        else:
            self.physics.reset(0, np.array([north_m, east_m, 0.0]), yaw)
            mode = c.mode_after_disarm
            if mode is FlightMode.TERMINATION:
                mode = FlightMode.AUTO_LOITER
            c.reset_flight(armed=False, landed=True, mode=mode, now_s=t_s)
        self.home_ned = (float(north_m), float(east_m), 0.0)
        self.home_time_s = float(t_s)
        self.bias.reset()
        self._nav_serial = -1
        state = "hovering" if hovering else "landed"
        c.sink.event(f"placed at N {north_m:.2f} m E {east_m:.2f} m ({state})")
        return ""
