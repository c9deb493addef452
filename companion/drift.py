"""The map's own frame: the autopilot's estimate corrected by how far its depth frames land
off the map (`mapping.alignment`), and the vehicle link as seen in that frame.

Why: PX4's position estimate wanders under the vehicle (SIH, measured against its ground
truth: 0.33 m median and 0.77 m p95 within 5 s, 1.06 m p95 within 10 s). Frames placed by
that estimate smear the map, and the vehicle is placed wrongly among walls it saw seconds
ago; judged where the vehicle really was, flights that were clean by the estimate hit
obstacles (indoor-unstructured-3d: -0.66 and -0.30 m). Each frame is laid onto what the map
already holds (and onto the ground, which is known), the shift is filtered into an offset,
and everything the companion does (mapping, planning, the guard, setpoints) happens in the
map's frame = the estimate + that offset. Only at the link is it taken off again.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from mapping.alignment import Alignment, align_translation, frame_points_and_normals, ground_height_shift
from mapping.sensor_wire import DepthFrame


@dataclass
class DriftConfig:
    gain: float = 0.8  # share of each accepted shift taken into the offset (a low-pass)
    # Laid onto what the map has held for this many frames, not onto what the last frames
    # just put there: a map that takes in each frame where the estimate puts it wanders with
    # the estimate, and a frame is then never far off it.
    settled_frames: int = 30
    # Voxel centres hold a surface up to half a voxel off it, the same way for surfaces on the
    # voxel lattice: a shift within this is not wander, and following it would creep.
    deadband_m: float = 0.03
    max_shift_m: float = 0.6  # a frame this far off the map is rejected, not followed
    # The most the offset moves per aligned frame: the vehicle's place in the map moves with
    # it, and so do the outer loop and the velocity feed-forward that read it (0.05 m at
    # 7.5 aligned frames a second is 0.4 m/s; PX4 SIH's estimate wandered at about 0.1 m/s).
    max_step_m: float = 0.1
    min_matched_share: float = 0.1  # (a frame into new ground matches little of it; what matches counts)
    max_residual_m: float = 0.08
    every_n_frames: int = 2  # align every n-th frame (the wander is slow: ~0.1 m/s)
    min_map_frames: int = 10  # frames integrated before there is a map to align to (beside `settled_frames`)
    stride_px: int = 6  # every n-th pixel of the frame in each direction
    match_m: float = 0.35
    # The world axes the offset may follow. "z": only the height, which the known ground fixes
    # in every frame that sees it; replayed over four PX4 SIH flights (estimate error from SIH's
    # truth, scripts/drift_replay.py), following x and y as well made the map-frame error
    # wander more in three of four worlds, not less (walls matched to the wrong wall, movers).
    axes: str = "z"
    # With "z" the frame is laid onto the known ground plane, not onto the map: within this
    # of it until the offset has been measured, and again when no frame has seen the ground
    # for `ground_lost_frames` (the estimate may have wandered off meanwhile); else within
    # `match_m`, so that a box top or a step is not taken for the ground.
    ground_window_m: float = 1.0
    ground_lost_frames: int = 10
    # With "z", across: each aligned frame is laid, in x and y only, onto the points of a
    # keyframe (a frame of `keyframe_s` ago, as placed then), not onto the map: over that
    # while the estimate moves 0.1-0.5 m across, and a frame's own surfaces pin the shift
    # down to ~1 cm where they face two ways (replayed on PX4's estimate error). Measured
    # change of the map frame's horizontal error within 5 s (p95), none -> keyframes:
    # forest-3d 0.58 -> 0.19, indoor-simple-3d 0.52 -> 0.36, indoor-unstructured-3d 0.43 ->
    # 0.35, indoor-dynamic-3d 0.52 -> 0.51 m (scripts/drift_replay.py). "none": not at
    # all. Never on from the start: on Trilha's SITL with an exact estimate, seen through the
    # follower, it once took 0.38 m across from frames near a column at 0.9 m up (the ground's
    # points pass the gates wherever the frame lies) and the vehicle then hit a wall: a
    # fresh-clone CI run failed, and 1 of 4 runs of that test again. Judged at the truth on
    # PX4 it was what stopped the obstacle hits (0 in 8 flights at a4497da; without it 2 of 2
    # indoor-unstructured-3d flights hit one).
    #
    # "auto": keyframes once the ground has shown that the estimate wanders (the height
    # offset beyond `auto_height_wander_m` for `auto_frames` aligned frames), not before. An
    # estimate that holds its height holds its position too on the autopilots measured, and
    # there keyframes only add error: replayed with the estimate set to PX4's truth they
    # took 0.18 m across (5 s change p95 0.09 m), where on PX4's own estimate they cut that
    # change from 0.53 to 0.28 m (indoor-unstructured-3d, scripts/drift_replay.py). A
    # vehicle whose height is exact (a rangefinder) but whose position drifts (optical
    # flow) is not caught by this. The default until 23f561c: flown on PX4 SIH at the truth,
    # forest-3d was clean in 8 of 8 flights with it (cb0ffe9, 81ffdfb) and hit a trunk in 3
    # of 10 without (cda7745). Its face touches at a goal near two sides (3 of 4 at cb0ffe9)
    # came from holding the sides in the map's frame; the flight now moves them with the
    # correction (`companion.flight.Flight._area_m`).
    #
    # Why "none" is the default: in flight the keyframes did not steady the map's frame.
    # Over 50 PX4 SIH flights judged at the truth with "auto" (the four shared 3D worlds,
    # 4d6ac2b and 119a04c; `scripts/map_frame_error.py`), the map frame's change across
    # (p95, mean over flights) within 2 / 5 / 10 / 20 s was 0.33 / 0.50 / 0.60 / 0.66 m,
    # against 0.31 / 0.47 / 0.55 / 0.53 m for the estimate's own error, the frame without
    # them; steadier in 13 of 49 flights within 20 s. (Replayed open loop, with the attitude
    # exact, they had looked better, as above.) Flown "none" (6d47a29, indoor-unstructured-3d
    # and forest-3d x astar, rrtconnect x 5 seeds): 15 of 20 clean, where "auto" gave 16 of
    # 20 at 4d6ac2b, within noise; a keyframe slide of 0.68 m had put one landing into a block.
    horizontal: str = "none"
    auto_height_wander_m: float = 0.15
    auto_frames: int = 10
    keyframe_s: float = 2.0
    keyframe_stride_px: int = 2
    keyframe_match_m: float = 0.3
    keyframe_min_share: float = 0.3  # of the frame's points within the match distance of the keyframe's
    keyframe_max_residual_m: float = 0.05
    keyframe_max_shift_m: float = 0.3
    # (Laid onto the map's settled structure instead of a keyframe, x and y only, the height
    # from the ground: replayed on a PX4 SIH flight's truth track, the 5 s change across was
    # 0.28 m (p95) against the keyframes' 0.15 m; not kept.)
    # The horizontal offset is odometry: it would random-walk where the estimate's error does
    # not (PX4's stays within ~0.5 m of its boot offset). It decays back to the estimate with
    # this time constant, and never exceeds `max_horizontal_offset_m`.
    horizontal_leak_s: float = 20.0
    max_horizontal_offset_m: float = 0.8
    # How far the height may have wandered since a frame last laid the map onto the ground:
    # `height_wander_m_per_sqrt_s` x sqrt(seconds since), up to `max_height_uncertainty_m`.
    # Only once the ground has shown that the estimate wanders (the "auto" cue, whatever
    # `horizontal` is): an estimate that holds its height needs no band. Measured on PX4 SIH
    # (6 flights of indoor-unstructured-3d at x2, est - truth height, change p95): 0.31 m in
    # 2 s, 0.63 m in 5 s, 1.00 m in 10 s, 1.11 m in 15 s (0.22-0.32 x sqrt(s)). A forward
    # camera (58 deg high, 8 m reach) loses the ground above ~3.9 m; one flight hovered at
    # 3.6 m in the map's frame for 15 s while the truth rose 1.0 m into the area's ceiling.
    height_wander_m_per_sqrt_s: float = 0.3
    max_height_uncertainty_m: float = 1.0
    # Whether the band grows before the ground has shown the estimate wandering: a wander is
    # only seen on the ground, and one that starts high up (where a forward camera sees no
    # ground) comes unannounced. Measured on PX4 SIH in real time, judged at the truth
    # (indoor-unstructured-3d, astar, at 4d6ac2b): the height estimate held until the vehicle
    # climbed to 4.2 m, then the truth rose 0.55 m in 2 s while the estimate stayed, into the
    # area's 5 m ceiling; no band, for the wander had not been seen yet. False: only once seen
    # (an estimate known to hold its height).
    height_band_before_wander: bool = True
    # How far the map's frame may have moved across since a voxel last returned, so that the
    # vehicle, placed by the estimate now, stands that much nearer the surface than the map
    # says: `across_wander_m_per_sqrt_s` x sqrt(seconds since), up to
    # `max_across_uncertainty_m`; only once the wander has been seen (as the height band).
    # Measured on PX4 SIH at x2 (40 flights judged at the truth, 5a13c45): the map's frame
    # moved 0.46-0.55 m across (p95) within 5 s, 0.22 x sqrt(5 s); two trunks were hit that
    # the vehicle had stood or crawled beside, out of the camera's view, for seconds.
    across_wander_m_per_sqrt_s: float = 0.22
    max_across_uncertainty_m: float = 0.3


MIN_KEYFRAME_POINTS = 200
MOVER_CLEARANCE_M = 0.5


@dataclass(frozen=True)
class Measured:
    alignment: Alignment
    accepted: bool
    residual_shift_m: np.ndarray  # what of the frame's shift the offset has not taken in


@dataclass
class EstimateDrift:
    """The offset from the autopilot's estimated frame to the map's (metres, ENU): a point
    the autopilot puts at p is at p + `offset_m` in the map."""

    config: DriftConfig = field(default_factory=DriftConfig)
    offset_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    aligned: int = 0
    rejected: int = 0
    largest_m: float = 0.0
    seconds: float = 0.0  # wall time spent aligning
    _frames: int = 0
    _residual_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    _ground_seen_frame: int | None = None
    _ground_shift_m: float = 0.0
    horizontal_frames: int = 0  # frames whose x-y shift was taken from a keyframe
    _keyframe: np.ndarray | None = None  # (N, 3) points, placed in the map's frame
    _keyframe_t: float = -np.inf
    _keyframe_due: bool = True
    _last_t: float | None = None
    _movers: list = field(default_factory=list)  # (centre, radius) of the movers, in the map's frame, this frame
    _wandered_frames: int = 0  # aligned frames with the height offset beyond `auto_height_wander_m`
    across_since_s: float | None = None  # when keyframes began to correct across (None: not)
    wander_seen_s: float | None = None  # when the ground showed the estimate wandering (None: not yet)
    ground_seen_s: float | None = None  # the stamp of the last frame laid onto the ground

    def in_map(self, frame: DepthFrame) -> DepthFrame:
        """`frame` with its camera pose moved into the map's frame."""
        T = np.array(frame.T_world_camera, dtype=float)
        T[:3, 3] += self.offset_m
        return replace(frame, T_world_camera=T)

    def placed(self, frame: DepthFrame, vmap, ground_z_m: float | None, movers=()) -> DepthFrame:
        """`frame` (as received, in the autopilot's frame) placed in the map's frame to be
        integrated: by the offset, and, when this frame was aligned, by all of its own shift.
        The offset follows the shift only in part (a low-pass, for the vehicle's position);
        a frame integrated that far off the map would clear the surfaces it was laid onto
        and leave them where the estimate put them, and the map would wander with it
        (measured on a synthetic sweep: 0.2 m left of 0.55 m of wander)."""
        started = time.perf_counter()
        self._movers = list(movers)
        found = self.align(self.in_map(frame), vmap, ground_z_m)
        self.seconds += time.perf_counter() - started
        if found is not None:  # (a frame not aligned keeps the last one's: it is one frame old)
            self._residual_m = found.residual_shift_m if found.accepted else np.zeros(3)
        T = np.array(frame.T_world_camera, dtype=float)
        T[:3, 3] += self.offset_m + self._residual_m
        placed = replace(frame, T_world_camera=T)
        if self._keyframe_due and self._across_on():
            points, _ = frame_points_and_normals(placed.depth_m, placed.intrinsics, T,
                                                 stride=self.config.keyframe_stride_px, max_range_m=placed.max_range_m)
            self._keyframe = points[self._still(points)]
            self._keyframe_t, self._keyframe_due = float(frame.time_s), False
        return placed

    def align(self, frame_in_map: DepthFrame, vmap, ground_z_m: float | None) -> "Measured | None":
        """Measure `frame_in_map` (already in the map's frame) against `vmap`, fold an accepted
        shift into the offset, and return the measurement (None when none was made). Call
        it for every frame, before integrating it; it skips those it need not align."""
        c = self.config
        self._frames += 1
        ground_only = c.axes == "z"
        if self._frames % max(c.every_n_frames, 1):
            return None
        if ground_only and ground_z_m is None:
            return None
        if not ground_only and vmap.frames_integrated < c.min_map_frames:
            return None
        T = np.asarray(frame_in_map.T_world_camera, dtype=float)
        points, normals = frame_points_and_normals(frame_in_map.depth_m, frame_in_map.intrinsics, T,
                                                   stride=c.stride_px, max_range_m=frame_in_map.max_range_m,
                                                   neighbour_px=2 if ground_only else None)
        if len(points) < 50:
            return None
        if ground_only:
            measured = self._fold(self._on_ground(points, normals, ground_z_m), wide=self._ground_lost())
            if measured is not None and measured.accepted:
                self._ground_seen_frame = self._frames
                self._ground_shift_m = abs(float(measured.alignment.shift_m[2]))
                self.ground_seen_s = float(frame_in_map.time_s)
            self._watch_wander(float(frame_in_map.time_s), measured)
            if self._across_on():
                # (normals from `stride_px` apart: the near ones the ground needs are too noisy here)
                points, normals = frame_points_and_normals(frame_in_map.depth_m, frame_in_map.intrinsics, T,
                                                           stride=c.stride_px, max_range_m=frame_in_map.max_range_m)
                self._across(float(frame_in_map.time_s), points, normals, measured)
            return measured
        reach = float(np.max(np.linalg.norm(points - T[:3, 3], axis=1))) + c.match_m
        centres = vmap.occupied_centres_near(T[:3, 3], reach,
                                             first_hit_before=vmap.frames_integrated - c.settled_frames + 1)
        found = align_translation(points, normals, centres, max_match_m=c.match_m, ground_z_m=ground_z_m,
                                  free_axes=tuple(axis in c.axes for axis in "xyz"))
        return self._fold(found)

    def _across_on(self) -> bool:
        """Whether frames are laid onto keyframes across (`DriftConfig.horizontal`)."""
        c = self.config
        if c.axes != "z":
            return False
        return c.horizontal == "keyframes" or (c.horizontal == "auto" and self.across_since_s is not None)

    def _watch_wander(self, time_s: float, measured: "Measured | None") -> None:
        """Count the aligned frames whose height offset shows the estimate wandering; enough
        of them mark the wander seen (`height_uncertainty_m`) and, with "auto", turn
        keyframes on across for the rest of the flight."""
        c = self.config
        if self.wander_seen_s is not None or measured is None or not measured.accepted:
            return
        if abs(float(self.offset_m[2])) > c.auto_height_wander_m:
            self._wandered_frames += 1
            if self._wandered_frames >= c.auto_frames:
                self.wander_seen_s = time_s
                if c.horizontal == "auto":
                    self.across_since_s = time_s
                    self._keyframe_due = True

    def height_uncertainty_m(self, now_s: float) -> float:
        """How far the map's frame may stand off in height by now (`DriftConfig`): 0 until a
        frame has been laid onto the ground (and, with `height_band_before_wander` off, until
        the estimate has been seen to wander), then growing with the time since one last was."""
        c = self.config
        if self.ground_seen_s is None or (self.wander_seen_s is None and not c.height_band_before_wander):
            return 0.0
        age_s = max(float(now_s) - self.ground_seen_s, 0.0)
        return float(min(c.height_wander_m_per_sqrt_s * np.sqrt(age_s), c.max_height_uncertainty_m))

    def across_uncertainty_m(self, age_s) -> np.ndarray:
        """Per age (seconds since a voxel last returned): how far the map's frame may have
        moved across meanwhile (`DriftConfig`); zeros until the estimate has been seen to wander."""
        age = np.maximum(np.asarray(age_s, dtype=float), 0.0)
        if self.wander_seen_s is None:
            return np.zeros(age.shape)
        c = self.config
        return np.minimum(c.across_wander_m_per_sqrt_s * np.sqrt(age), c.max_across_uncertainty_m)

    def _across(self, time_s: float, points: np.ndarray, normals: np.ndarray, measured: "Measured | None") -> None:
        """Lay the frame onto the keyframe in x and y, take the shift into the offset whole
        (the frame is then placed by it too), let the offset decay towards the estimate, and
        ask for a new keyframe when this one is old or the view has moved off it."""
        c = self.config
        if self._last_t is not None and time_s > self._last_t and c.horizontal_leak_s > 0:
            decay = np.exp(-(time_s - self._last_t) / c.horizontal_leak_s)
            self.offset_m = np.array([self.offset_m[0] * decay, self.offset_m[1] * decay, self.offset_m[2]])
        self._last_t = time_s
        if self._keyframe is None or len(self._keyframe) < MIN_KEYFRAME_POINTS:
            self._keyframe_due = True
            return
        z = float(measured.alignment.shift_m[2]) if measured is not None and measured.accepted else 0.0
        still = self._still(points)
        found = align_translation(points[still] + [0.0, 0.0, z], normals[still], self._keyframe,
                                  max_match_m=c.keyframe_match_m, free_axes=(True, True, False))
        share = found.matched_share if found is not None else 0.0
        if found is not None and share >= c.keyframe_min_share and found.residual_m <= c.keyframe_max_residual_m \
                and float(np.linalg.norm(found.shift_m)) <= c.keyframe_max_shift_m:
            xy = self.offset_m[:2] + found.shift_m[:2]
            size = float(np.linalg.norm(xy))
            if size > c.max_horizontal_offset_m:
                xy *= c.max_horizontal_offset_m / size
            self.offset_m = np.array([xy[0], xy[1], self.offset_m[2]])
            self.largest_m = max(self.largest_m, float(np.linalg.norm(self.offset_m)))
            self.horizontal_frames += 1
        if time_s - self._keyframe_t > c.keyframe_s or share < 0.5:
            self._keyframe_due = True

    def _still(self, points: np.ndarray) -> np.ndarray:
        """Which points are not on or near a tracked moving obstacle (within its radius and
        `MOVER_CLEARANCE_M`, across): a mover in the keyframe and in the frame would be read
        as the vehicle's own move (replayed in indoor-dynamic-3d: 0.65 m across)."""
        keep = np.ones(len(points), dtype=bool)
        for centre, radius in self._movers:
            c = np.asarray(centre, dtype=float)
            keep &= np.hypot(points[:, 0] - c[0], points[:, 1] - c[1]) > float(radius) + MOVER_CLEARANCE_M
        return keep

    def _ground_lost(self) -> bool:
        """True until the offset has caught up with the ground (the last measured shift well
        inside `match_m`), or when no frame has seen the ground for a while."""
        return self._ground_seen_frame is None or self._ground_shift_m > 0.5 * self.config.match_m or \
            self._frames - self._ground_seen_frame > self.config.ground_lost_frames

    def _on_ground(self, points: np.ndarray, normals: np.ndarray, ground_z_m: float) -> Alignment | None:
        c = self.config
        window = c.ground_window_m if self._ground_lost() else c.match_m
        fit = ground_height_shift(points, normals, ground_z_m, window_m=window)
        if fit is None:
            return None
        return Alignment(np.array([0.0, 0.0, fit.shift_z_m]), fit.points, fit.points / len(points), fit.spread_m,
                         np.array([[0.0, 0.0, 1.0]]))

    def _fold(self, found: Alignment | None, wide: bool = False) -> "Measured | None":
        """Take an accepted measured shift into the offset (in part: a low-pass). On the
        ground (`c.axes == "z"`) what counts is how much ground was seen, not its share of
        the view, and there is no deadband: a measured plane has no voxel-centre bias."""
        c = self.config
        if found is None:
            return None
        ground = c.axes == "z"
        size = float(np.linalg.norm(found.shift_m))
        max_shift = c.ground_window_m if wide else c.max_shift_m
        min_share = 0.0 if ground else c.min_matched_share
        deadband = 0.0 if ground else c.deadband_m
        if size > max_shift or found.matched_share < min_share or found.residual_m > c.max_residual_m:
            self.rejected += 1
            return Measured(found, False, np.zeros(3))
        step = np.zeros(3)
        if size > deadband:  # (a new array: readers on other threads see one or the other)
            step = c.gain * found.shift_m * (1.0 - deadband / size)
            step *= min(1.0, c.max_step_m / max(float(np.linalg.norm(step)), 1e-12))
            self.offset_m = self.offset_m + step
            self.largest_m = max(self.largest_m, float(np.linalg.norm(self.offset_m)))
        self.aligned += 1
        return Measured(found, True, found.shift_m - step)

    def summary(self) -> dict:
        return {"aligned_frames": self.aligned, "rejected_frames": self.rejected,
                "horizontal_frames": self.horizontal_frames,
                "across_since_s": None if self.across_since_s is None else round(self.across_since_s, 2),
                "wander_seen_s": None if self.wander_seen_s is None else round(self.wander_seen_s, 2),
                "ms_per_aligned_frame": round(1000 * self.seconds / max(self.aligned + self.rejected, 1), 1),
                "offset_m": np.round(self.offset_m, 3).tolist(), "largest_offset_m": round(self.largest_m, 3)}


class MapFrameLink:
    """A vehicle link as the map sees it: positions in the map's frame (the autopilot's
    estimate + the drift's offset), setpoints taken back to the autopilot's frame as they go
    out. Everything else is the link's own."""

    def __init__(self, link, drift: EstimateDrift):
        object.__setattr__(self, "_link", link)
        object.__setattr__(self, "_drift", drift)

    @property
    def position_m(self) -> np.ndarray:
        return self._link.position_m + self._drift.offset_m

    def send_setpoint_blocking(self, position_m, velocity_m_s, yaw_deg: float, acceleration_m_s2=None) -> None:
        self._link.send_setpoint_blocking(np.asarray(position_m, dtype=float) - self._drift.offset_m, velocity_m_s,
                                          yaw_deg, acceleration_m_s2)

    def __getattr__(self, name):
        return getattr(self._link, name)

    def __setattr__(self, name, value) -> None:  # (tests move a fake vehicle through this)
        if name == "position_m":
            value = np.asarray(value, dtype=float) - self._drift.offset_m
        setattr(self._link, name, value)
