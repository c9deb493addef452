"""The decision loop (the dissertation's Fig. 5.9): map, plan, stream, check, replan.

Three concurrent jobs on the event loop, none blocking another, and one thread:
- decisions: at the setpoint rate, publish what the vehicle follows (the trajectory, the
  trajectory held, or a hold point) and watch for the mission's end and for failsafes; the
  setpoint stream's thread samples it at "now" (position, velocity feed-forward, yaw
  along the path) at a fixed rate of vehicle time (`companion.setpoint_stream`);
- mapping: each depth frame goes into the voxel map in a worker thread (a newer frame
  replaces one still waiting), then the trajectory ahead, within the replanning horizon,
  is checked against the occupied voxels;
- planning: when the trajectory ahead is blocked (or at the start), plan from where the
  vehicle will be shortly to the goal, in a worker thread under a time limit, and splice
  the new trajectory in at the vehicle's current speed.
Unknown space counts as free, as in the dissertation; obstacles are learnt on the way.
"""

from __future__ import annotations

import asyncio
import dataclasses
import gc
import math
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from companion import gap_look, guard, landing, lane_look
from companion.blind_sweep import Camera, blind_climb_mask, blind_cells, blind_zone_cost, seen_clear
from companion.clearance_push import push_clear
from companion.drift import DriftConfig, EstimateDrift, MapFrameLink
from companion.outlier_process import OutlierFilterProcess
from companion.planning import (MOVER_HALF_HEIGHT_M, mover_lane_cost, nearest_free, problem_from_grid,
                                unseen_climb_cost, with_moving_obstacles)
from companion.sensor_link import SensorLink, VehicleClock
from companion.setpoint_stream import YAW_LOOKAHEAD_S, Reference, SetpointStream
from companion.tracking import Movers, ObstacleTracker, evasion_targets
from companion.tracking_error import MOVING_ABOVE_M_S, SetpointCorrector, TrackingMonitor, VelocityBiasEstimator
from companion.vehicle_link import VehicleLink, yaw_towards_deg
from mapping import OCCUPIED, UNKNOWN, Intrinsics, OccupancyGrid, VoxelMap, inflate, look_at
from mapping.clearance_cache import ClearanceCache, compile_kernels
from mapping.connectivity import joined, nearest_free_cell, widest_joined
from mapping.raster import cell_window, free_at_radii, free_levels, unseen_shadows
from mapping.sensor_wire import DepthFrame
from mapping.stamp_kernels import grow_across
from planners import PlanningError, create
from planners.postprocess import blend_start
from planners.trajectory import Trajectory, splice, time_parametrise


PLAN_LEAD_S = 0.3  # vehicle seconds a plan may take: it starts where the vehicle will be then
MAX_PLAN_LEAD_S = 1.5  # ... at most, when plans are slow (`Flight._plan_lead_s`)
LEAD_SPARE_M = 0.3  # a splice point leaves room to stop this far short of the blockage that asked for it
# Flying into unseen space: the stopping distance plus this latency and spare must lie in
# space the camera has seen.
RUNWAY_LATENCY_S = 0.2
RUNWAY_SPARE_M = 0.1


def runway_needed_m(speed_m_s: float, accel_m_s2: float) -> float:
    """Distance to stop from `speed_m_s`: braking, plus the latency run, plus a spare."""
    return speed_m_s ** 2 / (2 * accel_m_s2) + speed_m_s * RUNWAY_LATENCY_S + RUNWAY_SPARE_M


def runway_speed_m_s(seen_m: float, accel_m_s2: float) -> float:
    """The fastest speed whose `runway_needed_m` fits in `seen_m` (its inverse; 0 if none)."""
    a, lat = accel_m_s2, RUNWAY_LATENCY_S
    return a * (math.sqrt(lat ** 2 + 2 * max(seen_m - RUNWAY_SPARE_M, 0.0) / a) - lat)


TRAIL_FRAMES_LATE = 10  # map frames after a detection that may still show the mover there
SEEN_FRAMES_KEPT = 45  # 3 s at 15 Hz
# After plans kept failing or the vehicle made no progress though a route exists: a metre
# through unexplored space costs this much more than one through space seen free.
UNKNOWN_COST_PER_M = 1.0
# A plan is made again for cells its body would pass unseen when it found at least this
# many new ones (a 0.3 m cube): fewer are costed in later
# plans only (slivers of 4-20 cells at the stopping distance made a third of the
# re-plans in indoor-unstructured-3d on Trilha's SITL, and changed little)
BLIND_REPLAN_CELLS = 27
# Plans in a row made again for blind cells; then the next waits for an event. Three were
# tried on PX4 SIH: chains of 900-2,000 cells each that did not settle, and the replan
# rate bound then held the vehicle 15 s (indoor-unstructured-3d, A*: cruise ratio 1.65).
BLIND_FOLLOW_UPS = 1
# The body's sweep that must have been looked at: the robot radius plus PX4's measured
# overshoot of a turn (0.13-0.22 m, `docs/results/flights-px4-shelf-ffd9bca`); the plan
# then keeps its whole margin from what is found.
BLIND_SWEEP_MARGIN_M = 0.15
BLIND_FRAMES = 15  # the last second of frames counts as having looked (`companion.blind_sweep.blind_cells`)
BLIND_COST_RAMP_M = 0.1  # the blind zone's cost grows over this depth from its edge
# Blind cells this near a plan's start are obstacles to it, not a cost (`Flight._near_blind_cells`):
# beyond the planning radius at its widest (robot 0.3 + tracking margin 0.5), where the cost
# leaves them out so as to keep the start free.
BLIND_NEAR_M = 1.0
# Within this (horizontally) of a plan's start, its body's top may not climb into space that
# no one has seen (`Flight._blind_climb`): the camera sees 0.45 m above the body from 0.8 m
# on, so this leaves it a climb of about 14 degrees to what it sees from where it is.
BLIND_CLIMB_NEAR_M = 1.5
# Of the frames kept (SEEN_FRAMES_KEPT, 3 s), every fifth counts as having looked: a climb's
# top is seen from 0.8 m back and more, so one second of frames (at 1 m/s) missed most of it.
BLIND_CLIMB_FRAME_STRIDE = 5
JOIN_BRAKED_M = 0.05  # a late plan that passes this close to where braking stopped the setpoint goes on from there


def _from_braked(braked_at: np.ndarray, path: np.ndarray, within_m: float = 1.5) -> np.ndarray:
    """`path` (from the splice point) begun where braking left the setpoint: from its point
    nearest `braked_at` among its first `within_m`, when that is within `JOIN_BRAKED_M` (a
    plan that goes on the same way need not turn back to where it starts), else back to
    its start over the stretch the setpoint has just come along."""
    if np.linalg.norm(braked_at - path[0]) <= 0.02:
        return path
    run = 0.0
    for i in range(len(path) - 1):
        a, b = path[i], path[i + 1]
        ab = b - a
        length = float(np.linalg.norm(ab))
        u = float(np.clip((braked_at - a) @ ab / max(length * length, 1e-12), 0.0, 1.0))
        if float(np.linalg.norm(a + u * ab - braked_at)) <= JOIN_BRAKED_M:
            return np.vstack([braked_at, path[i + 1:]])
        run += length
        if run > within_m:
            break
    return np.vstack([braked_at, path])


def _try_text(attempt: tuple[float, bool, bool], shadows_on: bool) -> str:
    """A rung of the margin ladder (tracking margin, unseen shadows, en-route room), for events."""
    margin_m, shadowed, en_route = attempt
    if not shadows_on:
        return f"a {margin_m:.2f} m tracking margin"
    less = "" if en_route else " and the area's sides at their least room" if shadowed else \
        ", the area's sides at their least room and unseen space beside obstacles as free"
    return f"a {margin_m:.2f} m tracking margin{less}"


def margin_ladder(margin_m: float, least_m: float, shadows_on: bool) -> list[tuple[float, bool, bool]]:
    """The rungs a plan tries, in order, as (tracking margin, unseen shadows, en-route room
    from the area's sides): the measured margin, halfway down and the least one with both;
    then, with shadows on, the least margin without the room, and last without the shadows."""
    margins = [margin_m] + ([round((margin_m + least_m) / 2, 3), least_m] if margin_m > least_m else [])
    return [(m, shadows_on, shadows_on) for m in margins] + \
        ([(least_m, True, False), (least_m, False, False)] if shadows_on else [])


def _start_step_m(swept) -> float:
    """How far a plan whose start inflation covers may step to a free cell (farther off a mover's sweep)."""
    return 1.5 if len(swept) else 1.0


SNAP_START_CELLS = 10  # a start whose own cell inflation covers may step this many cells to a free one
GAP_LOOK_FLIGHT_S = 60.0  # a look's viewpoint not reached by then is given up (vehicle s)
PUSH_EXTRA_M = 0.2  # paths are pushed this much beyond the tracking margin from walls, where there is room
HOLD_PUSH_MAX_M = 0.5  # the most a hold moves out from what is mapped near it (`Flight._roomy_hold`)
NEAR_OBSTACLE_SPEED_SHARE = 0.3  # the slowest share of the cruise speed near obstacles (`_near_obstacle_speed_cap`)
OFFBOARD_LEFT_S = 1.0  # out of the OFFBOARD the companion held for this long (wall s): the mission ends
GUARD_SAME_POINT_M = 0.05  # a guard hold this near the vehicle holds it where it is ...
GUARD_STEADY_M = 0.15  # ... which is skipped while it keeps this beyond its radius ...
GUARD_CLOSING_M = 0.05  # ... and its course comes less than this nearer anything (`Flight._hold_is_useless`)
MOVER_OCCLUDED_M = 0.3  # a return this much nearer than a mover's near side hides it (`_mover_in_view`)
EVASION_KEPT_S = 5.0  # a side-step out of a mover's way keeps to the side last taken for this long (`_evasion_order`)
HOLD_THREAT_LOOKAHEAD_S = 4.0  # a hold point a mover is predicted to reach within this is left (`_step_aside`)
GUARD_LEAST_TRIP_M = 0.05  # the guard's trip margin beyond the robot radius, however tight the plan
# The floor and ceiling move in by at most this share of the area's height (`Flight._height_band_m`);
# a band this wide (or as wide as it may be) is logged, once until the ground is seen again.
HEIGHT_BAND_SHARE = 0.2
HEIGHT_BAND_REPORT_M = 0.5
LANDING_SPEED_M_S = 0.5  # across to the landing spot and down to the hand-over height
LANDING_SETTLE_S = 5.0  # at most this long past the descent's end for the vehicle to come within ...
LANDING_REACHED_M = 0.3  # ... this of its end
LANDING_SLOW_BELOW_M = 0.8  # below this height over the floor the descent slows ...
LANDING_LAST_SPEED_M_S = 0.3  # ... to this (the referee's touchdown pace is at most 0.5 m/s)
TOUCHDOWN_BELOW_M = 1.0  # the touchdown gives up once its setpoint is this far below the floor (an estimate) ...
TOUCHDOWN_SETTLE_S = 3.0  # ... and the land detector has this long past its end to say "on the ground";
TOUCHDOWN_STILL_S = 1.5  # ... or the vehicle has come no lower for this long (vehicle s) while asked down ...
TOUCHDOWN_STILL_M = 0.05  # ... by more than this, though asked ...
TOUCHDOWN_ASKED_M = 0.4  # ... at least this far below where it is
TOUCHDOWN_UNDER_FLOOR_M = 0.2  # ... or it is this far under the floor by the map: on the ground, whatever the estimate says
STUCK_MOVE_M = 0.2  # moving less than this counts as no progress (see `Flight._watch_progress`)
# The camera is mounted level, but the body pitches as it accelerates (1.5 m/s^2: 9 deg):
# climbs this much shallower than the camera's vertical half-field count as seen in time.
VIEW_PITCH_MARGIN_DEG = 5.0


@dataclass
class FlightConfig:
    bounds_min: tuple[float, float, float]
    bounds_max: tuple[float, float, float]
    planner: str = "astar"
    replanner: str = "astar"
    speed_m_s: float = 1.0
    accel_m_s2: float = 1.5  # along the path; PX4's MPC_ACC_HOR default is 3
    lateral_accel_m_s2: float = 1.5  # in turns: a 1 m/s cruise keeps its speed on a 0.7 m radius
    robot_radius_m: float = 0.3
    # Kept beyond the robot radius when planning and checking: the vehicle tracks its
    # trajectory within a few centimetres, and a path on the inflated boundary grazed a
    # wall once in 30 real-time flights (2 mm).
    tracking_margin_m: float = 0.1
    # ... the least margin: the margin planned with follows the vehicle's measured distance
    # from its setpoints (p95 over the last 20 s, `TrackingMonitor`) up to this. PX4 SIH holds
    # a fixed setpoint only within 0.5-0.6 m (p95), Trilha's ideal SITL within centimetres.
    max_tracking_margin_m: float = 0.5
    # Unseen cells this close (along each axis) to a mapped obstacle count as occupied when
    # planning (`mapping.raster.unseen_shadows`): a forward camera sees an obstacle's near
    # face, and the part beside or behind it that the vehicle passes may not be seen at all.
    # Measured on PX4: a box's far corner, never in view, hit by a vehicle 0.27 m off its
    # setpoint while the nearest mapped voxel was 0.54 m away. A plan that finds no route
    # this way is tried once more without it, at the least margin. 0 turns it off; a flight
    # with a prior map has none (the prior is taken as the whole of what is there).
    unseen_shadow_m: float = 0.3
    # Per metre, the extra cost of a robot centre within the planning radius of an unknown
    # cell that an earlier plan's body (the robot radius plus 0.15 m) would have passed before
    # the camera looked at it (`companion.blind_sweep`): above its field of view under a
    # ledge, beside it round a turn. Measured on PX4: a shelf never in view, 0.09-0.20 m
    # beyond the radius from the setpoints, hit in 2 of 9 flights. Applied with the unseen
    # shadows; 0 turns it off.
    blind_sweep_cost_per_m: float = 2.0
    # The outer loop on the vehicle's error (`SetpointCorrector`): 0 and 0 send the trajectory as it is.
    tracking_correction_gain: float = 1.5
    tracking_correction_integral_gain: float = 0.6  # 1/s, bounded at 0.3 m (`SetpointCorrector`)
    # Take the drift of the autopilot's position estimate beyond its velocity estimate off
    # the velocity feed-forward (`VelocityBiasEstimator`; PX4 SIH: 0.2 m/s std, slow).
    velocity_bias_feed_forward: bool = True
    # The guard (`companion.guard`): where the vehicle is and will be `guard_lookahead_s` on
    # at its velocity comes within the robot radius plus this of a mapped obstacle (less
    # where the plan kept a smaller margin: 0.1 m inside it, at least 0.05): hold pushed
    # away from it, and replan. `guard = false` turns it off.
    guard: bool = True
    # Lay every other depth frame onto the ground and correct the autopilot's wandering height
    # estimate by what that finds (`companion.drift`, `DriftConfig.axes = "z"`): the map, the
    # plans and the vehicle then share one height, the ground's. (Following x and y on the
    # map as well slipped 0.84 m on a thin scene, forest-3d on PX4, and replayed over PX4's
    # estimate errors it made the horizontal wander worse: it is not done.)
    align_frames: bool = True
    # Across (x-y), with `align_frames`: "none" (the default) never, "auto" lays frames onto
    # recent keyframes once the ground has shown the estimate wandering in height (PX4 SIH's
    # does; an exact one never does), "keyframes" from the start; see
    # `companion.drift.DriftConfig.horizontal` for what each measured. With keyframes the
    # area's sides and the waypoints move with the correction (`Flight._area_m`).
    horizontal_correction: str = "none"
    # Kept from the operating area's sides and ceiling beyond the planning margin: they are
    # known only through the position estimate (`within_area_margin`).
    area_margin_m: float = 0.3
    # More kept from the sides by plans that can afford it (the rungs with
    # unseen shadows), away from the waypoints and the start: the estimate's error across,
    # which the tracking margin does not hold (`en_route_insets`). At least this much; as
    # much as `area_room_accuracy_share` of the horizontal accuracy the autopilot reports
    # (GPS_RAW_INT h_acc), up to `area_room_en_route_max_m` (`Flight._en_route_room_m`).
    # Off (0) by default. PX4 SIH reports 0.9 m, and its estimate stood 0.62 m off across when
    # a plan that kept 0.5 m put the truth through the north side mid-route
    # (indoor-unstructured-3d, astar, seed 2, at 563c204). But more room squeezed that world's
    # routes: the margin ladder then gave up obstacle margin to keep it. With the whole 0.9 m
    # (738bf66), 7/10 clean, replans 21-24 a flight (mean per planner) against 16-18, and
    # cruise-time ratios 1.38-1.47 against 1.24-1.29. With 0.7 m (da24043), 5 of the first 8
    # were clean: a column, a block's top and a hanging block hit at smaller obstacle margins,
    # and no side was touched mid-route.
    area_room_en_route_m: float = 0.5
    area_room_accuracy_share: float = 0.0
    area_room_en_route_max_m: float = 1.0
    # The ground's height, onto which the height is corrected (`align_frames`); None: the
    # area's floor, or the take-off spot where the vehicle stood clearly below that floor
    # (a mission whose floor is a minimum height, `ground_height_m`).
    ground_z_m: float | None = None
    # 0.25: voxel boxes near an edge seen at a grazing angle lie up to ~0.2 m off the surface
    # (measured: the guard saw 0.38 m where the referee's clearance from the centre was 0.22 m).
    guard_trip_margin_m: float = 0.25
    guard_lookahead_s: float = 0.5
    # Slower where the clearance is less than the vehicle's measured tracking error
    # (`Flight._near_obstacle_speed_cap`): a lagging vehicle cuts the inside of turns.
    slow_near_obstacles: bool = True
    # Paths pushed away from walls where there is room (`companion.clearance_push`): a
    # shortest path hugs them at the margin that the tightest gap on the way allowed.
    push_clear: bool = True
    # The trajectory may lead the vehicle by at most this much: a vehicle that falls behind
    # (wind, a slow airframe, a simulator slower than its speed factor) would otherwise cut
    # across to a setpoint far ahead, off the checked path; the trajectory waits for it.
    max_lead_m: float = 0.75
    behind_replan_s: float = 5.0  # held this long for a vehicle that does not catch up: plan from where it is
    # No progress (0.2 m) for this long with nothing holding the vehicle on purpose: plan
    # from where it is; after `max_stuck_replans` of those in a row the goal is unreachable.
    stuck_replan_s: float = 10.0
    max_stuck_replans: int = 3
    # Into space the camera has not seen the vehicle slows down so that it can stop within
    # what it has seen, to no less than this share of its speed (a path the camera cannot
    # see, straight up, still gets flown); 1 turns the slowing off.
    unseen_speed_share: float = 0.3
    risk_zone_m: float = 0.0
    resolution_m: float = 0.1
    horizon_m: float = 4.0
    setpoint_rate_hz: float = 20.0
    takeoff_altitude_m: float | None = None
    plan_time_limit_s: float = 2.0
    goal_tolerance_m: float = 0.3
    # A waypoint nearer the area's sides than this (the vehicle's centre from a side) is held
    # further in, by at most the goal tolerance less 0.1 m (`Flight._goal_m`): the sides are
    # known only through the position estimate, and a vehicle holding there stands off its
    # estimate by its error. PX4 SIH, judged at the truth (indoor-unstructured-3d, whose goal
    # lies 1 m from two sides, at da301d3): 2 of 10 flights touched the north side while
    # holding at the goal (-0.055, -0.089 m), a third came within 0.034 m; the truth stood
    # 0.41-0.49 m north of the estimate. 0 turns it off.
    goal_side_room_m: float = 1.3
    # In a row, 0.5 s apart: then the known map is asked whether a route exists (also after
    # the first and third); none: the goal is unreachable; one: plan on, preferring known-free space.
    max_plan_failures: int = 20
    # Replans in any 60 s, at most: the bound holds the vehicle until the minute has passed.
    max_replans_per_minute: int = 20
    unreachable_action: str = "land"  # or "return"
    # Before the autopilot's own landing: fly to a spot nearby whose column down to the
    # ground is clear by the robot radius plus the vehicle's measured tracking error (at
    # least `landing_least_margin_m`, at most `landing_max_margin_m`), and down to
    # `landing_handover_m` above the floor under the companion's setpoints (`companion.landing`).
    controlled_descent: bool = True
    # ... and from there to the ground, until the autopilot's land detector says it is down
    # (`Flight._touch_down`); off: the autopilot's landing from the hand-over height.
    offboard_touchdown: bool = True
    # At least 0.6 m: PX4 SIH's own landing, handed over 0.8 m up, ended 0.4-0.6 m from
    # where it was handed over (judged at its estimate) in 4 of 41 flights, each into the
    # block beside indoor-unstructured-3d's goal from a spot with 0.4 m of room: its hold
    # settles off its point by its velocity estimate's bias, which the tracking error
    # measured under the companion's outer loop does not show.
    landing_least_margin_m: float = 0.6
    landing_max_margin_m: float = 1.0
    landing_search_m: float = 3.0
    # ... widened, doubling, up to this where no column within it clears the robot (`landing.choose_spot`)
    landing_search_most_m: float = 6.0
    # 0.45 m: a shorter landing of the autopilot's own drifts less (PX4 SIH: 0.4-0.6 m from
    # 0.8 m up); 0.15 m above the robot radius, it is still clear of the floor at the estimate.
    landing_handover_m: float = 0.45
    mission_timeout_s: float = 300.0  # vehicle time
    fallback_planner: str = "rrtconnect"  # tried when the planner finds nothing
    sensor_timeout_s: float = 1.0  # no depth frame for this long (vehicle time): hold
    low_battery: float = 0.2  # remaining share at which the mission ends and the vehicle lands
    link_timeout_s: float = 3.0  # wall seconds without telemetry: the autopilot is lost
    mover_lane_cost_per_m: float = 1.0  # planning cost where movers have been (`mover_lane_cost`)
    dynamic_margin_m: float = 0.3  # clearance kept from predicted moving obstacles, beyond both radii
    max_wait_s: float = 10.0  # waiting for a moving obstacle longer than this replans instead
    # Movers out of view (`companion.lane_look`): stop and look along the lane of a mover seen
    # within `lane_memory_s` before crossing it; a wait whose mover left the view is not
    # "passed"; moving off a hold, the vehicle counts as anywhere between where it is and
    # where its trajectory, resumed within the acceleration limit, would be. Off by default:
    # over 10 generated movers worlds (SITL x2) its variants were 7-9/10 clean, where the
    # flight without it was 9/10 (issue 18's closing note).
    look_along_lanes: bool = False
    lane_memory_s: float = 60.0
    seed: int = 0  # planners' seeds are seed * 1000 + the plan's number, so runs reproduce
    # Open3D's outlier filter holds the GIL (3-20 ms a frame): run it in a helper process so
    # the setpoint thread is not kept waiting (companion.outlier_process).
    outlier_filter_process: bool = True


    @classmethod
    def for_mission(cls, mission, default_bounds_min, default_bounds_max, **overrides) -> "FlightConfig":
        """The settings a mission carries, its bounds or the given ones, then `overrides`."""
        settings = dict(
            bounds_min=tuple(mission.bounds_min or default_bounds_min),
            bounds_max=tuple(mission.bounds_max or default_bounds_max),
            planner=mission.planner, replanner=mission.replanner, speed_m_s=mission.speed_m_s,
            robot_radius_m=mission.robot_radius_m, risk_zone_m=mission.risk_zone_m, horizon_m=mission.horizon_m,
            takeoff_altitude_m=mission.takeoff_altitude_m, unreachable_action=mission.on_unreachable,
        )
        settings.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**settings)


@dataclass
class FlightLog:
    plan_times_s: list[float] = field(default_factory=list)
    first_path_m: list = field(default_factory=list)  # the first plan's path, for planned-vs-flown comparisons
    planned_lengths_m: list[float] = field(default_factory=list)
    replans: int = 0
    plan_failures: int = 0
    track: list[tuple[float, float, float, float]] = field(default_factory=list)  # t, x, y, z
    # Beside each track point, what was asked: t, setpoint x, y, z, velocity x, y, z and the
    # reference's kind (0 follow, 1 trajectory held, 2 hold point): tracking error is measured from it.
    setpoints: list[tuple[float, ...]] = field(default_factory=list)
    # ... and what went out on the wire for each: the outer loop's offset from the setpoint
    # (x, y, z) and the velocity feed-forward sent (less the estimate's drift, x, y, z).
    sent: list[tuple[float, ...]] = field(default_factory=list)
    reached_goal: bool = False
    landed: bool = False
    events: list[str] = field(default_factory=list)
    takeoff_time_s: float | None = None
    goal_time_s: float | None = None
    waits: int = 0
    waited_s: float = 0.0
    detours: int = 0  # side-steps and replans around moving obstacles
    lane_looks: int = 0  # stops to look along the lane of a mover out of view (counted in waits' time)
    gap_looks: int = 0  # flights to look at where the route narrows through unseen space (`companion.gap_look`)
    # Plans made again because their body would have passed cells the camera will not have
    # looked at first (`companion.blind_sweep`), and how many such cells were found in all.
    blind_sweep_replans: int = 0
    blind_cells: int = 0
    unreachable: bool = False
    unreachable_reason: str | None = None  # "sealed" (the known map shows no route) or "time_limit"
    ended: str | None = None  # how a mission ended that could not end as asked (a crash, a refused landing)
    replan_times_s: list[float] = field(default_factory=list)  # vehicle time of each replan's new trajectory
    rate_bound_holds: int = 0  # times the replan rate bound held the vehicle
    failsafes: list[str] = field(default_factory=list)  # which fired, and why
    # For the benchmarks: when each setpoint went out (wall and vehicle clocks), how long
    # each replan took from the arrival of the frame that revealed the blockage to the
    # first setpoint of the new trajectory, and when the first trajectory started.
    setpoint_wall_s: list[float] = field(default_factory=list)
    setpoint_vehicle_s: list[float] = field(default_factory=list)
    replan_latencies_s: list[float] = field(default_factory=list)
    cruise_start_s: float | None = None
    stalled_s: float = 0.0  # vehicle time the trajectory was held for a late plan or a lagging map
    lead_holds: int = 0  # times the trajectory waited for a vehicle that fell behind it
    guard_trips: int = 0  # times the guard held the vehicle away from a mapped obstacle
    landing_spot_m: list | None = None  # where the controlled descent went down, and ...
    landing_clearance_m: float | None = None  # ... its column's clearance from the robot's centre
    margins_m: list[float] = field(default_factory=list)  # the tracking margin each plan was made with
    # Per plan, wall seconds in: the route check of the margin ladder, the planning grid and
    # search (`_plan_sync`, every rung tried), and what follows (push clear, speed cap, timing).
    plan_phases_s: list[tuple[float, float, float]] = field(default_factory=list)
    slowed_for_unseen_s: float = 0.0  # vehicle time lost slowing into space the camera had not seen
    helper_cpu_s: float | None = None  # the outlier filter's helper process, as it reported when closed
    helper_max_rss_mb: float | None = None
    # The map frame's offset from the autopilot's estimate as frames were aligned: t, x, y, z.
    frame_offsets: list[tuple[float, float, float, float]] = field(default_factory=list)
    frame_alignment: dict | None = None  # `EstimateDrift.summary()` at the end


class PlannedPath(NamedTuple):
    """A plan's path; its first `turn_back_points` points run out the stopping distance
    along the old trajectory and back (a replan that turns back, see `Flight._plan_sync`)."""

    path: np.ndarray
    turn_back_points: int = 0


def ground_height_m(config: FlightConfig, takeoff_z_m: float | None) -> float:
    """Where the ground is, for the height correction: as configured; else the area's floor,
    which in Trilha's worlds is the ground; but a vehicle that stood more than 0.6 m below
    that floor before take-off (more than its estimate's error on the ground, ~0.4 m) was
    given a floor above the ground, a minimum height, and stood on the ground itself."""
    if config.ground_z_m is not None:
        return float(config.ground_z_m)
    floor = float(config.bounds_min[2])
    if takeoff_z_m is not None and math.isfinite(takeoff_z_m) and takeoff_z_m < floor - 0.6:
        return float(takeoff_z_m)
    return floor


def face_spare_m(config: FlightConfig) -> float:
    """How near the area's faces, moved in, may come to a waypoint or the start: the robot
    radius, the largest tracking margin and two cells, so that a plan at any margin the
    vehicle's tracking asks for can still end there. (Two cells: the planning grid's faces
    stand at its outermost cells' centres, `mapping.raster.with_walls`, and a point is
    judged by its cell's centre, each up to a half cell nearer; and the clearance must
    exceed the radius, not equal it.)"""
    return config.robot_radius_m + max(config.max_tracking_margin_m, config.tracking_margin_m) \
        + 2 * config.resolution_m


def within_area_margin(config: FlightConfig, keep_inside) -> FlightConfig:
    """`config` with the operating area's sides and ceiling moved in by `area_margin_m` (the
    floor stays: the camera sees the ground, and the height is corrected by it), but never
    past a point of `keep_inside` (the waypoints, the vehicle's start) less `face_spare_m`:
    a mission whose goal lies near a face can still reach it at every margin.

    Why: no camera sees the area's faces; the vehicle knows where they are only as well as
    it knows where it is, and PX4 SIH's estimate stands off its truth by 0.2-0.5 m across
    (boot offset and wander), so plans that kept the tracking margin from a face took the
    vehicle over it, by the truth (5 of 16 PX4 flights at 17e35d6, to -0.58 m; one at
    dbfe507, 0.012 m short of it, in cruise). Why the spare: with the robot radius and 0.2 m,
    a goal 1 m from two faces came 0.7 m from them, blocked at the margins of 0.45-0.5 m that
    PX4's tracking asked for, and the vehicle replanned there for 70 s (indoor-dynamic-3d,
    astar, at 5815442)."""
    margin = float(config.area_margin_m)
    if margin <= 0:
        return config
    lo = np.asarray(config.bounds_min, dtype=float).copy()
    hi = np.asarray(config.bounds_max, dtype=float).copy()
    points = np.array([p for p in keep_inside if np.all(np.isfinite(p))], dtype=float).reshape(-1, 3)
    spare = face_spare_m(config)
    for axis in range(3):
        room_lo = (points[:, axis].min() - lo[axis] - spare) if len(points) else margin
        room_hi = (hi[axis] - points[:, axis].max() - spare) if len(points) else margin
        if axis < 2:
            lo[axis] += float(np.clip(room_lo, 0.0, margin))
        hi[axis] -= float(np.clip(room_hi, 0.0, margin))
    return dataclasses.replace(config, bounds_min=tuple(lo), bounds_max=tuple(hi))


def side_room_step_m(point_m, low_m, high_m, room_m: float, max_step_m: float) -> np.ndarray:
    """The step (x, y; z 0) that takes `point_m` to `room_m` from the area's sides (`low_m`,
    `high_m` corners), no longer than `max_step_m` (its direction kept) and never past the
    area's middle; zeros when it has the room, or when `room_m` or `max_step_m` is not positive."""
    step = np.zeros(3)
    if room_m <= 0 or max_step_m <= 0:
        return step
    point, low, high = (np.asarray(v, dtype=float) for v in (point_m, low_m, high_m))
    for axis in (0, 1):
        half = 0.5 * (high[axis] - low[axis])
        need = min(room_m, half)
        step[axis] = max(need - (point[axis] - low[axis]), 0.0) - max(need - (high[axis] - point[axis]), 0.0)
    length = float(np.linalg.norm(step))
    return step * (max_step_m / length) if length > max_step_m else step


def en_route_room_m(config: FlightConfig, accuracy_m: float | None) -> float:
    """The en-route room kept from the area's sides: `area_room_accuracy_share` of the
    autopilot's reported horizontal accuracy (rounded up to 0.1 m), no less than
    `area_room_en_route_m` and no more than `area_room_en_route_max_m`; `area_room_en_route_m`
    while it reports none. The sides are known only through the estimate; a plan that cannot
    afford the room drops to the least room (`margin_ladder`)."""
    least = float(config.area_room_en_route_m)
    most = max(float(config.area_room_en_route_max_m), least)
    if least <= 0 or accuracy_m is None or not math.isfinite(accuracy_m) or accuracy_m <= 0:
        return max(least, 0.0)
    wanted = float(config.area_room_accuracy_share) * accuracy_m
    return float(np.clip(math.ceil(round(wanted, 6) * 10) / 10, least, most))


EN_ROUTE_FULL_FROM_M = 1.5  # how far along a face from a waypoint the en-route room is all kept ...
EN_ROUTE_RAMP_M = 1.5  # ... after growing to it over this much


def en_route_insets(config: FlightConfig, keep_points, shape, origin_m, room_m: float | None = None):
    """(low, high) per-axis insets of the area's faces for `mapping.raster.with_walls`: the
    sides moved in by `room_m` (default `area_room_en_route_m`), less near each of `keep_points` (waypoints, the
    take-off spot), where they come no nearer the point than the robot radius, the largest
    tracking margin and a cell; None when nothing is moved in. Each side varies along its
    length. The floor and the ceiling stay: the height's wander has its own band
    (`Flight._height_band_m`), and a route over a wall often needs what room there is below
    the ceiling.

    Why: PX4 SIH's estimate stands off its truth by up to 0.5-1 m across, and no camera sees
    the area's faces (they are the bounds, not walls). A route along one, kept by the tracking
    margin and `area_margin_m`, put the truth through it while the estimate kept the margin
    (indoor-simple-3d, astar, seed 1, judged at the truth, f33de21: -0.16 m from the north side,
    mid-route, 4.3 m up). A face near a goal cannot be kept further off than the goal allows;
    elsewhere it can, whenever the map leaves the room (the fallback rung does not ask it)."""
    room = float(config.area_room_en_route_m if room_m is None else room_m)
    if room <= 0:
        return None
    points = np.array([p for p in keep_points if np.all(np.isfinite(p))], dtype=float).reshape(-1, 3)
    spare = face_spare_m(config)
    resolution_m = config.resolution_m
    centres = [np.asarray(origin_m, dtype=float)[a] + (np.arange(n) + 0.5) * resolution_m for a, n in enumerate(shape)]
    lo_face = np.asarray(origin_m, dtype=float)
    hi_face = lo_face + np.asarray(shape) * resolution_m

    def kept(allowed_at_point, distance_along):
        """The inset over the face: `room`, except within reach of the points along it."""
        inset = np.full(distance_along.shape[1:], room)
        for allowed, along in zip(allowed_at_point, distance_along):
            ramp = np.clip((along - EN_ROUTE_FULL_FROM_M) / EN_ROUTE_RAMP_M, 0.0, 1.0)
            np.minimum(inset, allowed + (room - allowed) * ramp, out=inset)
        return inset

    low, high = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    for axis in (0, 1):
        other = 1 - axis
        along = np.abs(centres[other][None, :] - points[:, other][:, None])  # (points, cells along the face)
        for side, out in ((0, low), (1, high)):
            gap = points[:, axis] - lo_face[axis] if side == 0 else hi_face[axis] - points[:, axis]
            inset = kept(np.clip(gap - spare, 0.0, room), along)  # over the other horizontal axis
            out[axis] = inset[:, None]  # (and the same at every height)
    return low, high


class Flight:
    def __init__(self, link: VehicleLink, sensors_url: str, goal_enu, config: FlightConfig, end: str = "land",
                 prior_points: np.ndarray | None = None):
        """`goal_enu` is one point (3,) or the mission's waypoints in order (N, 3); `prior_points`
        are obstacle points known before the flight (a prior map), which the sensors may correct.
        `self.link` is `link` as the map's frame sees it (`companion.drift`)."""
        self.drift = EstimateDrift(DriftConfig(horizontal=config.horizontal_correction))
        self.link = MapFrameLink(link, self.drift)
        goals = np.atleast_2d(np.asarray(goal_enu, dtype=float))
        # (movers turn back at the area's own faces, not at the margin kept from them)
        area_m = (np.asarray(config.bounds_min, dtype=float), np.asarray(config.bounds_max, dtype=float))
        config = within_area_margin(config, [*goals, np.asarray(getattr(link, "position_m", goals[0]), dtype=float)])
        self.config = config
        self.waypoints = [g for g in goals]
        self.waypoint_index = 0
        self.goal = self.waypoints[0]
        self.end = end
        self.clock = VehicleClock()
        if hasattr(link, "on_autopilot_time"):
            link.on_autopilot_time = self.clock.observe_autopilot
        self.sensors = SensorLink(sensors_url, self._on_depth, self._on_detections, clock=self.clock)
        self.tracker = ObstacleTracker(bounds_m=area_m)
        self._waiting_since: float | None = None
        self._waiting_for = None  # id of the moving obstacle being given way to
        self._look = None  # [lane, began_s, yaw schedule or None]: a look along a lane before crossing it
        self._lanes_cleared: dict[int, float] = {}  # lane id -> until when a look lets the vehicle cross it
        self._moving_plan: tuple[str, object] | None = None  # ("evade" | "avoid", track) for the next plan
        self._evaded: tuple[int, np.ndarray, float] | None = None  # (track id, step direction, when) of the last side-step
        self._detour_pending = False  # asked for until the planning job has answered it
        self._moved_goal_asked_for = None  # the trajectory a replan to a moved waypoint was asked for
        self._gap_look: gap_look.GapLook | None = None  # a look being flown to ("fly") or held ("look")
        self._gap_look_phase: str | None = None
        self._gap_look_trajectory: Trajectory | None = None  # the trajectory that flies to it
        self._gap_look_until = 0.0  # vehicle time the look ends
        self._gap_looks_tried: list[gap_look.GapLook] = []  # for this waypoint
        self._hold_yaw_track: tuple = ()  # a hold point's yaw schedule (a look)
        self._gap_look_why_not = ""  # why the last search found nothing to look at (said once)
        self._last_tick: float | None = None
        self._rate, self._rate_since, self._rate_trajectory = 1.0, None, None  # see _runway_rate
        self._rate_smoothed = 1.0
        self._seen_for: Trajectory | None = None  # the trajectory whose points `_seen` marks
        self._seen = np.zeros(0, dtype=bool)
        self._seen_lock = threading.Lock()
        self._frames_lock = threading.Lock()  # `_recent_frames` is appended on the mapping worker
        # The last seconds of frames: a new trajectory is checked against all of them, so a
        # climb seen from afar counts as seen when a replan leads up it.
        self._recent_frames: deque[DepthFrame] = deque(maxlen=SEEN_FRAMES_KEPT)
        self._last_frame_t = -np.inf  # vehicle time of the newest frame received
        self._mapped_frame_t = -np.inf  # ... and of the newest frame in the map
        self._sensor_lost = False
        self._map_lagging = False
        self._vehicle_behind = False
        self._behind_since: float | None = None
        self._lead_m = 0.0  # how far the vehicle trails its setpoint, as `_behind` last measured
        self._progress_at: tuple[float, np.ndarray] | None = None  # (vehicle time, where) of the last progress
        self._stuck_replans = 0  # in a row, without progress between them
        self._plan_failures_in_a_row = 0
        self._prefer_known = False  # plans cost unexplored space more, after failing ones or a storm of them
        self._rate_bound_until: float | None = None  # the replan rate bound holds the vehicle until then
        self._replan_asked: tuple[float, float] | None = None  # (vehicle time, wall arrival of the frame)
        self._trajectory_answers_wall: float | None = None  # arrival of the frame the trajectory answers
        self._last_answered_wall: float | None = None  # ... the last one whose first setpoint went out
        self._stream: SetpointStream | None = None
        self._outlier_process: OutlierFilterProcess | None = None
        self._helper_failure_logged = False
        self._reported_send_error: str | None = None
        self.paused = False  # an operator's hold (the service's POST /command)
        self.tracking = TrackingMonitor()
        self._slowing_helps = True  # what `_near_obstacle_speed_cap` last found
        self._corrector = SetpointCorrector(config.tracking_correction_gain, config.tracking_correction_integral_gain)
        self._velocity_bias = VelocityBiasEstimator()
        self._margin_m = config.tracking_margin_m  # the margin of the trajectory flown (see `_planning_radius_m`)
        self._guard_hold: np.ndarray | None = None  # the guard's hold point, until a plan from it is flown
        self._height_band_reported = False  # `_height_band_m` logged the band it keeps
        self._touching_down = False  # `_touch_down` is streaming the last of the descent
        self._brake_from: tuple[float, float] | None = None  # a braking hold: (vehicle time, speed) at its start
        self._held_rate = 1.0  # the trajectory's rate published at the last tick that held it
        self._held_trajectory: Trajectory | None = None  # ... and the trajectory it held
        self._held_stalled = False  # ... and whether that hold was a stall (not a wait for a mover)
        self._last_sent = (np.zeros(3), np.zeros(3))  # the stream's last send, for `FlightLog.sent`
        self._shadowed_grid = None  # (snapshot, movers, start, grid): `_planning_grid`'s last, for one planning cycle
        # The time (s) of map frame n at [n]: how long ago a voxel last returned (`_grown_for_wander`).
        self._frame_times_s = np.zeros(1024)
        # Cells a plan's body would have passed unseen (`companion.blind_sweep`), costed in
        # later plans until the map knows them: flat indices into a map of `_blind_shape`
        # (memory follows how many, not the map's size); written by the planning job only.
        self._blind = np.zeros(0, dtype=np.int64)
        self._blind_shape: tuple | None = None
        self._blind_follow_ups = 0  # plans in a row made again for blind cells (at most BLIND_FOLLOW_UPS)
        self._blind_climb_cached = None  # (snapshot, start, mask) of `_blind_climb`
        self._near_rules_applied = False  # whether the last `_plan_once` applied `_near_blind_cells` or `_blind_climb`
        # Inflation kept between plans, updated where the map changed: one cache for the grids
        # with unseen shadows and wander growth (`_planning_grid`, shadowed), one for the map as
        # it is. Through one cache, each switch between the two recomputed what they differ in
        # (forest-3d, known map, 0.1 m: 4.2 s a pair of grids against 0.5 s with two caches).
        self._clearance_cache = ClearanceCache()
        self._bare_clearance_cache = ClearanceCache()
        self.link_lost = False
        self.disarmed_in_flight = False  # the autopilot disarmed mid-mission (a crash, its own failsafe)
        self.offboard_left = False  # the autopilot left the OFFBOARD the companion held (`_watch_offboard`)
        self._handed_over: str | None = None  # why the mission ended with nothing more commanded (`_hand_over`)
        self._disarmed_since: float | None = None
        self.map = VoxelMap(config.bounds_min, config.bounds_max, config.resolution_m)
        self._start_spot_m = np.asarray(getattr(link, "position_m", goals[0]), dtype=float).copy()
        self._en_route_cache: tuple | None = None  # ((goal, room), insets) of `_en_route_insets`
        self._en_route_room_logged: float | None = None  # the en-route room last logged (`_en_route_room_m`)
        self._en_route_room_short_logged = False
        self._accuracy_logged = False  # the reported horizontal accuracy, said once (`_en_route_room_m`)
        self._ground_z_m = ground_height_m(config, None)  # (taken again at take-off)
        self.log = FlightLog()
        if prior_points is not None and len(prior_points):
            marked = self.map.add_prior(prior_points)
            self.log.events.append(f"prior map: {marked} occupied voxels before take-off")
        self.trajectory: Trajectory | None = None
        self.trajectory_t0 = 0.0
        self.hold_point: np.ndarray | None = None
        self._pending_frame: DepthFrame | None = None
        self._frame_ready = asyncio.Event()
        self._need_plan = asyncio.Event()
        self._map_lock = asyncio.Lock()
        self._done = asyncio.Event()

    # --- sensors and map -------------------------------------------------------------

    async def _on_depth(self, frame: DepthFrame) -> None:
        self._last_frame_t = frame.time_s
        self._pending_frame = (frame, time.perf_counter())  # only the newest frame waits
        self._frame_ready.set()

    async def _on_detections(self, detections) -> None:
        # The depth frames showing the movers where they are now may still be queued.
        offset = self.drift.offset_m
        items = [dataclasses.replace(d, position_m=np.asarray(d.position_m, dtype=float) + offset)
                 for d in detections.items]
        self.tracker.update(detections.time_s, items, self.map.frames_integrated + TRAIL_FRAMES_LATE,
                            in_view=self._mover_in_view)

    def _mover_in_view(self, point_m: np.ndarray, radius_m: float) -> bool:
        """Whether the last depth frame's camera would have shown a mover centred at
        `point_m` (map frame): its centre in the image (5% in from the edges), its whole
        body within range, and nothing nearer in front of it. The tracker keeps a track it
        could not have seen (`ObstacleTracker`)."""
        with self._frames_lock:
            frame = self._recent_frames[-1] if self._recent_frames else None
        if frame is None:
            return False
        T = np.asarray(frame.T_world_camera, dtype=float)
        c = T[:3, :3].T @ (np.asarray(point_m, dtype=float) - T[:3, 3])
        if not frame.min_range_m + radius_m <= c[2] <= frame.max_range_m - radius_m:
            return False
        fx, fy, cx, cy = (float(v) for v in frame.intrinsics)
        rows, cols = frame.depth_m.shape
        u, v = fx * c[0] / c[2] + cx, fy * c[1] / c[2] + cy
        if not (0.05 * cols <= u < 0.95 * cols and 0.05 * rows <= v < 0.95 * rows):
            return False
        depth = float(frame.depth_m[int(v), int(u)])
        return not (math.isfinite(depth) and 0.0 < depth < c[2] - radius_m - MOVER_OCCLUDED_M)

    async def _mapping_job(self) -> None:
        while not self._done.is_set():
            await self._frame_ready.wait()
            self._frame_ready.clear()
            pending, self._pending_frame = self._pending_frame, None
            if pending is None:
                continue
            frame, arrived_wall = pending
            check = self.trajectory is not None and self._replan_asked is None
            movers = self.tracker.snapshot(self.clock.now())  # a snapshot: the tracker changes on this loop
            async with self._map_lock:  # integrate and check in a worker: the setpoint loop runs meanwhile
                blocked = await asyncio.to_thread(self._integrate_and_check, frame, check, movers)
            self._mapped_frame_t = max(self._mapped_frame_t, frame.time_s)
            helper = self._outlier_process
            if helper is not None and helper.failure and not self._helper_failure_logged:
                self._helper_failure_logged = True
                self.log.events.append(f"t={self.clock.now():.1f}s: {helper.failure}")
            if blocked is not None and self.trajectory is not None and self._replan_asked is None:
                now = self.clock.now()
                self.log.events.append(f"t={now:.1f}s: obstacle on the path ahead: replanning")
                self._replan_asked = (now, arrived_wall, self._plan_lead_s(now, blocked))
                self._need_plan.set()

    def _integrate_and_check(self, frame: DepthFrame, check: bool, movers: Movers | None = None) -> float | None:
        """Integrate `frame`; with `check`, the distance along the trajectory ahead to where
        it is now blocked (`_blocked_ahead_m`), None when it is not. The frame is placed in
        the map's frame, after laying it onto the map moved that frame on (`companion.drift`)."""
        if self.config.align_frames:
            before = self.drift.offset_m
            frame = self.drift.placed(frame, self.map, ground_z_m=self._ground_z_m,
                                      movers=movers.now if movers is not None else ())
            if self.drift.offset_m is not before:
                self.log.frame_offsets.append((frame.time_s, *map(float, np.round(self.drift.offset_m, 3))))
        else:
            frame = self.drift.in_map(frame)
        self.map.insert_depth(frame.depth_m, frame.intrinsics, frame.T_world_camera, frame.max_range_m)
        self._note_frame_time(self.map.frames_integrated, frame.time_s)
        with self._frames_lock:
            self._recent_frames.append(frame)
        self._mark_seen(frame)
        if not check or self.trajectory is None:
            return None
        return self._blocked_ahead_m(movers)

    def _plan_lead_s(self, now: float, blocked_m: float | None = None) -> float:
        """How long (vehicle s) the replan for a blockage may take while the vehicle flies
        on: 1.25 times the recent plans' p80, from `PLAN_LEAD_S` to `MAX_PLAN_LEAD_S`, but
        short enough to stop, from the splice point, `LEAD_SPARE_M` before the blockage
        `blocked_m` along the trajectory. A plan later than its lead stops the vehicle at
        the splice point.

        Why: plans on PX4 SITL took 0.4-1.1 s (the autopilot shares the two cores), so with
        a fixed 0.3 s lead every replan for a blockage stopped the vehicle and started it
        again: 4 s of 11 replans in one indoor-unstructured-3d flight."""
        recent = self.log.plan_times_s[-10:]
        lead = PLAN_LEAD_S
        if len(recent) >= 3:
            rate = max(float(getattr(self.clock, "rate", 1.0)), 1e-3)  # plan times are wall seconds
            lead = float(np.clip(1.25 * np.percentile(recent, 80) * rate, PLAN_LEAD_S, MAX_PLAN_LEAD_S))
        if blocked_m is None or self.trajectory is None or lead <= PLAN_LEAD_S:
            return lead
        tau = now - self.trajectory_t0
        for t in np.arange(lead, PLAN_LEAD_S, -0.05):
            at = self.trajectory.sample(tau + t)
            flown_m = self._arc_m(tau, tau + t)
            stop_m = float(np.linalg.norm(at.velocity_m_s)) ** 2 / (2 * self.config.accel_m_s2)
            if flown_m + stop_m + LEAD_SPARE_M <= blocked_m:
                return float(t)
        return PLAN_LEAD_S

    def _arc_m(self, from_s: float, to_s: float) -> float:
        """The trajectory's path length between two of its times."""
        pts, s, first = self.trajectory.ahead(from_s)
        times = np.concatenate([[from_s], self.trajectory.times_s[first:]])
        return float(np.interp(to_s, times, s))

    def _mark_seen(self, frame: DepthFrame) -> None:
        """Mark the trajectory's points that `frame` saw clear: in view, within range, and
        the pixel's return (if any) behind them. The map learns free space only from rays
        that hit something, so open space beyond the camera's range (no return) stays
        unknown there; for the camera, though, no return means nothing within its range.
        Runs on the mapping worker and on the event loop (a new trajectory's recent frames):
        the lock keeps the marks and their trajectory together."""
        with self._seen_lock:
            traj = self.trajectory
            if traj is None:
                return
            if self._seen_for is not traj:
                self._seen_for, self._seen = traj, np.zeros(len(traj.times_s), dtype=bool)
            self._seen |= seen_clear(frame, traj.positions_m)

    def _blocked_ahead_m(self, movers: Movers | None = None) -> float | None:
        """How far along the next `horizon_m` of path an occupied voxel first comes within
        the planning radius of it; None when none does. Distances are to the voxel's box, as
        the planner's inflation measures them: a check stricter than the planner flags the
        paths it has just made (measured: bursts of nine replans in half a second)."""
        pts, s, _ = self.trajectory.ahead(self.clock.now() - self.trajectory_t0)
        within = s <= self.config.horizon_m
        pts, s = pts[within], s[within]
        margin = self._planning_radius_m() + self.config.resolution_m * math.sqrt(3) / 2
        lo, hi = cell_window(self.map.origin_m, self.map.resolution_m, self.map.shape,
                             pts.min(axis=0) - margin, pts.max(axis=0) + margin)
        # a tracked mover's voxels are the give-way logic's business, not a blockage
        grid = self._without_movers(self.map.occupied_grid(), movers)
        window = grid.occupied[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
        cells = np.argwhere(window)
        if not len(cells):
            return None
        centres = self.map.origin_m + (cells + lo + 0.5) * self.map.resolution_m
        tree = cKDTree(centres)
        half, radius = self.map.resolution_m / 2, self._planning_radius_m()
        for point, along_m, near in zip(pts, s, tree.query_ball_point(pts, margin)):
            if near:
                gap = np.maximum(np.abs(centres[near] - point) - half, 0.0)
                if (np.einsum("ij,ij->i", gap, gap) <= radius * radius + 1e-9).any():
                    return float(along_m)
        return None

    def _shadows_apply(self) -> bool:
        """Unseen shadows count (`unseen_shadow_m`): on, and no prior map (taken as complete)."""
        return self.config.unseen_shadow_m > 0 and not self.map.has_prior

    def _planning_grid(self, view, movers: Movers | None, shadowed: bool, start: np.ndarray,
                       near_blind: bool = True) -> OccupancyGrid:
        """The occupancy a plan from `start` sees: the map (`view`) without tracked movers
        (time handles them, not walls where they were seen), and with unseen shadows when
        `shadowed`, within `horizon_m` of `start` (further on, the camera will see the
        place before the vehicle is there, and the blockage check replans; over the whole
        map the shadows' surfaces doubled the cost of inflation: plans took 2.2 s for 0.8 s
        on PX4 in forest-3d)."""
        grid = self._without_movers(view.occupied_grid(), movers, view)
        reach = int(round(self.config.unseen_shadow_m / grid.resolution_m))
        shadows = reach > 0 and self._shadows_apply()
        wander = self.drift.wander_seen_s is not None and self.drift.config.max_across_uncertainty_m > 0
        if not shadowed or not (shadows or wander):
            return grid
        # A planning cycle asks this of one snapshot several times (the route check, then
        # each rung of the margin ladder): the shadows are worked out once for it.
        cached = self._shadowed_grid
        if view is not self.map and cached is not None and cached[0] is view and cached[1] is movers \
                and np.array_equal(cached[2], start) and cached[4] == near_blind:
            self._near_rules_applied |= cached[5]
            return cached[3]
        pad = self.config.horizon_m + self.config.unseen_shadow_m
        lo, hi = cell_window(grid.origin_m, grid.resolution_m, grid.shape, np.asarray(start) - pad,
                             np.asarray(start) + pad)
        window = tuple(slice(a, b) for a, b in zip(lo, hi))
        occupied = grid.occupied.copy()
        near_applied = False
        if shadows:
            occupied[window] |= unseen_shadows(grid.occupied[window], view.known_grid()[window], reach)
            if near_blind:
                near = self._near_blind_cells(view, start)
                occupied[tuple(near.T)] = True
                near_applied = len(near) > 0
        if wander:
            occupied[window] = self._grown_for_wander(grid.occupied[window], view.last_hit_frames()[window],
                                                      occupied[window], grid.resolution_m)
        shadowed_grid = OccupancyGrid(occupied, grid.origin_m, grid.resolution_m)
        self._shadowed_grid = (view, movers, np.asarray(start, dtype=float).copy(), shadowed_grid, near_blind,
                               near_applied)
        self._near_rules_applied |= near_applied
        return shadowed_grid

    def _cache_for(self, shadowed: bool) -> ClearanceCache:
        """The clearance cache for grids from `_planning_grid(..., shadowed, ...)`."""
        return self._clearance_cache if shadowed else self._bare_clearance_cache

    def _note_frame_time(self, frame_number: int, time_s: float) -> None:
        """Record when map frame `frame_number` was taken (`_frame_times_s`)."""
        times = self._frame_times_s
        if frame_number >= len(times):
            times = np.concatenate([times, np.zeros(max(len(times), frame_number + 1 - len(times)))])
        times[frame_number] = time_s
        self._frame_times_s = times  # (a new array is swapped in whole: plans read it meanwhile)

    def _grown_for_wander(self, mapped: np.ndarray, last_hit: np.ndarray, occupied: np.ndarray,
                          resolution_m: float) -> np.ndarray:
        """`occupied` with every voxel of `mapped` grown across by how far the map's frame may
        have moved since it last returned (`EstimateDrift.across_uncertainty_m`, whole cells).

        Why: the vehicle is placed by the estimate now, a voxel where the estimate put it when
        it was seen; a surface the camera has not looked at for seconds is nearer than the map
        says by the estimate's wander since. Only in plans: the blockage check and the guard
        measure the map as it is, or a plan made with room would be flagged as the room
        shrinks with age. Voxels known only from a prior map (no return) are not grown."""
        cells = np.argwhere(mapped)
        if not len(cells):
            return occupied
        frames = last_hit[tuple(cells.T)]
        cells, frames = cells[frames > 0], frames[frames > 0]
        times = self._frame_times_s
        latest = self.map.frames_integrated
        frames = np.minimum(frames, min(latest, len(times) - 1))
        age_s = times[min(latest, len(times) - 1)] - times[frames]
        reach = np.floor(self.drift.across_uncertainty_m(age_s) / resolution_m + 1e-9).astype(np.int64)
        grow = reach > 0
        if not grow.any():
            return occupied
        out = np.ascontiguousarray(occupied).copy()
        grow_across(out, cells[grow], reach[grow])
        return out

    def _without_movers(self, grid, movers: Movers | None, view=None):
        """`grid` without the voxels tracked movers left, where they are and along their trails
        (`view`: the map or a `MapSnapshot` of it that `grid` came from)."""
        if movers is None or not (movers.now or movers.trail):
            return grid
        return with_moving_obstacles(grid, clear=movers.now, trail=movers.trail,
                                     last_hit=(view or self.map).last_hit_frames())

    # --- the area and the goal in the map's frame ---------------------------------------

    def _across_offset_m(self) -> np.ndarray:
        """The correction across (x, y; z 0) by which the map's frame stands off the
        autopilot's: what keyframes took in (`companion.drift`), zero without them."""
        offset = np.asarray(self.drift.offset_m, dtype=float)  # (one read: the mapping job replaces it)
        return np.array([offset[0], offset[1], 0.0])

    def _area_m(self, height_band: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """The operating area in the map's frame now (low, high corners), for plans, the guard
        and the landing: its sides moved by the correction across, as far as the map's grid
        goes, and its floor and ceiling moved in by the height uncertainty (`_height_band_m`).

        Why the sides: like the waypoints, they are known only in the autopilot's frame; a
        vehicle that holds them in the map's frame while keyframes move that frame off the
        estimate brings its estimate nearer the sides by the correction (PX4 SIH, judged at
        the truth: 3 of 4 indoor-unstructured-3d flights touched a side at a goal 1 m from
        two of them, at cb0ffe9; none did without keyframes)."""
        offset = self._across_offset_m()
        lo, hi = np.asarray(self.config.bounds_min, dtype=float), np.asarray(self.config.bounds_max, dtype=float)
        lo, hi = np.maximum(lo, lo + offset), np.minimum(hi, hi + offset)
        if height_band:  # (not for the landing: it goes down to the floor, and sees it as it goes)
            band = self._height_band_m()
            lo[2] += band
            hi[2] -= band
        return lo, hi

    def _height_band_m(self) -> float:
        """How far the floor and the ceiling are moved in: the height uncertainty of the map's
        frame (`EstimateDrift.height_uncertainty_m`: it grows while no frame sees the ground),
        but never more than `HEIGHT_BAND_SHARE` of the area's height less the robot, so that
        a low room keeps room to fly.

        Why: the height is corrected only on the ground, and a forward camera high up does
        not see it. PX4 SIH's height estimate wandered 1.0 m in 15 s while the vehicle held
        3.6 m in a 5 m room, and the truth rose into the ceiling (judged at the truth,
        indoor-unstructured-3d, x2). The guard holds the vehicle off the moved faces as off
        any other, and the plans keep off them."""
        return min(self.drift.height_uncertainty_m(self.clock.now()), self._height_band_cap_m())

    def _height_band_cap_m(self) -> float:
        c = self.config
        return max(HEIGHT_BAND_SHARE * (float(c.bounds_max[2] - c.bounds_min[2]) - 2.0 * c.robot_radius_m), 0.0)

    def _note_height_band(self, now: float) -> None:
        """Say once, as it begins, that the floor and the ceiling have moved in by a band that
        matters (`HEIGHT_BAND_REPORT_M`, or the cap in a low room); again only after the
        ground has been seen (the band below 0.1 m). On the decision loop: `_height_band_m`
        is read from planning threads too."""
        band, cap = self._height_band_m(), self._height_band_cap_m()
        if band > 0.0 and band >= min(HEIGHT_BAND_REPORT_M, cap) and not self._height_band_reported:
            self._height_band_reported = True
            self.log.events.append(f"t={now:.1f}s: no frame has seen the ground for a while: keeping "
                                   f"{band:.2f} m more from the floor and the ceiling (the height estimate wanders)")
        elif band < 0.1:
            self._height_band_reported = False

    def _en_route_insets(self):
        """`en_route_insets` for the waypoints, the goal being flown to and the take-off spot,
        with the room the estimate's accuracy asks for (`_en_route_room_m`)."""
        key = (tuple(float(v) for v in self.goal), self._en_route_room_m())
        cached = self._en_route_cache
        if cached is None or cached[0] != key:
            insets = en_route_insets(self.config, [*self.waypoints, self.goal, self._start_spot_m],
                                     self.map.shape, self.map.origin_m, room_m=key[1])
            self._en_route_cache = cached = (key, insets)
        return cached[1]

    def _en_route_room_m(self) -> float:
        """`en_route_room_m` for the accuracy the autopilot reports now; what it reports is
        logged once, a change of the room, and an accuracy worse than the most room, once."""
        c = self.config
        accuracy = getattr(self.link, "horizontal_accuracy_m", None)
        room = en_route_room_m(c, accuracy)
        now = self.clock.now()
        if accuracy is not None and math.isfinite(accuracy) and not self._accuracy_logged:
            self._accuracy_logged = True
            self.log.events.append(f"t={now:.1f}s: the autopilot reports its horizontal position "
                                   f"accurate to {accuracy:.2f} m (GPS_RAW_INT h_acc)")
        if room != self._en_route_room_logged:
            if self._en_route_room_logged is not None or room != c.area_room_en_route_m:
                self.log.events.append(f"t={now:.1f}s: the area's sides are kept {room:.1f} m further "
                                       f"en route (the estimate's reported horizontal accuracy: "
                                       + (f"{accuracy:.2f} m)" if accuracy else "none)"))
            most = max(c.area_room_en_route_max_m, c.area_room_en_route_m)
            if accuracy is not None and c.area_room_accuracy_share * accuracy > most + 1e-9 \
                    and not self._en_route_room_short_logged:
                self._en_route_room_short_logged = True
                self.log.events.append(f"t={now:.1f}s: the estimate's reported horizontal accuracy "
                                       f"({accuracy:.2f} m) is worse than the most room kept from the area's sides "
                                       f"({most:.1f} m, area_room_en_route_max_m, for "
                                       f"{c.area_room_accuracy_share:g} of it): the sides may be nearer than they seem")
            self._en_route_room_logged = room
        return room

    def _walls_inset_m(self, en_route: bool = False):
        """How far inside the map's grid the area's faces are now (`_area_m`), for
        `mapping.raster.with_walls`; None where they are the grid's. With `en_route`, the
        sides further in away from the waypoints (`en_route_insets`), where unseen shadows
        apply (a prior map is taken as complete, and its ladder has no rung without the room)."""
        offset = self._across_offset_m()
        band = self._height_band_m()
        extra = self._en_route_insets() if en_route and self._shadows_apply() else None
        if not offset.any() and band <= 0.0 and extra is None:
            return None
        lo_in, hi_in = np.maximum(offset, 0.0), np.maximum(-offset, 0.0)
        lo_in[2] += band
        hi_in[2] += band
        if extra is None:
            return lo_in, hi_in
        return [lo_in[a] + extra[0][a] for a in range(3)], [hi_in[a] + extra[1][a] for a in range(3)]

    def _goal_m(self) -> np.ndarray:
        """The waypoint being flown to, in the map's frame: carried by the correction across,
        as the sides are (`_area_m`), but never nearer the area's faces than the robot radius,
        the largest tracking margin and a cell, unless the waypoint itself is; then moved in
        from sides nearer than `goal_side_room_m`, within the goal tolerance less 0.1 m
        (`side_room_step_m`)."""
        c = self.config
        lo, hi = self._area_m()
        # (not nearer a face than every margin a plan may keep: a goal carried to within 0.5 m
        # of one was blocked at each margin the PX4 vehicle's tracking asked for, at 81ffdfb)
        spare = face_spare_m(c)
        carried = self.goal + self._across_offset_m()
        carried = np.clip(carried, np.minimum(self.goal, lo + spare), np.maximum(self.goal, hi - spare))
        return carried + side_room_step_m(carried, lo, hi, c.goal_side_room_m, c.goal_tolerance_m - 0.1)

    def _at_goal(self, position_m: np.ndarray) -> bool:
        """Within the goal tolerance of the waypoint (`_goal_m`)."""
        return bool(np.linalg.norm(position_m - self._goal_m()) < self.config.goal_tolerance_m)

    def _held_at_goal(self, position_m: np.ndarray) -> bool:
        """Held, not by the operator, at a point within the goal tolerance of the waypoint,
        and there: the waypoint is reached, though no plan ends there.

        Why: near the goal a plan may fail at every margin the vehicle's tracking asks for
        (an obstacle within the robot radius plus 0.4 m of the waypoint); the vehicle then
        holds where it is, 0.2 m from the waypoint, and replanned for 20 s before the goal
        was counted (PX4 SIH x2, indoor-simple-3d, 2 of 5 A* flights, at 3f3fbf4)."""
        return (self.trajectory is None and not self.paused and self.hold_point is not None
                and self._at_goal(self.hold_point) and self._at_goal(position_m))

    def _goal_moved_off_the_end(self) -> bool:
        """Whether the trajectory flown ends off the waypoint by more than half the goal
        tolerance: the waypoint moved with the correction across since it was planned (a
        keyframe shifts it by up to 0.3 m at once), and a vehicle at the end would wait
        there for the no-progress watch."""
        if self.trajectory is None:
            return False
        miss = np.linalg.norm(self.trajectory.positions_m[-1] - self._goal_m())
        return bool(miss > 0.5 * self.config.goal_tolerance_m + self._goal_snap_cells() * self.config.resolution_m)

    def _goal_snap_cells(self) -> int:
        """How many cells a plan may end off a waypoint whose own cell is blocked at the
        margin tried: with half a cell's diagonal, within the goal tolerance less 0.1 m (1 cell
        by default), so that the vehicle, holding there, has reached the waypoint.

        Why: a waypoint near the area's faces (indoor-unstructured-3d's goal lies 1 m from
        two, less the area margin) was blocked at every margin the PX4 vehicle's tracking
        error asked for, and the vehicle held at its start for 15 s until the measured error
        shrank (PX4 SIH, at 81ffdfb)."""
        c = self.config
        room = c.goal_tolerance_m - 0.1 - c.resolution_m * math.sqrt(3) / 2
        return max(int(math.floor(room / c.resolution_m + 1e-9)), 0)

    def _snapped_goal_cell(self, free: np.ndarray, goal_cell) -> tuple[int, ...] | None:
        """The waypoint's cell, or the free one nearest it within `_goal_snap_cells`."""
        return nearest_free_cell(free, goal_cell, self._goal_snap_cells(), ball=True)

    # --- planning --------------------------------------------------------------------

    def _planning_radius_m(self) -> float:
        """The robot radius plus the margin of the plan being flown: checks of the trajectory
        ahead use the margin it was planned with, or they would flag it as blocked."""
        return self.config.robot_radius_m + self._margin_m

    def _least_margin_m(self, now: float) -> float:
        """The least margin a plan may keep: half the vehicle's measured tracking error (p95,
        in 0.05 m steps), at least `tracking_margin_m`. A tighter plan than that is not a
        route for this vehicle: with an error p95 of 0.35 m, a plan through a slot kept at
        0.1 m (over a wall whose top was unseen) hit the wall. A goal that no plan reaches at
        this margin is held for, not given up, unless the known map is sealed at the least
        configured margin (`_sealed_off`).

        All of the error counts, holds too: half the error while flying only (0.1 m on
        Trilha's SITL) let plans through gaps too tight for a vehicle stopping near walls,
        and 4 of 10 generated sealed worlds ended in a collision instead of unreachable."""
        c = self.config
        measured = self.tracking.percentile_m(now)
        if measured is None:
            return c.tracking_margin_m
        half = math.ceil(measured / 2 / 0.05 - 1e-9) * 0.05
        return float(min(max(half, c.tracking_margin_m), self._measured_margin_m(now)))

    def _measured_margin_m(self, now: float) -> float:
        """The margin for the next plan: the vehicle's p95 distance from its setpoints, in
        0.05 m steps (a margin that changes every plan would make the blockage check flap),
        between `tracking_margin_m` and `max_tracking_margin_m`."""
        c = self.config
        measured = self.tracking.percentile_m(now)
        if measured is None:
            return max(self._margin_m, c.tracking_margin_m)
        stepped = math.ceil(measured / 0.05 - 1e-9) * 0.05
        return float(np.clip(stepped, c.tracking_margin_m, max(c.max_tracking_margin_m, c.tracking_margin_m)))

    async def _plan_again_if_blind(self, path: np.ndarray, view, now: float, may_ask: bool) -> bool:
        """After a plan is flown: record the cells its body would pass before the camera has
        looked at them (`companion.blind_sweep`), costed in later plans; and if there are
        `BLIND_REPLAN_CELLS` or more new ones (and `may_ask`: fewer than `BLIND_FOLLOW_UPS`
        plans in a row were made again for them), plan again at once, round them. A plan
        made round one set of blind cells can pass others (once, on PX4, under a shelf's
        corner); each new plan costs all found so far. The cells lie beyond the stopping
        distance, so the new plan comes in time, while this one is flown. (Planning again
        within the same cycle doubled the replan latency p95 on Trilha's SITL.) True when
        it asked for a plan."""
        if not self._shadows_apply() or self.config.blind_sweep_cost_per_m <= 0:
            return False
        found = await asyncio.to_thread(self._new_blind_cells, path, view,
                                        self.config.robot_radius_m + BLIND_SWEEP_MARGIN_M)
        if len(found) < BLIND_REPLAN_CELLS or not may_ask:
            return False
        self.log.blind_sweep_replans += 1
        centre = view.origin_m + (found.mean(axis=0) + 0.5) * view.resolution_m
        self.log.events.append(f"t={now:.1f}s: the plan's body would pass {len(found)} unseen cells "
                               f"(about {np.round(centre, 1).tolist()}) before the camera looks there: planning "
                               f"again, round them")
        self._need_plan.set()
        return True

    def _new_blind_cells(self, path: np.ndarray, view, sweep_m: float) -> np.ndarray:
        """The cells of `companion.blind_sweep.blind_cells` along `path` not yet costed;
        recorded (in `_blind`) for this and later plans."""
        with self._frames_lock:
            frames = list(self._recent_frames)
        if not frames:
            return np.zeros((0, 3), dtype=np.int64)
        c = self.config
        known, occupied = view.known_grid(), view.occupied_grid().occupied
        cells = blind_cells(path, self._yaw, known, occupied, view.origin_m, view.resolution_m,
                            Camera.of_frame(frames[-1]), sweep_m, self._committed_m(),
                            c.speed_m_s * YAW_LOOKAHEAD_S, c.horizon_m, frames[-BLIND_FRAMES:])
        if self._blind_shape != known.shape:
            self._blind, self._blind_shape = np.zeros(0, dtype=np.int64), known.shape
        if len(cells):
            flat = np.ravel_multi_index(cells.T, known.shape)
            new = ~np.isin(flat, self._blind)
            cells = cells[new]
            self._blind = np.union1d(self._blind, flat[new])
            self.log.blind_cells += len(cells)
        return cells

    def _committed_m(self) -> float:
        """How far along a new plan the vehicle goes whatever the plan: its stopping distance
        at the speed it flies now (not the cruise speed). A plan made as the vehicle turns
        back, nearly stopped, is not committed to the cells beside its start: on PX4 the
        cruise speed's 0.63 m left out the corner of a block hanging beside such a turn, and
        the climb under it hit the block (indoor-unstructured-3d, RRT-Connect 2, d9e1872)."""
        speed = float(np.linalg.norm(self.link.velocity_m_s))
        if not math.isfinite(speed):
            speed = self.config.speed_m_s
        return runway_needed_m(min(speed, self.config.speed_m_s), self.config.accel_m_s2)

    def _near_blind_cells(self, view, start: np.ndarray) -> np.ndarray:
        """The blind cells found so far (`companion.blind_sweep`), still unknown, within
        `BLIND_NEAR_M` of `start` but beyond the body's own place there: obstacles to a
        plan from `start`, as unseen shadows are (the margin ladder's last rung takes both
        as free).

        Why not a cost: the cost must leave the start free (`blind_zone_cost`), so it left
        out every blind cell within the planning radius of it, and a plan made as the
        vehicle turned back beside a block it had seen only in part climbed under that
        block's corner there (PX4, indoor-unstructured-3d, RRT-Connect 2, d9e1872). Near
        the start the camera cannot be made to look in time."""
        known = view.known_grid()
        if not len(self._blind) or self._blind_shape != known.shape or self.config.blind_sweep_cost_per_m <= 0:
            return np.zeros((0, 3), dtype=np.int64)
        cells = np.stack(np.unravel_index(self._blind, known.shape), axis=1)
        centres = view.origin_m + (cells + 0.5) * view.resolution_m
        distance = np.linalg.norm(centres - np.asarray(start, dtype=float), axis=1)
        near = (distance <= BLIND_NEAR_M) & (distance > self.config.robot_radius_m + view.resolution_m)
        cells = cells[near]
        return cells[~known[tuple(cells.T)]]

    def _blind_climb(self, view, start: np.ndarray) -> np.ndarray | None:
        """The robot-centre cells near `start` where the body's top would climb into space
        nobody has seen (`companion.blind_sweep.blind_climb_mask`), blocked for a plan from
        there (the margin ladder's last rung takes them as free, with the shadows); None
        when there are none. Worked out once per map snapshot and start."""
        cached = self._blind_climb_cached
        if cached is not None and cached[0] is view and np.array_equal(cached[1], start):
            return cached[2]
        c = self.config
        known = view.known_grid()
        res = view.resolution_m
        pad = np.array([BLIND_CLIMB_NEAR_M, BLIND_CLIMB_NEAR_M, 0.0])
        lo, hi = cell_window(view.origin_m, res, known.shape, np.asarray(start) - pad, np.asarray(start) + pad)
        hi[2] = known.shape[2]
        start_cell = np.floor((np.asarray(start) - view.origin_m) / res).astype(np.int64)
        mask = None
        if np.all(hi > lo) and 0 <= start_cell[2] < known.shape[2]:
            lo[2] = max(int(start_cell[2]), 0)
            window = tuple(slice(a, b) for a, b in zip(lo, hi))
            unseen = ~known[window]
            with self._frames_lock:
                frames = list(self._recent_frames)[::-BLIND_CLIMB_FRAME_STRIDE]
            if unseen.any() and frames:
                cells = np.argwhere(unseen)
                centres = view.origin_m + (cells + lo + 0.5) * res
                seen = np.zeros(len(cells), dtype=bool)
                for frame in frames:
                    seen |= seen_clear(frame, centres)
                unseen[tuple(cells[seen].T)] = False
            top_cells = int(math.ceil((c.robot_radius_m + BLIND_SWEEP_MARGIN_M) / res - 1e-9))
            local = blind_climb_mask(unseen, start_cell - lo, top_cells, BLIND_CLIMB_NEAR_M / res)
            if local.any():
                mask = np.zeros(known.shape, dtype=bool)
                mask[window] = local
        self._blind_climb_cached = (view, np.asarray(start, dtype=float).copy(), mask)
        return mask

    def _blind_sweep_cost(self, view, radius_m: float, start: np.ndarray) -> np.ndarray | None:
        """The planning cost of the blind cells found so far that the map does not know yet
        (free at `start`)."""
        known = view.known_grid()
        if not len(self._blind) or self._blind_shape != known.shape or self.config.blind_sweep_cost_per_m <= 0:
            return None
        cells = np.stack(np.unravel_index(self._blind, known.shape), axis=1)
        unknown = ~known[tuple(cells.T)]  # (seen since: the map decides)
        self._blind, cells = self._blind[unknown], cells[unknown]
        # Only near the start: blind cells are found along a plan's first `horizon_m`, and a
        # plan from further on finds its own (all of them cost 0.1 s per plan in a flight).
        pad = self.config.horizon_m + radius_m
        lo, hi = cell_window(view.origin_m, view.resolution_m, known.shape, np.asarray(start) - pad,
                             np.asarray(start) + pad)
        cells = cells[np.all((cells >= lo) & (cells < hi), axis=1)]
        return blind_zone_cost(cells, known.shape, view.origin_m, view.resolution_m, radius_m,
                               self.config.blind_sweep_cost_per_m, BLIND_COST_RAMP_M, start_m=start)

    def _plan_sync(self, start: np.ndarray, planner_name: str, swept=(), evade=(), movers: Movers | None = None,
                   heading: np.ndarray | None = None, runout: np.ndarray | None = None,
                   view=None, margin_m: float | None = None, shadowed: bool = True,
                   goal_m: np.ndarray | None = None, en_route: bool | None = None) -> "PlannedPath":
        """`_plan_once` with the rules for what the camera cannot look at near the start (the
        blind-climb mask, `_blind_climb`, and blind cells as obstacles, `_near_blind_cells`)
        and, where they leave no path, without them: they choose among routes, and must not
        box the vehicle in (on PX4, hovering under indoor-unstructured-3d's hanging block, 21
        plans failed with them, the vehicle "boxed in by what it has seen")."""
        args = (start, planner_name, swept, evade, movers, heading, runout, view, margin_m, shadowed, goal_m, en_route)
        self._near_rules_applied = False
        try:
            return self._plan_once(*args, near_rules=True)
        except PlanningError:
            if not self._near_rules_applied:
                raise
            return self._plan_once(*args, near_rules=False)

    def _plan_once(self, start: np.ndarray, planner_name: str, swept=(), evade=(), movers: Movers | None = None,
                   heading: np.ndarray | None = None, runout: np.ndarray | None = None,
                   view=None, margin_m: float | None = None, shadowed: bool = True,
                   goal_m: np.ndarray | None = None, en_route: bool | None = None,
                   near_rules: bool = True) -> "PlannedPath":
        """A path from `start` to the current goal in the map as it is now.

        `heading`: the velocity the vehicle will have at `start` (a replan in flight); the
        path then leaves `start` along it and bends into the plan (`blend_start`). If the
        plan turns back instead, the vehicle cannot: it needs its stopping distance. Then,
        if `runout` (the old trajectory's next metres from `start`) is still free, the
        path first stops along it and comes back to `start`; a turn on the spot at speed
        overshot towards what caused the replan (0.3 m, measured). `turn_back_points` says
        how many leading points are that run out and back, for a caller that finds the
        vehicle already stopped at `start`.

        `swept`: moving obstacles' predicted sweeps, planned around. `evade`: side-step
        points out of a moving obstacle's way; the path goes to the first one that is free
        (and off the sweep) before heading for the goal. `movers`: tracked obstacles where
        they are now and have been, whose voxels are taken out of the map (time handles them).
        `view`: what to read the map from (a `MapSnapshot`, so that frames integrate meanwhile).
        `margin_m`: the tracking margin to plan with (default: the flown trajectory's).
        `shadowed`: unseen space beside mapped obstacles counts as occupied (`unseen_shadow_m`).
        `goal_m`: where to plan to instead of the waypoint (a gap look's viewpoint).
        `en_route`: keep the en-route room from the area's sides (`en_route_insets`; default:
        when `shadowed`).
        """
        c = self.config
        view = view or self.map
        grid = self._planning_grid(view, movers, shadowed, start, near_blind=near_rules)
        blind_cost = self._unseen_climb_cost(start, view)
        lanes = mover_lane_cost(grid.shape, grid.origin_m, grid.resolution_m, movers.trail if movers else (),
                                c.robot_radius_m, c.mover_lane_cost_per_m, start)
        if lanes is not None:
            blind_cost = lanes if blind_cost is None else blind_cost + lanes
        if self._prefer_known:  # plans through unexplored space kept failing: cost it more
            unknown = (~view.known_grid()).astype(np.float32) * np.float32(UNKNOWN_COST_PER_M)
            blind_cost = unknown if blind_cost is None else blind_cost + unknown

        radius = self._planning_radius_m() if margin_m is None else c.robot_radius_m + margin_m
        if shadowed and self._shadows_apply():
            blind = self._blind_sweep_cost(view, radius, start)
            if blind is not None:
                blind_cost = blind if blind_cost is None else blind_cost + blind
        goal = self._goal_m() if goal_m is None else goal_m
        inset = self._walls_inset_m(en_route=shadowed if en_route is None else en_route)

        # (Not for a goal near and above the start: the way there has to climb.)
        goal_near = np.hypot(*(np.asarray(goal)[:2] - np.asarray(start)[:2])) <= BLIND_CLIMB_NEAR_M + 0.5
        climb_blocked = self._blind_climb(view, start) \
            if near_rules and shadowed and self._shadows_apply() and not goal_near else None
        self._near_rules_applied |= climb_blocked is not None

        def make(g, at):
            made = problem_from_grid(g, at, goal, radius, c.risk_zone_m,
                                     seed=c.seed * 1000 + len(self.log.plan_times_s), time_limit_s=c.plan_time_limit_s,
                                     extra_cost=blind_cost, clearance_cache=self._cache_for(shadowed),
                                     walls_inset_m=inset)
            if climb_blocked is None:
                return made
            return dataclasses.replace(made, occupied=made.occupied | climb_blocked)

        problem = make(with_moving_obstacles(grid, swept) if swept else grid, start)
        if not problem.points_free(goal)[0]:  # end within the goal tolerance rather than not at all
            cell = self._snapped_goal_cell(~problem.occupied, problem.cell_index(goal))
            if cell is not None:
                goal = problem.origin_m + (np.asarray(cell) + 0.5) * problem.resolution_m
                problem = dataclasses.replace(problem, goal=goal)
        if len(evade):
            static = make(grid, start)
            for target in evade:
                if static.points_free(target)[0] and problem.points_free(target)[0] \
                        and static.segment_free(start, target):
                    rest = self._plan_with_fallback(dataclasses.replace(problem, start=target), planner_name)
                    return PlannedPath(np.vstack([start, rest]))
            raise PlanningError("no_path", "no free side-step out of the moving obstacle's way")
        if not problem.points_free(start)[0]:
            # Conservative inflation (or a moving obstacle's sweep) can leave the vehicle's
            # own cell blocked: step to the nearest free cell first.
            start_free = nearest_free(problem, start, max_m=_start_step_m(swept))
            if start_free is None:
                raise PlanningError("invalid_start", "the vehicle is boxed in by what it has seen")
            problem = dataclasses.replace(problem, start=start_free)  # same inflated grid, new start
            return PlannedPath(np.vstack([start, self._plan_with_fallback(problem, planner_name)]))
        path = self._plan_with_fallback(problem, planner_name)
        if heading is None:
            return PlannedPath(path)
        speed = float(np.linalg.norm(heading))
        path = blend_start(problem, path, heading, blend_m=max(0.5, 1.5 * speed ** 2 / c.lateral_accel_m_s2))
        leaving = path[1] - path[0] if len(path) > 1 else heading
        if float(leaving @ heading) < 0 and runout is not None and len(runout) > 1 and problem.path_free(runout):
            return PlannedPath(np.vstack([runout, runout[-2::-1], path[1:]]), turn_back_points=2 * len(runout) - 2)
        return PlannedPath(path)

    def _path_clearance(self, path: np.ndarray, reach_m: float, movers: Movers | None) -> guard.Clearance:
        """Distances to what is mapped near `path` (less movers' trails, as the planning grid
        and the guard leave them out) and to the bounds' faces. With the trails in, a mover's
        lane read as a wall beside the path: the vehicle crawled across it at the slowest
        share of its speed, blind to the side the mover came back from (4 of 6 collisions in
        30 generated movers worlds, SITL x2, 8bce078)."""
        lo, hi = path.min(axis=0) - reach_m, path.max(axis=0) + reach_m
        centres = self.map.occupied_centres_near((lo + hi) / 2, float((hi - lo).max()) / 2)
        return guard.Clearance(self._without_mover_trails(centres, movers), self.map.resolution_m, *self._area_m())

    def _pushed_clear(self, path: np.ndarray, keep_points: int, now: float, movers: Movers | None = None) -> np.ndarray:
        """The path (after its first `keep_points`, a turn back's run-out) pushed out to the
        robot radius plus the measured tracking margin plus `PUSH_EXTRA_M` from what is
        mapped, where there is room (`companion.clearance_push`)."""
        c = self.config
        want = c.robot_radius_m + self._measured_margin_m(now) + PUSH_EXTRA_M
        head, rest = path[:keep_points], path[keep_points:]
        if len(rest) < 3:
            return path
        pushed = push_clear(rest, self._path_clearance(rest, want + 0.5, movers), want)
        return np.vstack([head, pushed]) if len(head) else pushed

    def _near_obstacle_speed_cap(self, path: np.ndarray, now: float, movers: Movers | None = None):
        """Per point of a path, the speed at which the vehicle's measured tracking error
        still fits in the clearance there: the cruise speed times (clearance beyond the
        robot radius, less 0.05 m) over the error's p95, from `NEAR_OBSTACLE_SPEED_SHARE`
        to 1. None while the error is unmeasured, or with `slow_near_obstacles` off.

        Why: a vehicle that lags its setpoint cuts the inside of a turn, and the error grows
        with speed. Round the end of a thin wall (a switchback's turn, a door frame) the
        turn is tight and its inside is the wall: Trilha's SITL with PX4's response (error
        p95 0.5-0.7 m) hit the wall end there in 2 of 2 generated switchbacks at 1 m/s.
        A vehicle that tracks within centimetres is hardly slowed, and one whose error does
        not shrink with speed is not slowed at all (`TrackingMonitor.slowing_helps`): on
        PX4 SIH that slowing made a third of indoor-unstructured-3d's cruise 0.5-0.8 m/s."""
        c = self.config
        error = self.tracking.percentile_m(now)
        if not c.slow_near_obstacles or error is None or len(path) < 2:
            return None
        # Hysteresis: once found not to help, slowing must shrink the error by 30% to resume.
        helps = self.tracking.slowing_helps(now, c.speed_m_s, by=0.85 if self._slowing_helps else 0.7)
        if helps != self._slowing_helps:
            self._slowing_helps = helps
            self.log.events.append(f"t={now:.1f}s: the vehicle's tracking error "
                                   f"{'shrinks' if helps else 'does not shrink'} at lower speed: "
                                   f"{'slowing' if helps else 'not slowing'} near obstacles")
        if not helps:
            return None
        error = max(error, 0.1)
        clearance = self._path_clearance(path, c.robot_radius_m + error + 1.0, movers)
        speed, radius = c.speed_m_s, c.robot_radius_m

        def cap(points: np.ndarray) -> np.ndarray:
            share = (clearance(points) - radius - 0.05) / error
            return speed * np.clip(share, NEAR_OBSTACLE_SPEED_SHARE, 1.0)

        return cap

    def _unseen_climb_cost(self, apex: np.ndarray, view=None) -> np.ndarray | None:
        """The planning cost of climbing blind from `apex` (`unseen_climb_cost`): per metre,
        the extra time of flying at `unseen_speed_share` of the cruise speed. The camera's
        vertical half-field comes from the last depth frame; None before the first one."""
        share = min(self.config.unseen_speed_share, 1.0)
        if share >= 1.0 or not self._recent_frames:
            return None
        frame = self._recent_frames[-1]
        _, fy, _, cy = (float(v) for v in frame.intrinsics)
        rows = frame.depth_m.shape[0]
        half_field_deg = math.degrees(math.atan(min(cy, rows - cy) / fy))
        view = view or self.map
        return unseen_climb_cost(view.known_grid(), view.origin_m, view.resolution_m, apex,
                                 max(half_field_deg - VIEW_PITCH_MARGIN_DEG, 0.0), 1.0 / max(share, 0.05) - 1.0)

    def _runout(self, t_s: float, speed_m_s: float) -> np.ndarray:
        """The trajectory's positions from trajectory time `t_s` over the distance the
        vehicle needs to stop from `speed_m_s` (with a fifth to spare)."""
        stop_m = 1.2 * speed_m_s ** 2 / (2 * self.config.accel_m_s2)
        pts, s, _ = self.trajectory.ahead(t_s)
        if s[-1] < stop_m:
            return pts[:1]  # the trajectory ends sooner: no runout to use
        end = int(np.searchsorted(s, stop_m))
        return pts[:end + 1]

    def _margins_with_a_route(self, start: np.ndarray, tries: list[tuple[float, bool, bool]], swept=(),
                              movers: Movers | None = None, view=None,
                              goal_m: np.ndarray | None = None) -> list[tuple[float, bool, bool]]:
        """Those of `tries` (tracking margin, with unseen shadows or not, with the en-route
        room from the area's sides or not) at which the map,
        as the planner will see it, joins `start` to the goal over face neighbours, in their
        order; the last one alone when none does, for the planner to fail on and the caller
        to report.

        Why: a sampling planner cannot tell "no route" from "not found yet" and spends its
        whole budget on a margin that closes the way (measured on PX4: two 2 s RRT-Connect
        timeouts at 0.50 m before a 0.40 m plan, 3.6 s with the vehicle stopped)."""
        c = self.config
        view = view or self.map
        snap = int(math.ceil(_start_step_m(swept) / view.resolution_m))  # as `_plan_sync` steps out
        goal = self._goal_m() if goal_m is None else goal_m
        routed: list[tuple[float, bool, bool]] = []
        # Grid by grid in the order tried (with unseen shadows, then without), and only as
        # far as a route is found: each grid is a clearance computation and one search,
        # widest-first, that answers all of its rungs (`widest_joined`).
        for shadowed, en_route in dict.fromkeys((t[1], t[2]) for t in tries):
            grid = self._planning_grid(view, movers, shadowed, start)
            if swept:
                grid = with_moving_obstacles(grid, swept)
            rung = [t for t in tries if (t[1], t[2]) == (shadowed, en_route)]
            cells = [grid.cell_of(p) for p in (start, goal)]
            inset = self._walls_inset_m(en_route=en_route)
            radii = [c.robot_radius_m + t[0] for t in rung]
            levels = free_levels(grid, radii, cache=self._cache_for(shadowed), walls_inset_m=inset)
            # Face neighbours: a way only through diagonal squeezes is none for a voxel walk.
            best = widest_joined(levels, cells[0], cells[1], snap_a_cells=snap, b_ball_cells=self._goal_snap_cells())
            if best:
                widest_m = sorted(radii)[best - 1]
                routed += [t for t, r in zip(rung, radii) if r <= widest_m + 1e-12]
            if routed:
                break
        return routed or tries[-1:]

    def _plan_with_fallback(self, problem, planner_name: str) -> np.ndarray:
        """The configured planner, then the fallback one; PlanningError if both find nothing.
        A planner that is its own fallback falls back on A* (exhaustive): RRT-Connect timed
        out in 2 s on PX4 in indoor-unstructured-3d where the map, labelled, showed a route."""
        planner = create(planner_name)
        try:
            return planner.plan(problem).path
        except PlanningError as first:
            fallback = self.config.fallback_planner
            if fallback == planner_name and planner_name != "astar":
                fallback = "astar"
            if not fallback or fallback == planner_name or first.status.value in ("invalid_start", "invalid_goal"):
                raise
            if first.exhaustive:
                raise  # an exhaustive search found none: a random one would spend its whole budget for nothing
            self.log.failsafes.append(f"planner {planner_name} failed ({first.status.value}: {first}); tried {fallback}")
            return create(fallback).plan(problem).path

    async def _planning_job(self) -> None:
        first = True
        failures_in_a_row = 0
        while not self._done.is_set():
            await self._need_plan.wait()
            self._need_plan.clear()
            blind_follow_ups, self._blind_follow_ups = self._blind_follow_ups, 0
            if not first:
                await self._bound_replan_rate()
                if self._done.is_set():
                    return
            # Plan from where the vehicle will be when the plan is ready; a held trajectory
            # (waiting, detouring, paused) stays where it is, so plan from there, at rest.
            held = self._detour_pending or self._waiting_since is not None or self.paused \
                or self._sensor_lost or self._map_lagging
            now = self.clock.now()
            asked = self._replan_asked
            lead_s = 0.0 if held else (max(asked[0] + asked[2] - now, 0.0) if asked else PLAN_LEAD_S)
            heading = runout = None
            if self.trajectory is not None:
                at_splice = self.trajectory.sample(now + lead_s - self.trajectory_t0)
                start, speed = at_splice.position_m, float(np.linalg.norm(at_splice.velocity_m_s))
                if not held and speed > 0.2:
                    heading = at_splice.velocity_m_s
                    runout = self._runout(now + lead_s - self.trajectory_t0, speed)
            elif self._guard_hold is not None:
                # The guard's hold: plan from it once the vehicle is there (or after 3 s); a plan
                # flown at once from a vehicle still drifting in tripped the guard again every
                # second (measured on PX4: 12 trips in 14 s at one wall).
                deadline = now + 3.0
                while (np.linalg.norm(self.link.position_m - self._guard_hold) > 0.25 and self.clock.now() < deadline
                       and not self._done.is_set()):
                    await self.clock.sleep(0.1)
                now = self.clock.now()
                start, speed = self._guard_hold.copy(), 0.0
            else:
                start, speed = self.link.position_m.copy(), 0.0
            name = self.config.planner if first else self.config.replanner
            swept, evade = (), ()
            moving, self._moving_plan = self._moving_plan, None
            if moving is not None:
                kind, track = moving
                swept = self.tracker.swept(now + lead_s)
                if kind == "evade":
                    clearance = track.radius_m + self.config.robot_radius_m + self._moving_margin(now) + 0.3
                    evade = evasion_targets(track, start, now + lead_s, clearance, **self._evasion_order(track, now))
            t0 = time.perf_counter()
            margin = self._measured_margin_m(now)
            target = self._gap_look.view_m if self._gap_look is not None and self._gap_look_phase == "fly" else None
            view, least = None, self._least_margin_m(now)
            try:
                # Plan on a snapshot: frames go on being integrated and checked meanwhile. Planning
                # under the map's lock held them back, and the map then lagged 1 s behind after
                # every long plan: a second stop (measured on PX4, indoor-unstructured-3d).
                async with self._map_lock:
                    view = await asyncio.to_thread(self.map.snapshot)
                movers = self.tracker.snapshot(now)
                least = self._least_margin_m(now)
                # Too tight for the margin the vehicle's tracking asks for: halfway down, then
                # the least margin, rather than not at all (the guard still watches); then
                # the area's sides at their least room; the last try takes unseen space
                # beside obstacles as free.
                shadowed = self._shadows_apply()
                tries = margin_ladder(margin, least, shadowed)
                t_route = time.perf_counter()
                if len(tries) > 1 and not len(evade):
                    routed = await asyncio.to_thread(self._margins_with_a_route, start, tries, swept,
                                                     movers, view, target)
                    if routed[0] != tries[0]:
                        self.log.events.append(f"t={now:.1f}s: the map shows no route with {_try_text(tries[0], shadowed)}: "
                                               f"planning with {_try_text(routed[0], shadowed)}")
                    tries = routed
                t_search = time.perf_counter()
                for i, (tried, shadow, en_route) in enumerate(tries):
                    try:
                        planned = await asyncio.to_thread(self._plan_sync, start, name, swept, evade,
                                                          movers, heading, runout, view, tried, shadow, target,
                                                          en_route)
                        planned_margin_m, planned_shadowed = tried, shadow
                        break
                    except PlanningError as exc:
                        if i == len(tries) - 1:  # (a goal near the floor may fit a smaller margin)
                            raise
                        self.log.events.append(f"t={now:.1f}s: no path with {_try_text(tries[i], shadowed)} "
                                               f"({exc.status.value}): planning with {_try_text(tries[i + 1], shadowed)}")
            except PlanningError as exc:
                self.log.plan_failures += 1
                self._hold_here()
                self._replan_asked = None
                self._detour_pending = False
                if target is not None:  # the way to a look closed meanwhile: it is not flown
                    self.log.events.append(f"t={now:.1f}s: no plan to the look's viewpoint ({exc}): not looking")
                    if self._gap_look is not None:
                        self._gap_looks_tried.append(self._gap_look)
                    self._gap_look = self._gap_look_phase = None
                    self._need_plan.set()
                    continue
                self.log.events.append(f"t={now:.1f}s: plan failed ({exc}); holding")
                failures_in_a_row += 1
                self._plan_failures_in_a_row = failures_in_a_row
                sealed = self._sealed_off(start) if failures_in_a_row in (1, 3) or \
                    failures_in_a_row % self.config.max_plan_failures == 0 else None
                if sealed is not None:
                    self._give_up_unreachable(now, f"{sealed} ({failures_in_a_row} plans failed, last: "
                                                   f"{exc.status.value})", reason="sealed")
                    return
                if failures_in_a_row >= 2 and view is not None and not len(evade) and not swept:
                    look, why_not = await asyncio.to_thread(self._find_gap_look, start, least, view, movers)
                    if look is None and why_not != self._gap_look_why_not:
                        self.log.events.append(f"t={now:.1f}s: nothing to go and look at: {why_not}")
                    self._gap_look_why_not = why_not
                    if look is not None:
                        self._gap_look, self._gap_look_phase, self._gap_look_trajectory = look, "fly", None
                        self._gap_look_until = now + GAP_LOOK_FLIGHT_S
                        self.log.gap_looks += 1
                        self.log.events.append(
                            f"t={now:.1f}s: no plan fits, but the route may run through unseen space at "
                            f"{np.round(look.look_at_m, 2).tolist()}: flying to "
                            f"{np.round(look.view_m, 2).tolist()} to look at it")
                        self._need_plan.set()
                        continue
                if failures_in_a_row % self.config.max_plan_failures == 0:
                    self.log.events.append(f"t={now:.1f}s: {failures_in_a_row} plans failed in a row, but the known "
                                           f"map shows a route: planning on, preferring known-free space")
                    self._prefer_known = True
                await self.clock.sleep(0.5)
                self._need_plan.set()
                continue
            t_after = time.perf_counter()
            self.log.plan_times_s.append(t_after - t0)
            self.log.margins_m.append(round(planned_margin_m, 3))
            failures_in_a_row = self._plan_failures_in_a_row = 0
            late = held or self.clock.now() > now + lead_s  # the vehicle is held at the splice point
            # Already held at the splice point: no stopping distance to fly.
            path = planned.path[planned.turn_back_points:] if late else planned.path
            if moving is None and self.config.push_clear:  # (a detour keeps off a mover's sweep, which this cannot see)
                path = await asyncio.to_thread(self._pushed_clear, path, 0 if late else planned.turn_back_points, now,
                                               movers)
            if late and self.trajectory is not None:
                # A stall brakes along the old trajectory past the splice point (`_braking_rate`):
                # the new one starts where that left the setpoint.
                path = _from_braked(self.trajectory.sample(self.clock.now() - self.trajectory_t0).position_m, path)
            cap = await asyncio.to_thread(self._near_obstacle_speed_cap, path, now, movers)
            traj = time_parametrise(path, speed_m_s=self.config.speed_m_s, accel_m_s2=self.config.accel_m_s2,
                                    lateral_accel_m_s2=self.config.lateral_accel_m_s2,
                                    start_speed_m_s=0.0 if late else speed, speed_cap=cap)
            self.log.plan_phases_s.append((t_search - t_route, t_after - t_search, time.perf_counter() - t_after))
            self.log.planned_lengths_m.append(float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()))
            if not self.log.first_path_m:
                self.log.first_path_m = np.round(path, 3).tolist()
            if not first:
                self.log.replans += 1
                self.log.replan_times_s.append(round(self.clock.now(), 3))
            first = False
            # Splice: the new trajectory starts where the old one is `lead_s` after the plan
            # began, and the old one is followed until then; a late plan found the vehicle
            # held there, so it starts now, from rest.
            published = self.clock.now()
            self._margin_m = planned_margin_m  # the new trajectory's checks keep it (`_planning_radius_m`)
            if late or self.trajectory is None:
                self.trajectory, self.trajectory_t0 = traj, published
            else:
                old, old_t0 = self.trajectory, self.trajectory_t0
                self.trajectory = splice(old, published - old_t0, now + lead_s - old_t0, traj)
                self.trajectory_t0 = published
            if len(evade) and len(path) > 1:  # the side taken is kept while it stays free (`_evasion_order`)
                self._evaded = (moving[1].id, path[1] - path[0], now)
            self.hold_point = None
            self._guard_hold = None
            self._replan_asked = None
            self._detour_pending = False
            self._hold_yaw_track = ()
            if target is not None and self._gap_look is not None:
                self._gap_look_trajectory = self.trajectory
            self._trajectory_answers_wall = asked[1] if asked else None
            if self.log.cruise_start_s is None:
                self.log.cruise_start_s = self.trajectory_t0
            with self._frames_lock:
                recent = list(self._recent_frames)
            for frame in recent:
                self._mark_seen(frame)
            self._publish()
            if planned_shadowed and view is not None:
                if await self._plan_again_if_blind(path, view, published, may_ask=blind_follow_ups < BLIND_FOLLOW_UPS):
                    self._blind_follow_ups = blind_follow_ups + 1

    async def _bound_replan_rate(self) -> None:
        """At most `max_replans_per_minute` replans in any 60 s: when the bound bites, hold
        where the vehicle is until the oldest of them is a minute old, with an event. From
        half the bound on, plans cost unexplored space more (`_prefer_known`): a storm of
        replans is the camera refuting routes through space it had not seen."""
        c = self.config
        now = self.clock.now()
        recent = [t for t in self.log.replan_times_s if now - t < 60.0]
        if len(recent) >= c.max_replans_per_minute // 2 and not self._prefer_known:
            self._prefer_known = True
            self.log.events.append(f"t={now:.1f}s: {len(recent)} replans in the last minute: preferring "
                                   f"known-free space")
        if len(recent) < c.max_replans_per_minute:
            return
        until = recent[-c.max_replans_per_minute] + 60.0
        self.log.events.append(f"t={now:.1f}s: replan rate bound: {len(recent)} replans in the last minute; "
                               f"holding {until - now:.1f} s before the next")
        self.log.rate_bound_holds += 1
        self._hold_here()
        self._rate_bound_until = until
        try:
            while self.clock.now() < until and not self._done.is_set():
                await self.clock.sleep(0.1)
        finally:
            self._rate_bound_until = None

    def _hold_here(self) -> None:
        """Hold where the vehicle is, moved out from what is mapped near it where there is
        room (`_roomy_hold`), or at the guard's hold point while that stands."""
        self.trajectory = None
        self.hold_point = self._roomy_hold(self.link.position_m.copy()) if self._guard_hold is None \
            else self._guard_hold.copy()
        self._publish()

    def _roomy_hold(self, position: np.ndarray) -> np.ndarray:
        """`position` pushed out, by at most `HOLD_PUSH_MAX_M`, to the robot radius plus the
        measured tracking margin plus `PUSH_EXTRA_M` from mapped obstacles and the area's
        faces, as paths are pushed (`_pushed_clear`).

        Why: a vehicle waits where it is for a plan, sometimes for seconds, and its estimate
        wanders meanwhile: PX4 SIH held 0.4-0.5 m (beyond its radius) from a column for 10 s
        while the map's frame moved 0.66 m against the truth, and hit it (indoor-unstructured-3d,
        judged at the truth, at 81ffdfb)."""
        c = self.config
        if not np.all(np.isfinite(position)):
            return position
        now = self.clock.now()
        want = c.robot_radius_m + self._measured_margin_m(now) + PUSH_EXTRA_M
        centres = self._obstacle_centres_near(position, guard.hold_reach_m(want, HOLD_PUSH_MAX_M) + self.map.resolution_m,
                                              now)
        held = guard.pushed_out(position, centres, self.map.resolution_m, want, max_move_m=HOLD_PUSH_MAX_M)
        if np.linalg.norm(held - position) > 0.05:
            self.log.events.append(f"t={self.clock.now():.1f}s: holding {np.linalg.norm(held - position):.2f} m "
                                   f"further from what is mapped, at {np.round(held, 2).tolist()}")
        return held

    # --- setpoints -------------------------------------------------------------------

    def _moving_margin(self, now: float) -> float:
        """The clearance kept from a moving obstacle's prediction, beyond both radii: the
        configured margin (or the risk zone), plus how far this vehicle strays from its
        setpoints while it flies (p95, at most `max_tracking_margin_m`). Predictions are
        checked against the timed trajectory, and a vehicle that lags it crosses a mover's
        lane later than planned: on PX4 (along-track p5 -0.33 m) a sphere crossing at
        0.8 m/s passed 0.016 m from the robot with no conflict predicted at 0.3 m
        (indoor-dynamic-3d rrtconnect seed 2, 75ff7df)."""
        c = self.config
        base = max(c.dynamic_margin_m, c.risk_zone_m)
        strays = self.tracking.percentile_m(now, speeds_m_s=(MOVING_ABOVE_M_S, np.inf))
        return base + (0.0 if strays is None else float(min(strays, c.max_tracking_margin_m)))

    def _give_way(self, now: float) -> bool:
        """Deal with moving obstacles predicted to cross the timed trajectory.

        Wait (the trajectory brakes to a stop, `_held`) if the point where the vehicle is stays clear of
        the prediction; if the obstacle is coming at that point, side-step out of its way
        and replan around its sweep; a wait that lasts too long replans around it too.
        Returns True while the trajectory is held.
        """
        if self._detour_pending:  # a detour is being planned: hold meanwhile
            return True
        r, margin = self.config.robot_radius_m, self._moving_margin(now)
        # A held trajectory resumes from its held rate within the acceleration limit.
        held = self._held_trajectory is self.trajectory and self.config.look_along_lanes
        resume = self._held_rate if held else 1.0
        ramp_s = (1.0 - resume) * self.config.speed_m_s / self.config.accel_m_s2 if held else 0.0
        track = self.tracker.conflict(self.trajectory, self.trajectory_t0, now, r, margin,
                                      resume_from_rate=resume, ramp_s=ramp_s, anywhere_up_to=held)
        if track is None:
            if self._waiting_since is not None:
                self.log.waited_s += now - self._waiting_since
                waited = self.tracker.tracks.get(self._waiting_for)
                if waited is not None:
                    self.log.events.append(f"t={now:.1f}s: moving obstacle {self._waiting_for} passed: continuing"
                                           f"{self._track_text(waited, now)}")
                elif not self.config.look_along_lanes:
                    self.log.events.append(f"t={now:.1f}s: moving obstacle {self._waiting_for} is no longer "
                                           f"tracked: continuing")
                else:
                    # Out of view is not passed: it went where the camera does not look, and
                    # may be coming still. Its lane is looked along again before crossing.
                    self.log.events.append(f"t={now:.1f}s: moving obstacle {self._waiting_for} went out of view")
                    self._lanes_cleared.pop(self._waiting_for, None)
                    if self._look is not None and self._look[0].id == self._waiting_for:
                        self._look = None
                self._waiting_since = None
            return False
        # Waiting is only worth it if the obstacle will not come to where the vehicle waits
        # within as long as it would wait: anywhere from where it is to where it stops.
        threat = None
        for point in self._braking_points_m():
            threat = self.tracker.threatens(point, now, r, margin, lookahead_s=self.config.max_wait_s)
            if threat is not None:
                break
        if threat is not None:
            self._side_step(threat, now, "the vehicle")
        elif self._waiting_since is None:
            self._waiting_since = now
            self.log.waits += 1
            self._waiting_for = track.id
            self.log.events.append(f"t={now:.1f}s: moving obstacle {track.id} will cross the path: waiting")
        elif now - self._waiting_since > self.config.max_wait_s:
            self.log.events.append(f"t={now:.1f}s: obstacle {track.id} does not clear: replanning around it")
            self.log.detours += 1
            self._end_wait(now)
            self._moving_plan, self._detour_pending = ("avoid", track), True
            self._need_plan.set()
        return True  # hold the trajectory (`_held`)

    def _braking_points_m(self) -> list[np.ndarray]:
        """Where the vehicle is, and points 0.2 m apart on to where it would stop from its
        velocity now (`runway_needed_m`: braking at the acceleration limit after a latency).

        Why: a wait was chosen because the spot where the vehicle was stayed clear of a mover,
        while it was crossing the mover's lane at 0.9 m/s; it stopped 0.3 m on, in the lane
        (PX4 SIH, indoor-dynamic-3d, astar, at 5815442)."""
        position = np.asarray(self.link.position_m, dtype=float)
        velocity = np.asarray(self.link.velocity_m_s, dtype=float)
        speed = float(np.linalg.norm(velocity))
        if speed <= 0.05:
            return [position]
        runway_m = runway_needed_m(speed, self.config.accel_m_s2)
        steps = int(math.ceil(runway_m / 0.2))
        return list(guard.course(position, velocity, runway_m / speed, samples=steps + 1))

    @staticmethod
    def _track_text(track, now: float) -> str:
        """Where a track was last seen, how long ago and how it moved then, for an event: the
        give-way decisions are judged afterwards by it (a mover called passed came back from a
        bounce off a side, on PX4, twice in 12 flights)."""
        seen_s, at = track.history[-1]
        v = track.velocity_m_s
        return (f" (last seen {now - seen_s:.1f} s ago at {np.round(at, 2).tolist()}, "
                f"moving {np.round(v, 2).tolist()} m/s over {len(track.history)} sightings)")

    def _evade_while_held(self, now: float) -> None:
        """A trajectory held for a stall is not checked for conflicts along it (`_give_way`):
        the vehicle is not going along it. Where it stands is checked: a tracked mover coming
        at it there is side-stepped, as `_give_way` does."""
        if self._detour_pending or not self.tracker.tracks:
            return
        r, margin = self.config.robot_radius_m, self._moving_margin(now)
        threat = self.tracker.threatens(self.link.position_m, now, r, margin, lookahead_s=HOLD_THREAT_LOOKAHEAD_S)
        if threat is not None:
            self._side_step(threat, now, "the held vehicle")

    def _evasion_order(self, track, now: float) -> dict:
        """How `evasion_targets` orders the side-steps out of `track`'s way: soonest reached
        from the vehicle's velocity first, the side last taken from the same track (within
        `EVASION_KEPT_S`) before that."""
        kept = self._evaded
        prefer = kept[1] if kept is not None and kept[0] == track.id and now - kept[2] < EVASION_KEPT_S else None
        return dict(velocity_m_s=np.asarray(self.link.velocity_m_s, dtype=float), accel_m_s2=self.config.accel_m_s2,
                    prefer_direction=prefer)

    def _side_step(self, threat, now: float, what: str) -> None:
        """Ask the planning job for a side-step out of `threat`'s way (held meanwhile)."""
        self.log.events.append(f"t={now:.1f}s: moving obstacle {threat.id} is coming at {what}: side-stepping")
        self.log.detours += 1
        self._end_wait(now)
        self._moving_plan, self._detour_pending = ("evade", threat), True
        self._need_plan.set()

    def _look_along_lane(self, now: float) -> Reference | None:
        """Brake short of a lost mover's lane that the trajectory is about to enter, turn to
        look along it both ways (`companion.lane_look`), then go on; None when there is
        nothing to look at (or it is done). A mover seen again meanwhile is the give-way
        logic's (`_give_way`), which runs first."""
        c = self.config
        if not c.look_along_lanes:
            return None
        r, margin = c.robot_radius_m, self._moving_margin(now)
        if self._look is None:
            lanes = self.tracker.lost_lanes(now, c.lane_memory_s)
            if not lanes:
                return None
            look_ahead_s = self._lane_look_ahead_s()
            tau = now - self.trajectory_t0
            ahead = np.array([self.trajectory.sample(tau + dt).position_m
                              for dt in np.arange(0.0, look_ahead_s + 1e-9, 0.1)])
            lane = lane_look.lane_ahead(ahead, self.link.position_m, lanes, r, margin, self._lanes_cleared, now)
            if lane is None:
                return None
            self._look = [lane, now, None]
            self.log.lane_looks += 1
            self.log.events.append(f"t={now:.1f}s: the path enters the lane of moving obstacle {lane.id}, out of "
                                   f"view for {now - lane.last_seen_s:.1f}s: stopping to look along it")
        lane, began, schedule = self._look
        held = self._held(now, braking=True, stalled=False)
        if held.frozen_at_s is None:
            return held  # braking
        if schedule is None:
            schedule = self._look[2] = lane_look.look_schedule(now, self._yaw, lane)
        seen = self.tracker.lanes.get(lane.id)
        track = self.tracker.tracks.get(lane.id)
        # In view and tracked well enough for the give-way logic to judge it (a velocity).
        in_view = track is not None and len(track.history) >= 3 and now - track.history[-1][0] <= 0.5
        if not in_view and seen is not None and seen.last_seen_s > schedule[0][0]:
            # It was seen during the look (and given way to) and is out of view again: look
            # again from here rather than cross on the look from before.
            self._look = [seen, now, None]
            schedule = self._look[2] = lane_look.look_schedule(now, self._yaw, seen)
            lane = seen
        if in_view or now >= schedule[-1][0]:  # (in view, the give-way logic has it)
            self._lanes_cleared[lane.id] = now + lane_look.cleared_for_s(lane, r, margin, c.speed_m_s,
                                                                          self._lane_look_ahead_s())
            self.log.waited_s += now - began
            self.log.events.append(f"t={now:.1f}s: looked along the lane of moving obstacle {lane.id}: crossing")
            self._look = None
            return None
        return dataclasses.replace(held, yaw_track=schedule)

    def _lane_look_ahead_s(self) -> float:
        """How far ahead (s) a lane is looked for: time to brake to a stop, and a second more."""
        c = self.config
        return c.speed_m_s / c.accel_m_s2 + 1.5

    def _end_wait(self, now: float) -> None:
        if self._waiting_since is not None:
            self.log.waited_s += now - self._waiting_since
            self._waiting_since = None

    def _sensors_lost(self, now: float) -> bool:
        """Hold while the depth stream is silent: flying on into what it cannot see is unsafe."""
        lost = now - self._last_frame_t > self.config.sensor_timeout_s
        if lost and not self._sensor_lost:
            self.log.failsafes.append(f"t={now:.1f}s: sensor stream lost: holding")
        elif self._sensor_lost and not lost:
            self.log.events.append(f"t={now:.1f}s: sensor stream back: continuing")
        self._sensor_lost = lost
        return lost

    def _map_lags(self, now: float) -> bool:
        """Frames arrive but the map is behind them (an overloaded machine): do not fly on blind."""
        lagging = not self._sensor_lost and now - self._mapped_frame_t > self.config.sensor_timeout_s
        if lagging and not self._map_lagging:
            behind = ("has no frame mapped yet" if not math.isfinite(self._mapped_frame_t)
                      else f"lags {now - self._mapped_frame_t:.1f}s behind")
            self.log.events.append(f"t={now:.1f}s: the map {behind}: holding")
        self._map_lagging = lagging
        return lagging

    def _behind(self, now: float) -> bool:
        """The vehicle trails its setpoint by more than `max_lead_m`, until it is back within
        half of it or within its own p95 tracking error (at most 90% of the limit), as close
        as it holds a fixed setpoint: PX4 SIH wanders 0.3-0.5 m round one, and waiting for it
        to come within 0.375 m held a trajectory for 5 s (indoor-simple-3d)."""
        lead = float(np.linalg.norm(self.trajectory.sample(now - self.trajectory_t0).position_m - self.link.position_m))
        limit = self.config.max_lead_m
        if self._vehicle_behind:
            error = self.tracking.percentile_m(now)
            back_within = max(limit / 2, min(error if error is not None else 0.0, 0.9 * limit))
            behind = lead > back_within
        else:
            behind = lead > limit
        if behind and not self._vehicle_behind:
            self.log.lead_holds += 1
            self._behind_since = now
        self._vehicle_behind, self._lead_m = behind, lead
        return behind

    def _replan_if_stuck_behind(self, now: float) -> bool:
        """After `behind_replan_s` of waiting for a vehicle that does not catch up (something
        the map does not show, a setpoint the autopilot refuses), plan from where it is:
        waiting on would hold it there for good, silently. True when it did."""
        if now - self._behind_since <= self.config.behind_replan_s or self._need_plan.is_set():
            return False
        self.log.events.append(f"t={now:.1f}s: the vehicle has not caught up with its setpoint "
                               f"({self._lead_m:.2f} m) for {now - self._behind_since:.1f} s: replanning from where it is")
        self._replan_from_here()
        return True

    def _stall(self, now: float) -> str | None:
        """Why the trajectory's clock stops, if it does: "brake" (sensors lost, map lagging,
        an operator's hold, or a replan that is late: the vehicle stops along the trajectory
        from where the new plan will start) or "behind" (the vehicle fell behind: the
        trajectory waits where it is for it)."""
        if self._sensors_lost(now) or self._map_lags(now) or self.paused:
            return "brake"
        if self._behind(now):
            return None if self._replan_if_stuck_behind(now) else "behind"  # replanned: the hold point is the reference
        if self._replan_asked is not None and now > self._replan_asked[0] + self._replan_asked[2]:
            return "brake"
        return None

    def _braking_rate(self, now: float, flying_rate: float) -> float:
        """The rate trajectory time runs at, `now`, in a hold that brakes: down to 0 so that
        the setpoint decelerates at `accel_m_s2` along the trajectory, from the speed it had
        (the trajectory's at `flying_rate`) when the braking began.

        Why not stop its clock at once: a setpoint that goes from 1 m/s to rest in one step
        left PX4 0.5-0.7 m beyond it (p95 0.62 m from a held setpoint at speed factor 2,
        0.70 m in real time), the wrong way, toward what the replan was for; PX4 follows a
        setpoint that slows within its acceleration like any other (0.3 m). The lead a
        replan is given leaves room for this stop (`_plan_lead_s`)."""
        if self._brake_from is None:
            speed = float(np.linalg.norm(self.trajectory.sample(now - self.trajectory_t0).velocity_m_s))
            self._brake_from = (now, speed * float(np.clip(flying_rate, 0.0, 1.0)))
        started, speed = self._brake_from
        wanted = speed - self.config.accel_m_s2 * (now - started)
        if wanted <= 0.05:
            return 0.0
        here = float(np.linalg.norm(self.trajectory.sample(now - self.trajectory_t0).velocity_m_s))
        return float(np.clip(wanted / max(here, 1e-6), 0.0, 1.0))

    def _reference(self) -> Reference:
        """What the setpoints follow now: the trajectory, the trajectory held (stalled or
        giving way), or a hold point. Runs on the event loop, the only writer of this state."""
        now = self.clock.now()
        self._settle_rate(now)
        self._note_height_band(now)
        last, self._last_tick = self._last_tick, now
        if last is not None and self.trajectory is not None and self._held_trajectory is self.trajectory:
            # Since the last tick, trajectory time ran at the rate that tick published: catch
            # up before anything decides on where the trajectory is now.
            self.trajectory_t0 += (now - last) * (1.0 - self._held_rate)
            if self._held_stalled:
                self.log.stalled_s += now - last
        stall = self._stall(now) if self.trajectory is not None else None  # (it may replan: no trajectory)
        if stall is not None:
            self._evade_while_held(now)
            return self._held(now, braking=stall == "brake", stalled=True)
        if self.trajectory is None:
            self._last_tick = None
            self._end_hold()
            p = self.hold_point if self.hold_point is not None else self.link.position_m.copy()
            aside = self._step_aside(p, now)
            if aside is not None:
                p = self.hold_point = aside
            return Reference(hold_point_m=p, yaw_deg=self._yaw, yaw_track=self._hold_yaw_track)
        if self._give_way(now):
            return self._held(now, braking=True, stalled=False)
        look = self._look_along_lane(now)
        if look is not None:
            return look
        self._end_hold()
        self._rate, self._rate_since = self._runway_rate(now), now
        reference = Reference(self.trajectory, self.trajectory_t0, yaw_deg=self._yaw,
                              answers_frame_wall=self._trajectory_answers_wall, rate=self._rate, anchor_s=now)
        _, velocity, yaw = reference.setpoint(now)
        if np.linalg.norm(velocity[:2]) > 0.2:
            self._yaw = yaw
        return reference

    def _held(self, now: float, braking: bool, stalled: bool) -> Reference:
        """The trajectory held: braking to a stop along it (`_braking_rate`), or stopped where
        it is. `stalled`: the time counts as stalled (a wait for a mover is on purpose)."""
        if self._held_trajectory is not self.trajectory:  # a hold begins: it was flying
            self._brake_from = None
            flying_rate = self._rate_smoothed if math.isfinite(self._rate_smoothed) else 1.0
        else:
            flying_rate = self._held_rate
        rate = self._braking_rate(now, flying_rate) if braking else 0.0
        if not braking:
            self._brake_from = None
        self._held_rate, self._held_trajectory, self._held_stalled = rate, self.trajectory, stalled
        if rate > 0.0:
            return Reference(self.trajectory, self.trajectory_t0, yaw_deg=self._yaw, rate=rate, anchor_s=now,
                             answers_frame_wall=self._trajectory_answers_wall)
        return Reference(self.trajectory, self.trajectory_t0, now - self.trajectory_t0, yaw_deg=self._yaw,
                         answers_frame_wall=self._trajectory_answers_wall)

    def _end_hold(self) -> None:
        """Leave a hold of the trajectory, if there was one. The same trajectory goes on: it
        picks up speed within the acceleration limit (`_runway_rate` smooths its rate from
        here), not in one step."""
        if self._held_trajectory is not None and self._held_trajectory is self.trajectory:
            self._rate_smoothed = min(self._rate_smoothed, self._held_rate)
        self._brake_from, self._held_rate, self._held_trajectory, self._held_stalled = None, 1.0, None, False

    def _settle_rate(self, now: float) -> None:
        """Shift the trajectory's clock by what the last slowed-down stretch did not fly, so
        that trajectory time stays `now - trajectory_t0`; then forget the rate (a hold, a
        new trajectory or the next tick sets it again)."""
        if self._rate_since is not None and self.trajectory is self._rate_trajectory:
            lost_s = (now - self._rate_since) * (1.0 - self._rate)
            self.trajectory_t0 += lost_s
            self.log.slowed_for_unseen_s += lost_s
        self._rate, self._rate_since, self._rate_trajectory = 1.0, None, self.trajectory

    def _runway_rate(self, now: float) -> float:
        """How fast trajectory time may run (`unseen_speed_share`..1) so that the vehicle
        can stop within the space along its path that the camera has seen free. Unknown
        space counts as free for planning, but a wall hidden there (round a turn) was met
        at full speed, too late to stop (measured: a collision, indoor-unstructured-3d).
        """
        c = self.config
        traj, tau = self.trajectory, now - self.trajectory_t0
        here = traj.sample(tau)
        speed = float(np.linalg.norm(here.velocity_m_s))
        if not math.isfinite(self._rate_smoothed):
            self._rate_smoothed = 1.0  # never carry a broken rate on
        if not math.isfinite(speed) or speed < 0.05:
            return 1.0
        pts, s, i0 = traj.ahead(tau)
        within = s <= runway_needed_m(speed, c.accel_m_s2) + c.resolution_m
        # Where the vehicle's body is now nothing else can be: the stopping distance counts
        # from the edge of it (a path leaving its hover upwards is not flown blind there).
        seen = np.linalg.norm(pts - self.link.position_m, axis=1) <= c.robot_radius_m
        seen[0] = True
        with self._seen_lock:
            marks = self._seen if self._seen_for is traj else None
        if marks is not None:
            seen[1:] |= marks[i0:]
        unknown = np.flatnonzero(~seen[within] & (self.map.state(pts[within]) == UNKNOWN))
        target = 1.0
        if len(unknown):
            # The speed flown must stop within what is seen (its latency run at that speed,
            # not at the trajectory's nominal one).
            allowed = runway_speed_m_s(float(s[within][unknown[0]]), c.accel_m_s2)
            target = float(np.clip(allowed / speed, min(c.unseen_speed_share, 1.0), 1.0))
        # Change speed within the acceleration limit, not in one step.
        step = c.accel_m_s2 * (1.0 / c.setpoint_rate_hz) / speed
        self._rate_smoothed = float(np.clip(target, self._rate_smoothed - step, self._rate_smoothed + step))
        return self._rate_smoothed

    def _setpoint(self) -> tuple[np.ndarray, np.ndarray, float]:
        """The setpoint the stream would send now (position, velocity, yaw; ENU)."""
        return self._reference().setpoint(self.clock.now())

    def _publish(self) -> None:
        """Hand the stream the current reference (every tick, and at once on a new plan)."""
        stream = self._stream
        if stream is None:
            return
        held_s = stream.held_for_s()
        if held_s > 0 and self.trajectory is not None:
            # The stream held on its own while this loop was silent: resume from there.
            self.trajectory_t0 += held_s
            self.log.stalled_s += held_s
            self.log.events.append(f"t={self.clock.now():.1f}s: the decision loop was silent for {held_s:.2f}s: "
                                   f"the setpoint stream held meanwhile")
        stream.publish(self._reference())

    def _on_sent(self, wall_s: float, vehicle_s: float, reference: Reference) -> None:
        """The stream's log of each setpoint sent; runs on the stream's thread (appends only)."""
        answers = reference.answers_frame_wall
        if answers is not None and answers != self._last_answered_wall:
            self._last_answered_wall = answers
            self.log.replan_latencies_s.append(wall_s - answers)
        self.log.setpoint_wall_s.append(wall_s)
        self.log.setpoint_vehicle_s.append(vehicle_s)
        self.log.track.append((vehicle_s, *map(float, self.link.position_m)))
        position, velocity, _ = reference.setpoint(vehicle_s)
        kind = 2 if reference.trajectory is None else (1 if reference.frozen_at_s is not None else 0)
        self.tracking.add(vehicle_s, position, self.link.position_m, float(np.linalg.norm(velocity)))
        self.log.setpoints.append((vehicle_s, *map(float, position), *map(float, velocity), kind))
        offset, sent_velocity = self._last_sent
        self.log.sent.append((*map(float, offset), *map(float, sent_velocity)))

    def _send_setpoint(self, position_m, velocity_m_s, yaw_deg: float, acceleration_m_s2=None) -> None:
        """The stream's send: the setpoint with the outer loop's correction (stream thread)."""
        now, position, velocity = self.clock.now(), self.link.position_m, self.link.velocity_m_s
        corrected = self._corrector(now, position_m, position, velocity_m_s)
        if self.config.velocity_bias_feed_forward:
            self._velocity_bias.add(now, position, velocity)
            bias = np.array(self._velocity_bias.bias_m_s(now), dtype=float)
            if self._touching_down:
                # (the descent's own speed down goes out as it is: PX4's land detector waits for
                # a descent asked for, and a vertical bias taken out of 0.3 m/s left it 0 or
                # up: no landing detected in 8 s at the estimate's 0.6 m over the ground)
                bias[2] = 0.0
            velocity_m_s = np.asarray(velocity_m_s, dtype=float) - bias
        self._last_sent = (np.asarray(corrected, dtype=float) - np.asarray(position_m, dtype=float),
                           np.asarray(velocity_m_s, dtype=float))
        self.link.send_setpoint_blocking(corrected, velocity_m_s, yaw_deg, acceleration_m_s2)

    def _guard(self, now: float) -> None:
        """Hold the vehicle away from a mapped obstacle that it is at, or about to be at
        (`companion.guard`), and replan from there. The planned path kept its margin; this is
        for a vehicle that does not keep to it."""
        c = self.config
        if not c.guard or self.log.cruise_start_s is None or self._guard_hold is not None:
            return  # off, not cruising yet, or already holding where it is safe
        position, velocity = self.link.position_m.copy(), self.link.velocity_m_s.copy()
        if not (np.all(np.isfinite(position)) and np.all(np.isfinite(velocity))):
            return
        # Trip inside the margin the plan kept (or every plan near a wall trips it: measured,
        # 34 trips in one PX4 flight planned with 0.2 m), and hold out beyond that margin, as
        # far as paths are pushed (a vehicle held at the margin's edge sat 0.26 m nearer the
        # wall than its hold point, where its velocity estimate's bias left it: 0.04 m clear).
        trip_m = max(GUARD_LEAST_TRIP_M, min(c.guard_trip_margin_m, self._margin_m - 0.1))
        hold_m = max(self._margin_m, trip_m + 0.05) + PUSH_EXTRA_M
        # (what the course ahead comes near, and what the hold, up to 1 m away, has round it)
        reach = max(float(np.linalg.norm(velocity)) * c.guard_lookahead_s + c.robot_radius_m + 1.0,
                    guard.hold_reach_m(c.robot_radius_m + hold_m) + self.map.resolution_m)
        centres = self._obstacle_centres_near(position, reach, now)
        verdict = guard.check(position, velocity, centres, self.map.resolution_m, c.robot_radius_m,
                              trip_m, hold_m, c.guard_lookahead_s)
        if verdict.escape_point_m is None or self._hold_is_useless(position, verdict):
            return
        self.log.guard_trips += 1
        self.log.failsafes.append(f"t={now:.1f}s: guard: the vehicle at {np.round(position, 2).tolist()} "
                                  f"({float(np.linalg.norm(velocity)):.2f} m/s) comes {verdict.clearance_m:.2f} m "
                                  f"from a mapped obstacle: holding at {np.round(verdict.escape_point_m, 2).tolist()} "
                                  f"and replanning")
        self._guard_hold = verdict.escape_point_m.copy()
        self._replan_asked, self._detour_pending, self._moving_plan = None, False, None
        self._vehicle_behind, self._behind_since = False, None
        self.trajectory = None
        self.hold_point = verdict.escape_point_m
        self._publish()
        self._need_plan.set()

    def _step_aside(self, point: np.ndarray, now: float) -> np.ndarray | None:
        """Where to hold instead of `point` when a tracked mover is predicted to pass too close
        to it (`ObstacleTracker.threatens`): perpendicular to the mover's motion, the first of
        `evasion_targets` that the map has room for on the way there; None: hold at `point`.

        Why: a vehicle holding for a plan (the guard's hold, a failed plan) is still, and a
        still vehicle with a forward camera is hit by what crosses its spot: the mover was
        seen, the hold waited for a plan from the hold point, and nothing moved it (generated
        movers worlds at 8bce078: the guard held the vehicle in a mover's lane, hit 1 s later).
        While it waits for a plan the vehicle is nobody else's to move; a plan made meanwhile
        starts from the new hold point."""
        c = self.config
        if not self.tracker.tracks:
            return None
        r, margin = c.robot_radius_m, self._moving_margin(now)
        threat = self.tracker.threatens(point, now, r, margin, lookahead_s=HOLD_THREAT_LOOKAHEAD_S)
        if threat is None:
            return None
        clearance = threat.radius_m + r + margin + 0.3
        keep_m = r + self._least_margin_m(now)
        lo, hi = self._area_m()
        for target in evasion_targets(threat, point, now, clearance, **self._evasion_order(threat, now)):
            target = np.clip(target, lo + keep_m, hi - keep_m)
            if self.tracker.threatens(target, now, r, margin, lookahead_s=HOLD_THREAT_LOOKAHEAD_S) is not None:
                continue
            way = point + np.linspace(0.0, 1.0, max(int(np.linalg.norm(target - point) / 0.1), 1) + 1)[:, None] \
                * (target - point)
            # (mapped voxels less movers' trails: a step across the lane a mover has just left
            # is a step out of its way, not into a wall; the area's faces come with `lo`, `hi`)
            near = self.map.occupied_centres_near((point + target) / 2,
                                                  float(np.linalg.norm(target - point)) / 2 + keep_m + self.map.resolution_m)
            near = self._without_mover_trails(near, self.tracker.snapshot(now))
            if float(guard.Clearance(near, self.map.resolution_m, lo, hi)(way).min()) < keep_m:
                continue
            self.log.detours += 1
            self.log.events.append(f"t={now:.1f}s: moving obstacle {threat.id} is coming at the hold point: "
                                   f"holding {float(np.linalg.norm(target - point)):.2f} m aside, at "
                                   f"{np.round(target, 2).tolist()}")
            if self._guard_hold is not None:
                self._guard_hold = target.copy()
            self._evaded = (threat.id, target - point, now)
            return target
        return None

    def _obstacle_centres_near(self, position: np.ndarray, reach_m: float, now: float) -> np.ndarray:
        """(N, 3) centres of what the vehicle must keep off within `reach_m` of `position`: the
        mapped voxels, less movers' trails, and the area's faces as voxels (the floor and the
        sides are obstacles the camera may never see). For the guard and for holds."""
        centres = self._without_mover_trails(self.map.occupied_centres_near(position, reach_m), self.tracker.snapshot(now))
        walls = guard.bounds_centres(position, reach_m, *self._area_m(), self.map.resolution_m)
        return np.vstack([np.asarray(centres, dtype=float).reshape(-1, 3), np.asarray(walls, dtype=float).reshape(-1, 3)])

    def _hold_is_useless(self, position, verdict: guard.GuardVerdict) -> bool:
        """A trip whose hold would be where the vehicle already is, while it is not closing on
        what is near and still keeps `GUARD_STEADY_M` beyond its radius: nowhere has more room,
        and a stop there only makes PX4 overshoot and replan. Measured: under indoor-simple-3d's
        pass-under wall (1.8 m over the floor) the vehicle's ordinary 0.1 m of error tripped
        the guard 10 times in one PX4 flight, each held at its own position (cruise ratio 1.68)."""
        if float(np.linalg.norm(verdict.escape_point_m - position)) > GUARD_SAME_POINT_M:
            return False
        if verdict.clearance_here_m < self.config.robot_radius_m + GUARD_STEADY_M:
            return False
        # Closing: its course over the look-ahead comes nearer anything than it is now.
        return verdict.clearance_here_m - verdict.clearance_m < GUARD_CLOSING_M

    def _without_mover_trails(self, centres: np.ndarray, movers: Movers | None) -> np.ndarray:
        """`centres` without the voxels that tracked movers left along their trails (those
        not hit since), as the planning grid leaves them out (`with_moving_obstacles`): a
        mover's trail tripped the guard 46 times in one flight and held the vehicle at it
        for four minutes. Where a mover is now stays in: the guard is the last defence when
        one comes from the side, out of the camera's view until late (2 collisions in 10
        flights among movers crossing at up to 0.9 m/s without it). `movers`: the tracker's
        snapshot (taken on the event loop: planning threads must not read the tracker)."""
        if not len(centres) or movers is None or not movers.trail:
            return centres
        res = self.map.resolution_m
        keep = np.ones(len(centres), dtype=bool)
        last_hit = None
        for centre, radius, *frame in movers.trail:
            c = np.asarray(centre, dtype=float).ravel()
            near = (np.hypot(centres[:, 0] - c[0], centres[:, 1] - c[1]) <= radius + 2 * res) \
                & (np.abs(centres[:, 2] - (c[2] if len(c) > 2 else centres[:, 2])) <= MOVER_HALF_HEIGHT_M)
            if frame and near.any():  # a trail: only what has had no return since
                if last_hit is None:
                    cells = np.floor((centres - self.map.origin_m) / res).astype(np.int64)
                    cells = np.clip(cells, 0, np.array(self.map.shape) - 1)
                    last_hit = self.map.last_hit_frames()[cells[:, 0], cells[:, 1], cells[:, 2]]
                near &= (last_hit >= 1) & (last_hit <= frame[0])
            keep &= ~near
        return centres[keep]

    def _start_stream(self) -> None:
        if self._stream is None:
            self._stream = SetpointStream(self._send_setpoint, self.clock, self.config.setpoint_rate_hz,
                                          on_sent=self._on_sent)
        if not self._stream.running:
            self._publish()
            self._stream.start()

    async def _decision_job(self) -> None:
        """Publish the reference to the setpoint stream at its rate and watch for the end of the
        mission and for failsafes; the stream itself runs on its own thread."""
        self._start_stream()
        try:
            while not self._done.is_set():
                self._publish()
                now = self.clock.now()
                self._guard(now)
                pos = self.link.position_m
                if self._gap_look is not None:
                    self._watch_gap_look(now)
                if self._gap_look is not None:
                    pass  # (flying to a look, or looking: not the waypoint's end)
                elif (self.trajectory is not None and now - self.trajectory_t0 >= self.trajectory.duration_s
                      and self._at_goal(pos)) or self._held_at_goal(pos):
                    if self.waypoint_index + 1 < len(self.waypoints):
                        self.log.events.append(f"t={now:.1f}s: waypoint {self.waypoint_index} reached")
                        self.waypoint_index += 1
                        self.goal = self.waypoints[self.waypoint_index]
                        self._gap_looks_tried = []
                        if self.trajectory is not None:
                            self.hold_point = self.trajectory.positions_m[-1].copy()
                        self.trajectory = None
                        self._publish()
                        self._need_plan.set()
                    else:
                        self.log.reached_goal = True
                        self.log.goal_time_s = now
                        self._done.set()
                elif self.trajectory is not None and now - self.trajectory_t0 >= self.trajectory.duration_s \
                        and self._moved_goal_asked_for is not self.trajectory and self._goal_moved_off_the_end():
                    self._moved_goal_asked_for = self.trajectory  # (once per trajectory)
                    self.log.events.append(f"t={now:.1f}s: the waypoint moved with the correction across: replanning")
                    self._need_plan.set()
                if not self._done.is_set():
                    self._watch_progress(now, pos)
                self._watch_time_limit(now)
                if self._link_silent():
                    # Stop: no more setpoints (the autopilot's own offboard-loss failsafe takes over),
                    # report, and do not resume on reconnect: a new mission or command is needed.
                    self._stream.stop()
                    self.link_lost = True
                    self.log.failsafes.append(f"t={now:.1f}s: autopilot link lost: stopped streaming; "
                                              f"no resume without a new command")
                    self._done.set()
                    return
                if self._watch_disarmed(now) or self._watch_offboard(now):
                    return
                if self.link.battery_remaining is not None and self.link.battery_remaining < self.config.low_battery:
                    self.log.failsafes.append(f"t={now:.1f}s: battery {self.link.battery_remaining:.0%}: landing")
                    self._done.set()
                if self._stream.send_errors and self._stream.last_error != self._reported_send_error:
                    self._reported_send_error = self._stream.last_error
                    self.log.events.append(f"t={now:.1f}s: setpoint not accepted: {self._stream.last_error}")
                await self.clock.sleep(self._stream.period_s)
        finally:
            self._stream.stop()

    def _watch_time_limit(self, now: float) -> None:
        """The mission's time limit (`mission_timeout_s` after take-off, vehicle time): the
        one reason besides a sealed goal to give a goal up."""
        c = self.config
        if self.log.takeoff_time_s is not None and now - self.log.takeoff_time_s > c.mission_timeout_s \
                and not self._done.is_set():
            self._give_up_unreachable(now, f"the mission's time limit ({c.mission_timeout_s:.0f} s) ran out",
                                      reason="time_limit")

    def _watch_disarmed(self, now: float) -> bool:
        """The autopilot disarmed mid-mission for 1 s (a crash, a failsafe of its own): end the
        mission, with nothing more to command. Measured: a vehicle that crashed in the SITL
        lay on the ground while the companion held, replanned and tripped its guard there for
        270 s until the mission timed out, then was refused a landing."""
        if self.link.armed:
            self._disarmed_since = None
            return False
        self._disarmed_since = now if self._disarmed_since is None else self._disarmed_since
        if now - self._disarmed_since < 1.0:
            return False
        self.disarmed_in_flight = True
        return self._hand_over(now, "the autopilot disarmed during the mission (a crash or its own failsafe): "
                                    "mission ended",
                               "the autopilot disarmed during the mission (a crash or its own failsafe); "
                               "nothing more was commanded")

    def _hand_over(self, now: float, failsafe: str, ended: str) -> bool:
        """End the mission with nothing more commanded: the autopilot (or whoever switched
        it) has the vehicle. `failsafe` goes in the log now; `ended` is the mission's end."""
        self.log.failsafes.append(f"t={now:.1f}s: {failsafe}")
        self._handed_over = ended
        self._done.set()
        return True

    def _watch_offboard(self, now: float) -> bool:
        """The autopilot left the OFFBOARD that the companion held for `OFFBOARD_LEFT_S`
        (its own failsafe, an operator's or a pilot's switch): end the mission and command
        nothing more. Taking OFFBOARD back would fight a pilot who took the vehicle; the
        setpoints streamed meanwhile go nowhere (on PX4 SIH the vehicle once sat in
        AUTO.LOITER for a whole 300 s mission while the companion replanned round it)."""
        link = self.link
        if not getattr(link, "offboard_held", False):
            return False
        mode = getattr(link, "flight_mode", None)
        if mode is None or mode.name == "OFFBOARD" or time.monotonic() - link.flight_mode_since_wall < OFFBOARD_LEFT_S:
            return False
        self.offboard_left = True
        return self._hand_over(now, f"the autopilot left OFFBOARD (now {mode.name}): its own failsafe or an operator's "
                                    f"switch has the vehicle; mission ended, nothing more commanded",
                               f"the autopilot left OFFBOARD during the mission (now {mode.name}); "
                               f"nothing more was commanded")

    def _watch_progress(self, now: float, position: np.ndarray) -> None:
        """Replan from where the vehicle is when it has made no progress (`STUCK_MOVE_M`)
        for `stuck_replan_s` while nothing holds it on purpose (an operator's hold, lost
        sensors, a lagging map, a wait for a moving obstacle, failing plans, which have
        their own limits), with an event saying what held it; after `max_stuck_replans`
        in a row, the goal counts as unreachable.

        Why: twice in about a hundred benchmark flights the vehicle hovered without an
        event until the mission timed out (270 s), and the cause was not found. This is
        the net under whatever held it, and its event records the state to find it by.
        """
        c = self.config
        if self.log.cruise_start_s is None:
            return
        moved = self._progress_at is not None and np.linalg.norm(position - self._progress_at[1]) > STUCK_MOVE_M
        if moved:
            self._stuck_replans = 0
        on_purpose = self.paused or self._sensor_lost or self._map_lagging or self._waiting_since is not None \
            or self._plan_failures_in_a_row > 0 or self._rate_bound_until is not None or self._gap_look is not None
        if self._progress_at is None or moved or on_purpose:
            self._progress_at = (now, np.array(position, dtype=float))
            return
        since = self._progress_at[0]
        if now - since <= c.stuck_replan_s:
            return
        self._progress_at = (now, np.array(position, dtype=float))
        self._stuck_replans += 1
        self.log.events.append(f"t={now:.1f}s: no progress for {now - since:.0f} s ({self._hold_state(now)}): "
                               f"replanning from where it is")
        if self._stuck_replans > c.max_stuck_replans:
            sealed = self._sealed_off(position)
            if sealed is not None:
                self._give_up_unreachable(now, f"no progress after {c.max_stuck_replans} replans, and {sealed}",
                                          reason="sealed")
                return
            # A route exists in the known map: not a reason to give up (the mission's time
            # limit is); try again, preferring what has been seen free.
            self._stuck_replans = 0
            self._prefer_known = True
            self.log.events.append(f"t={now:.1f}s: no progress after {c.max_stuck_replans} replans, but the known map "
                                   f"shows a route: planning on, preferring known-free space")
        self._replan_asked, self._detour_pending, self._moving_plan = None, False, None
        self._rate_smoothed = 1.0
        self._replan_from_here()

    def _find_gap_look(self, start: np.ndarray, least_margin_m: float, view,
                       movers) -> tuple[gap_look.GapLook | None, str]:
        """Where to look from at the unseen cells that keep the bare robot's route open, when no
        plan fits at the least margin (`companion.gap_look`); None and why when there is nothing
        to look at."""
        c = self.config
        if not self._recent_frames:
            return None, "no depth frame yet"
        cone = gap_look.ViewCone.of_frame(self._recent_frames[-1])
        grid = self._without_movers(view.occupied_grid(), movers, view)
        bare, flyable = free_at_radii(grid, [c.robot_radius_m, c.robot_radius_m + least_margin_m],
                                      cache=self._bare_clearance_cache, walls_inset_m=self._walls_inset_m())
        goal_cell = self._snapped_goal_cell(bare, np.clip(grid.cell_of(self._goal_m()), 0, np.array(grid.shape) - 1))
        if goal_cell is None:
            return None, "the goal has no room for the bare robot"
        return gap_look.find_gap_look(bare, flyable, view.known_grid(), grid.occupied, grid.origin_m,
                                      grid.resolution_m, start, goal_cell, self.link.position_m, cone,
                                      self._gap_looks_tried, start_snap_cells=SNAP_START_CELLS,
                                      body_radius_m=c.robot_radius_m)

    def _watch_gap_look(self, now: float) -> None:
        """At the end of the flight to a look's viewpoint, hold there turning to face the spot
        (`gap_look.look_schedule`); when the look is done, plan to the waypoint again."""
        look = self._gap_look
        if self._gap_look_phase == "fly" and now > self._gap_look_until:
            self.log.events.append(f"t={now:.1f}s: the look at {np.round(look.look_at_m, 2).tolist()} was not "
                                   f"reached in {GAP_LOOK_FLIGHT_S:.0f} s: planning to the waypoint again")
            self._gap_looks_tried.append(look)
            self._gap_look = self._gap_look_phase = self._gap_look_trajectory = None
            self._need_plan.set()
        elif self._gap_look_phase == "fly":
            if self.trajectory is None or self.trajectory is not self._gap_look_trajectory \
                    or now - self.trajectory_t0 < self.trajectory.duration_s:
                return
            self.hold_point = self.trajectory.positions_m[-1].copy()
            self.trajectory = None
            self._hold_yaw_track = gap_look.look_schedule(now, self._yaw, look)
            self._gap_look_phase, self._gap_look_until = "look", self._hold_yaw_track[-1][0]
            self._publish()
        elif now >= self._gap_look_until:
            self._yaw = float(self._hold_yaw_track[-1][1]) if self._hold_yaw_track else self._yaw
            self._hold_yaw_track = ()
            self._gap_looks_tried.append(look)
            self._gap_look = self._gap_look_phase = self._gap_look_trajectory = None
            self.log.events.append(f"t={now:.1f}s: looked at {np.round(look.look_at_m, 2).tolist()}: "
                                   f"planning to the waypoint again")
            self._need_plan.set()

    def _sealed_off(self, start: np.ndarray) -> str | None:
        """Why the known map shows no route from `start` to the goal, or None when it shows
        one: the goal sealed off from everything reachable through known-free and unexplored
        space, for the robot with no margin (the goal, or the start, inside what is
        mapped counts too). Connectivity over all 26 neighbours, so "no route" holds for any
        planner on the grid. Tracked movers are not walls here."""
        c = self.config
        grid = self._without_movers(self.map.occupied_grid(), self.tracker.snapshot(self.clock.now()))
        # The bare robot, no margin: "sealed" must hold for any vehicle of this size. The
        # tracking error's margin closed a 1.6 m window and gave a reachable goal up; the
        # configured least margin (0.1 m) gave a reachable generated window world up
        # (`trilha bench stress`, window seed 4, at bcf1423).
        free = ~inflate(grid, c.robot_radius_m, cache=self._bare_clearance_cache, walls_inset_m=self._walls_inset_m()).occupied
        if not free.any():
            return "the known map leaves no room for the vehicle anywhere"
        cells = [tuple(np.clip(grid.cell_of(p), 0, np.array(grid.shape) - 1)) for p in (start, self._goal_m())]
        cells[1] = self._snapped_goal_cell(free, cells[1])
        if cells[1] is None:
            return "the goal is inside what the map shows, or within the robot radius of it"
        if nearest_free_cell(free, cells[0], SNAP_START_CELLS) is None:
            return "the vehicle is boxed in by what the map shows"
        if not joined(free, cells[0], cells[1], diagonal=True, snap_a_cells=SNAP_START_CELLS):
            return "the known map shows no route: the goal is sealed off from all the space the vehicle can reach"
        return None

    def _give_up_unreachable(self, now: float, why: str, reason: str = "sealed") -> None:
        """The goal-unreachable failsafe: report why, end the mission with `unreachable_action`.
        `reason`: "sealed" (the known map shows no route) or "time_limit" (the mission's)."""
        action = self.config.unreachable_action
        self.log.failsafes.append(f"t={now:.1f}s: goal {np.round(self.goal, 2).tolist()} unreachable: {why}; {action}")
        self.log.unreachable = True
        self.log.unreachable_reason = reason
        self.end = action
        self._done.set()

    def _replan_from_here(self) -> None:
        """Hold where the vehicle is and ask for a plan from there (no lead hold pending)."""
        self._vehicle_behind, self._behind_since = False, None
        self._hold_here()
        self._need_plan.set()

    def _hold_state(self, now: float) -> str:
        """What the decision state is, in words, for an event."""
        parts = []
        if self.trajectory is None:
            parts.append("no trajectory" + ("" if self.hold_point is None else
                                            f", holding at {np.round(self.hold_point, 2).tolist()}"))
        else:
            tau = now - self.trajectory_t0
            end = self.trajectory.positions_m[-1]
            parts.append(f"trajectory at {tau:.1f} of {self.trajectory.duration_s:.1f} s, ending at "
                         f"{np.round(end, 2).tolist()}, setpoint {np.round(self.trajectory.sample(tau).position_m, 2).tolist()}")
        if self._replan_asked is not None:
            parts.append(f"replan asked at {self._replan_asked[0]:.1f} s")
        if self._need_plan.is_set():
            parts.append("a plan is due")
        if self._detour_pending:
            parts.append("detour pending")
        if self._vehicle_behind:
            parts.append(f"vehicle {self._lead_m:.2f} m behind")
        parts.append(f"rate {self._rate_smoothed:.2f}")
        return "; ".join(parts)

    def finish(self, end: str, why: str) -> None:
        """End the mission now (an operator's land, return or abort)."""
        self.end = end
        self.log.events.append(f"t={self.clock.now():.1f}s: {why}")
        self._done.set()

    async def _descend_to_land(self) -> None:
        """Fly to a landing spot whose column is clear (`companion.landing`) and down to
        `landing_handover_m` under the companion's own setpoints and their outer loop, the
        last of it slowly, before the autopilot lands: its own landing drifts where it is.
        PX4 SIH's hold settles off its point by its velocity estimate's bias over its
        position gain; handed over 0.8 m up, landings ended 0.4-0.6 m west, into a block 1 m
        from the goal (4 of 41 flights). All the way down under offboard control, PX4's
        estimate read the ground anywhere from 0.5 m under the floor to 1 m over it, and the
        stalls of its tracking passed for touchdowns. Skipped when off, when the vehicle is
        already low, or with no stream to send on (the autopilot link lost)."""
        c = self.config
        here = self.link.position_m.copy()
        floor = float(np.asarray(c.bounds_min, dtype=float)[2])
        if not c.controlled_descent or self.link_lost or self._stream is None or not np.all(np.isfinite(here)) \
                or here[2] < floor + c.landing_handover_m + 0.2:
            return
        now = self.clock.now()
        error = self.tracking.percentile_m(now, 99.0)
        margin = float(np.clip(error if error is not None else c.landing_least_margin_m,
                               c.landing_least_margin_m, c.landing_max_margin_m))
        search_most_m = max(c.landing_search_m, c.landing_search_most_m)
        reach = search_most_m + c.robot_radius_m + margin + 0.5
        centres = await asyncio.to_thread(self.map.occupied_centres_near, here, reach + here[2] - floor)
        spot = await asyncio.to_thread(landing.choose_spot, here, centres, self.map.resolution_m, c.robot_radius_m,
                                       margin, *self._area_m(height_band=False), c.landing_handover_m,
                                       c.landing_search_m, c.landing_search_most_m, self._en_route_room_m())
        self.log.landing_spot_m = np.round(spot.point_m, 3).tolist()
        self.log.landing_clearance_m = round(spot.clearance_m - c.robot_radius_m, 3) \
            if math.isfinite(spot.clearance_m) else None
        above = np.array([spot.point_m[0], spot.point_m[1], here[2]])
        path = np.array([here, above, spot.point_m]) if spot.moved_m > 0.05 else np.array([here, spot.point_m])
        slow_below = floor + LANDING_SLOW_BELOW_M
        cruise = min(c.speed_m_s, LANDING_SPEED_M_S)

        def slower_near_the_ground(points: np.ndarray) -> np.ndarray:
            return np.where(points[:, 2] < slow_below, min(cruise, LANDING_LAST_SPEED_M_S), cruise)

        traj = time_parametrise(path, speed_m_s=cruise, accel_m_s2=c.accel_m_s2,
                                lateral_accel_m_s2=c.lateral_accel_m_s2, speed_cap=slower_near_the_ground)
        self.log.events.append(f"t={now:.1f}s: landing: down at {np.round(spot.point_m[:2], 2).tolist()} "
                               f"({spot.moved_m:.2f} m across), its column {self.log.landing_clearance_m} m clear "
                               f"beyond the robot (wanted {margin:.2f} m)"
                               + ("" if spot.clearance_m >= c.robot_radius_m else
                                  f": no column within {search_most_m:.1f} m "
                                  f"clears the robot, this is the roomiest"))
        for _ in range(40):  # the decision loop's last tick stops the stream: start it again after that
            if not self._stream.running:
                break
            await asyncio.sleep(0.01)
        self.trajectory, self.trajectory_t0, self.hold_point = None, now, spot.point_m.copy()
        self._stream.publish(Reference(traj, now, yaw_deg=self._yaw))
        self._stream.start()
        mapping = asyncio.create_task(self._map_while_descending())
        try:
            deadline = now + traj.duration_s + LANDING_SETTLE_S
            while self.clock.now() < deadline:
                self._stream.publish(Reference(traj, now, yaw_deg=self._yaw))
                if self.clock.now() - now >= traj.duration_s \
                        and np.linalg.norm(self.link.position_m - spot.point_m) < LANDING_REACHED_M:
                    break
                if self._link_silent() or not self.link.armed:
                    break
                await self.clock.sleep(self._stream.period_s)
            if c.offboard_touchdown and self.link.armed \
                    and np.linalg.norm(self.link.position_m[:2] - spot.point_m[:2]) < LANDING_REACHED_M:
                await self._touch_down(spot.point_m, floor)
        finally:
            mapping.cancel()
            self._stream.stop()

    def _link_silent(self) -> bool:
        """No telemetry for `link_timeout_s` wall seconds: the autopilot is lost."""
        return time.monotonic() - self.link.last_telemetry_wall > self.config.link_timeout_s

    async def _touch_down(self, above_m: np.ndarray, floor: float) -> None:
        """From the hand-over point straight down under the companion's own setpoints, at
        `LANDING_LAST_SPEED_M_S`, on past the floor (which is only where the estimate says),
        until the autopilot's land detector says it is on the ground, or the vehicle has come
        no lower for `TOUCHDOWN_STILL_S` while asked `TOUCHDOWN_ASKED_M` lower; at the latest
        once the setpoint is `TOUCHDOWN_BELOW_M` under the floor and `TOUCHDOWN_SETTLE_S`
        more have passed. The autopilot's landing then only disarms it (or lands it from
        where it is, if no ground was found).

        Why: handed over in the air, PX4's AUTO.LAND holds its own land point through a
        velocity estimate that carries a bias of 0.3-0.4 m/s (PX4 SIH), and settles 0.4 m off
        it (MPC_XY_P 0.95): measured, 4 of 41 landings by indoor-unstructured-3d's goal block
        and one in a generated switchback's 1.8 m corridor ended in the wall. The companion's
        outer loop takes that bias out (`companion.tracking_error.VelocityBiasEstimator`)
        down to the ground."""
        c = self.config
        start = self.clock.now()
        # (on past the point where it gives up, so that the speed asked for stays a descent)
        below = np.array([above_m[0], above_m[1], floor - TOUCHDOWN_BELOW_M - 2.0])
        traj = time_parametrise(np.array([above_m, below]), speed_m_s=LANDING_LAST_SPEED_M_S, accel_m_s2=c.accel_m_s2,
                                lateral_accel_m_s2=c.lateral_accel_m_s2)
        deadline = start + (float(above_m[2]) - floor + TOUCHDOWN_BELOW_M) / LANDING_LAST_SPEED_M_S + TOUCHDOWN_SETTLE_S
        lowest_m, lowest_t, stopped, under = math.inf, start, False, False
        self._touching_down = True
        try:
            while self.clock.now() < deadline:
                self._stream.publish(Reference(traj, start, yaw_deg=self._yaw))
                if self.link.on_ground or not self.link.armed:
                    break
                if self._link_silent():
                    break
                now, z = self.clock.now(), float(self.link.position_m[2])
                asked_m = z - float(traj.sample(now - start).position_m[2])
                if z < lowest_m - TOUCHDOWN_STILL_M:
                    lowest_m, lowest_t = z, now
                elif now - lowest_t >= TOUCHDOWN_STILL_S and asked_m >= TOUCHDOWN_ASKED_M:
                    stopped = True  # asked well down, and coming no lower: it stands on the ground
                    break
                if z < floor - TOUCHDOWN_UNDER_FLOOR_M:
                    # Nothing flies under the floor: it is down, and an estimate still sinking
                    # there hides the stop from the rule above. Pushed on, PX4 SIH's vehicle
                    # was pressed into the ground and dragged 0.5 m across it by its position
                    # hold for 3 s, while the estimate sank 0.2 m/s (indoor-dynamic-3d, x2).
                    under = True
                    break
                await self.clock.sleep(self._stream.period_s)
        finally:
            self._touching_down = False
        took = self.clock.now() - start
        if self.link.on_ground or not self.link.armed:
            self.log.events.append(f"t={self.clock.now():.1f}s: landing: on the ground under the companion's "
                                   f"setpoints after {took:.1f} s down")
        elif stopped:
            # (PX4's land detector took 3-8 s more there, while its height estimate crept up
            # 0.2 m/s on the ground; its own landing on the ground only disarms it)
            self.log.events.append(f"t={self.clock.now():.1f}s: landing: down after {took:.1f} s under the "
                                   f"companion's setpoints, no lower for {TOUCHDOWN_STILL_S:.1f} s: the autopilot "
                                   "disarms it")
        elif under:
            self.log.events.append(f"t={self.clock.now():.1f}s: landing: {floor - float(self.link.position_m[2]):.2f} m "
                                   f"under the floor after {took:.1f} s down under the companion's setpoints: on the "
                                   "ground; the autopilot disarms it")
        else:
            self.log.events.append(f"t={self.clock.now():.1f}s: landing: no ground detected after {took:.1f} s down "
                                   "under the companion's setpoints: the autopilot lands it")

    async def _map_while_descending(self) -> None:
        """Go on placing depth frames while the controlled descent flies (the mapping job
        ends with the mission): the estimate's height wanders on the way down as it did on
        the way there, and the map's frame, by the ground, is what the descent's setpoints
        are in. Frozen instead, the SITL on PX4's estimate error handed over to the
        autopilot's landing 0.2-0.5 m lower than it meant, at the robot's radius off the floor."""
        while True:
            await self._frame_ready.wait()
            self._frame_ready.clear()
            pending, self._pending_frame = self._pending_frame, None
            if pending is None:
                continue
            async with self._map_lock:
                await asyncio.to_thread(self._integrate_and_check, pending[0], False,
                                        self.tracker.snapshot(self.clock.now()))

    # --- the whole flight ------------------------------------------------------------

    def _warm_up_sync(self) -> None:
        """Run every compiled kernel a flight uses once, on a scratch map, before take-off.

        numba compiles a kernel (or loads it from its cache) on its first call, holding the
        GIL for up to seconds from a fresh install: mid-flight that stalled the setpoint
        stream (p99 jitter 49 ms in the first real-time flight after a checkout). Here it
        costs nothing: nothing is streamed yet. The helper process answers its first
        request here too.
        """
        c = self.config
        compile_kernels()
        lo = np.asarray(c.bounds_min, dtype=float)
        size = np.minimum(np.asarray(c.bounds_max, dtype=float) - lo, 3.0)
        scratch = VoxelMap(lo, lo + size, c.resolution_m, outlier_filter=self.map.outlier_filter)
        # A wall across the middle that the plans have to go around (a straight line would
        # skip the search kernels), with no returns around it.
        eye, target = lo + size * [0.1, 0.5, 0.5], lo + size * [0.6, 0.5, 0.5]
        depth = np.zeros((24, 32), dtype=np.float32)
        depth[:, 8:24] = 0.5 * float(size[0])
        scratch.insert_depth(depth, Intrinsics.from_fov(32, 24, 90.0), look_at(eye, target), 8.0)
        grid = scratch.occupied_grid()
        grid = with_moving_obstacles(grid, swept=[(np.array([target]), 0.3)], clear=[(target, 0.1)],
                                     trail=[(eye, 0.1, 1)], last_hit=scratch.last_hit_frames())
        start, goal = lo + size * [0.15, 0.5, 0.5], lo + size * [0.9, 0.5, 0.5]
        free = ~grid.occupied
        widest_joined(free.astype(np.uint8), grid.cell_of(start), grid.cell_of(goal), 1, 1)  # the route check's
        joined(free, grid.cell_of(start), grid.cell_of(goal), diagonal=True)  # and the sealed-off check's
        for name in dict.fromkeys(n for n in (c.planner, c.replanner, c.fallback_planner) if n):
            problem = problem_from_grid(grid, start, goal, min(self._planning_radius_m(), 0.2), c.risk_zone_m,
                                        seed=0, time_limit_s=0.5, walls=False)  # (a scratch area: room to go round)
            try:
                path = create(name).plan(problem).path
            except PlanningError:
                continue
            time_parametrise(path, speed_m_s=c.speed_m_s, accel_m_s2=c.accel_m_s2,
                             lateral_accel_m_s2=c.lateral_accel_m_s2)

    async def _finish(self) -> None:
        """Land, return or hold as the mission ends; an autopilot that refuses (a crashed
        vehicle, a mode it will not leave) is reported in the log, not raised."""
        what = "return" if self.end == "return" else ("hold" if self.end == "hold" and self.log.reached_goal
                                                      else "land")
        try:
            if what == "return":
                await self.link.return_home(timeout_s=180)
            elif what == "hold":
                await self.link.hold()
            else:  # "land", and every failsafe that ended the mission early
                await self._descend_to_land()
                if self.link.armed:
                    await self.link.land(timeout_s=120)
                else:  # down, and disarmed on the ground by the autopilot's own land detector
                    self.log.events.append(f"t={self.clock.now():.1f}s: landing: disarmed on the ground")
        except (ConnectionError, asyncio.TimeoutError):
            raise
        except Exception as exc:  # MAVSDK's ActionError and the like: the autopilot said no
            self.log.ended = f"the autopilot refused to {what}: {exc}"
            self.log.failsafes.append(f"t={self.clock.now():.1f}s: {self.log.ended}")
            return
        self.log.landed = what != "hold"

    async def fly(self) -> FlightLog:
        # Worker threads (map, plans) hand the GIL back to the setpoint thread every 1 ms
        # instead of Python's default 5 ms: a late setpoint is worse than a slower plan.
        sys.setswitchinterval(0.001)
        sensor_task = asyncio.create_task(self.sensors.run())
        jobs: list[asyncio.Task] = []
        in_process_filter = self.map.outlier_filter
        try:
            if self.config.outlier_filter_process:
                self._outlier_process = OutlierFilterProcess()
                self.map.outlier_filter = self._outlier_process
            warm_from = time.perf_counter()
            await asyncio.to_thread(self._warm_up_sync)
            self.log.events.append(f"warm-up before take-off: {time.perf_counter() - warm_from:.2f} s")
            deadline = time.monotonic() + 30
            while not self.clock.started:
                if time.monotonic() > deadline:
                    raise ConnectionError("no depth frames on the sensor stream")
                await asyncio.sleep(0.05)
            altitude = self.config.takeoff_altitude_m or max(float(self.link.position_m[2]), 1.0)
            self._ground_z_m = ground_height_m(self.config, float(self.link.position_m[2]))
            self.log.takeoff_time_s = self.clock.now()
            await self.link.take_off(altitude, timeout_s=120)
            self._yaw = yaw_towards_deg(self.goal - self.link.position_m)
            self.hold_point = self.link.position_m.copy()
            self.hold_point[2] = altitude  # where it was sent, not where its estimate wanders (PX4: +-0.5 m)
            # A full garbage collection holds the GIL for 60-80 ms here (numba, Open3D and
            # MAVSDK leave many objects behind): do one now, while the autopilot holds the
            # vehicle itself, and freeze what survives so later ones scan only new objects.
            gc.collect()
            gc.freeze()
            # PX4 takes OFFBOARD only while setpoints arrive: stream first, then switch.
            self._start_stream()
            await self.clock.sleep(5 * self._stream.period_s)
            await self.link.start_offboard()
            jobs = [asyncio.create_task(self._mapping_job()), asyncio.create_task(self._planning_job()),
                    asyncio.create_task(self._decision_job())]
            await self.clock.sleep(1.0)  # look before the first plan
            self._need_plan.set()
            done_wait = asyncio.create_task(self._done.wait())
            await asyncio.wait([done_wait, *jobs], return_when=asyncio.FIRST_COMPLETED)
            for job in jobs:
                if job.done() and job.exception() is not None:
                    raise job.exception()
            if self.link_lost:
                raise ConnectionError("autopilot link lost during the mission")
            if self._handed_over is not None:  # reported, not raised: there is nothing left to command
                self.log.ended = self._handed_over
                return self.log
            await self._finish()
        finally:
            self._done.set()
            if self._stream is not None:
                self._stream.stop()
            gc.unfreeze()  # back to normal: what the flight held can be collected
            self.log.frame_alignment = self.drift.summary()
            if self._outlier_process is not None:
                self.log.events.append(f"outlier filter: {self._outlier_process.calls} frames filtered "
                                       f"in the helper process")
                self._outlier_process.close()
                self.log.helper_cpu_s = self._outlier_process.cpu_s
                self.log.helper_max_rss_mb = self._outlier_process.max_rss_mb
                self._outlier_process = None
                self.map.outlier_filter = in_process_filter
            self._frame_ready.set()
            self._need_plan.set()
            for task in [*jobs, sensor_task]:
                task.cancel()
            for task in [*jobs, sensor_task]:
                try:
                    await task
                except (asyncio.CancelledError, Exception):
                    pass
        return self.log
