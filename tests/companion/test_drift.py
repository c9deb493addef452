"""The map's frame: an estimate that wanders under the vehicle is corrected by laying its depth
frames onto the map, and the link converts between that frame and the autopilot's."""

from __future__ import annotations

import numpy as np

from companion.drift import DriftConfig, EstimateDrift, MapFrameLink
from mapping.depth import Intrinsics, look_at, render_depth
from mapping.sensor_wire import DepthFrame
from mapping.voxel_map import VoxelMap
from tests.mapping.test_alignment import CLUTTER, _world

K = Intrinsics.from_fov(160, 120, 87.0)


def _fly(wander, frames: int = 90, config: DriftConfig | None = None):
    """Frames seen from the truth (a slow sweep past the clutter), placed by an estimate
    that is `wander(i)` off it; each aligned, then integrated as the companion does."""
    world = _world(CLUTTER)
    vmap = VoxelMap(world.bounds_min, world.bounds_max, 0.1)
    drift = EstimateDrift(config or DriftConfig())
    errors = []
    for i in range(frames):
        eye = np.array([1.5 + 0.01 * i, 5.0 + 0.3 * np.sin(i / 15), 1.5])
        T = look_at(eye, eye + [1.0, 0.2 * np.cos(i / 10), -0.35])
        depth = render_depth(world, K, T, 160, 120)
        estimate = T.copy()
        estimate[:3, 3] += wander(i)
        frame = drift.placed(DepthFrame(i / 15, depth, (K.fx, K.fy, K.cx, K.cy), estimate, 0.3, 8.0), vmap,
                             ground_z_m=0.0)
        vmap.insert_depth(frame.depth_m, frame.intrinsics, frame.T_world_camera, frame.max_range_m)
        errors.append(wander(i) + drift.offset_m)  # where the map frame has the vehicle, less the truth
    return drift, np.array(errors)


def test_a_height_that_wanders_is_held_on_the_ground_and_a_move_across_followed_by_keyframes():
    off = np.array([0.4, -0.3, 0.6])
    wander = lambda i: off * np.clip(0.3 + (i - 40) / 30, 0.3, 1.0)  # noqa: E731
    # The height follows the known ground: from the first frame, whatever the estimate's
    # height was then (the ground does not move with it).
    drift, errors = _fly(wander, frames=120, config=DriftConfig(horizontal="keyframes"))
    assert drift.aligned > 30 and drift.rejected <= 3, drift.summary()
    assert np.all(np.abs(errors[20:, 2]) < 0.05), (drift.summary(), errors[:, 2])
    # Across, what the estimate said at first is the map's frame (nothing tells it otherwise,
    # and the offset decays towards the estimate); the move after that is followed.
    assert drift.horizontal_frames > 20, drift.summary()
    moved = errors[-1, :2] - errors[39, :2]
    estimate_moved = np.linalg.norm(0.7 * off[:2])  # 0.35 m
    # (what is left: the decay towards the estimate, ~0.08 m over these 5 s, and y, which this
    # scene pins down less well than x)
    assert np.linalg.norm(moved) < 0.4 * estimate_moved, (drift.summary(), moved)
    drift, errors = _fly(wander, frames=120, config=DriftConfig(horizontal="none"))
    np.testing.assert_allclose(errors[-1, :2], off[:2])  # with "none": not followed at all


def test_auto_keyframes_begin_when_the_ground_shows_the_estimate_wandering():
    off = np.array([0.4, -0.3, 0.6])
    wander = lambda i: off * np.clip(0.3 + (i - 40) / 30, 0.3, 1.0)  # noqa: E731
    drift, errors = _fly(wander, frames=120, config=DriftConfig(horizontal="auto"))
    # 0.18 m up from the first frame on: over 0.15 m for 10 aligned frames (every other one)
    assert drift.across_since_s is not None and drift.across_since_s < 2.0, drift.summary()
    assert drift.horizontal_frames > 20, drift.summary()
    moved = errors[-1, :2] - errors[39, :2]
    assert np.linalg.norm(moved) < 0.5 * np.linalg.norm(0.7 * off[:2]), (drift.summary(), moved)


def test_auto_leaves_an_estimate_that_holds_its_height_uncorrected_across():
    # Exact: nothing to correct, and keyframes would only add error.
    drift, errors = _fly(lambda i: np.zeros(3), frames=120, config=DriftConfig(horizontal="auto"))
    assert drift.across_since_s is None and drift.horizontal_frames == 0, drift.summary()
    assert np.max(np.abs(errors)) < 0.02, drift.summary()
    # A drift across with an exact height is not seen as wander (set "keyframes" for it).
    off = np.array([0.3, 0.2, 0.0])
    drift, errors = _fly(lambda i: off * np.clip((i - 40) / 30, 0.0, 1.0), frames=120,
                         config=DriftConfig(horizontal="auto"))
    assert drift.across_since_s is None, drift.summary()
    np.testing.assert_allclose(errors[-1, :2], off[:2])


def test_an_estimate_that_wanders_off_is_followed_back_onto_the_map():
    off = np.array([0.4, -0.3, 0.25])
    # 0.55 m in 2 s, once the map has held its first frames for 2 s (a wander from the first
    # frame on is the map's frame: what the vehicle saw first is where it is, for it).
    drift, errors = _fly(lambda i: off * np.clip((i - 40) / 30, 0.0, 1.0), frames=120,
                         config=DriftConfig(axes="xyz", gain=0.5, max_step_m=0.05))
    assert drift.aligned > 30 and drift.rejected <= 3
    # The map frame holds the vehicle where it is, within the voxels' half-size and the filter's
    # lag, where the estimate alone is 0.55 m off.
    assert np.linalg.norm(errors[-1]) < 0.1, (drift.summary(), errors[-1])
    assert np.max(np.linalg.norm(errors, axis=1)) < 0.15, drift.summary()


def test_an_estimate_that_holds_true_is_left_alone():
    drift, errors = _fly(lambda i: np.zeros(3), frames=120, config=DriftConfig(axes="xyz"))
    # (Voxel centres hold surfaces on the voxel lattice half a voxel off: the offset may take in some of that.)
    assert np.max(np.linalg.norm(errors, axis=1)) < 0.06, drift.summary()
    drift, errors = _fly(lambda i: np.zeros(3), frames=120)
    assert np.max(np.abs(errors[:, 2])) < 0.02, drift.summary()


def test_an_estimate_that_holds_true_is_left_alone_by_all_three_axes():
    drift, errors = _fly(lambda i: np.zeros(3), frames=120, config=DriftConfig(axes="xyz"))
    # (Voxel centres hold surfaces on the voxel lattice half a voxel off: the offset may take in some of that.)
    assert np.max(np.linalg.norm(errors, axis=1)) < 0.06, drift.summary()


class _Link:
    def __init__(self):
        self.position_m = np.array([1.0, 2.0, 3.0])
        self.sent = None

    def send_setpoint_blocking(self, position_m, velocity_m_s, yaw_deg, acceleration_m_s2=None):
        self.sent = np.asarray(position_m)


def test_the_link_speaks_the_maps_frame_and_sends_in_the_autopilots():
    drift, link = EstimateDrift(), _Link()
    drift.offset_m = np.array([0.5, -0.5, 0.1])
    seen = MapFrameLink(link, drift)
    np.testing.assert_allclose(seen.position_m, [1.5, 1.5, 3.1])
    seen.send_setpoint_blocking([2.0, 2.0, 2.0], np.zeros(3), 0.0)
    np.testing.assert_allclose(link.sent, [1.5, 2.5, 1.9])
    seen.position_m = np.array([0.5, -0.5, 0.1])  # a test moving the vehicle moves it in the map's frame
    np.testing.assert_allclose(link.position_m, [0.0, 0.0, 0.0])
    assert seen.sent is link.sent  # the rest is the link's own


def test_points_on_a_moving_obstacle_are_not_used_across():
    drift = EstimateDrift()
    drift._movers = [(np.array([5.0, 5.0, 1.5]), 0.4)]
    points = np.array([[5.0, 5.3, 1.5], [5.0, 5.85, 3.0], [5.0, 6.0, 1.5], [2.0, 2.0, 1.0]])
    np.testing.assert_array_equal(drift._still(points), [False, False, True, True])


def test_the_height_uncertainty_grows_while_no_frame_sees_the_ground_once_the_estimate_wanders():
    """Only an estimate that the ground showed wandering gets a height band, and it grows with
    the time since a frame was last laid onto the ground (sqrt, capped); one that holds its
    height gets none, however long."""
    off = np.array([0.0, 0.0, 0.6])
    drift, _ = _fly(lambda i: off * np.clip(0.3 + (i - 40) / 30, 0.3, 1.0), frames=120,
                    config=DriftConfig(horizontal="none"))
    assert drift.wander_seen_s is not None and drift.across_since_s is None, drift.summary()  # ("none": not across)
    last = drift.ground_seen_s
    assert last is not None and last > 7.0  # (the last frames saw the ground)
    c = drift.config
    assert drift.height_uncertainty_m(last) == 0.0
    np.testing.assert_allclose(drift.height_uncertainty_m(last + 4.0), 2.0 * c.height_wander_m_per_sqrt_s)
    assert drift.height_uncertainty_m(last + 1e4) == c.max_height_uncertainty_m
    exact, _ = _fly(lambda i: np.zeros(3), frames=120, config=DriftConfig(horizontal="auto", height_band_before_wander=False))
    assert exact.wander_seen_s is None and exact.height_uncertainty_m(1e4) == 0.0


def test_the_height_band_grows_before_any_wander_is_seen_by_default():
    """A wander that begins high up, where the camera sees no ground, is never seen before it
    matters: by default an estimate that has held its height so far gets the band too, from
    the last frame laid onto the ground; none before the ground was ever seen."""
    held, _ = _fly(lambda i: np.zeros(3), frames=120, config=DriftConfig(horizontal="auto"))
    assert held.wander_seen_s is None, held.summary()
    last = held.ground_seen_s
    assert last is not None
    c = held.config
    assert held.height_uncertainty_m(last) == 0.0
    np.testing.assert_allclose(held.height_uncertainty_m(last + 4.0), 2.0 * c.height_wander_m_per_sqrt_s)
    assert held.height_uncertainty_m(last + 1e4) == c.max_height_uncertainty_m
    assert EstimateDrift().height_uncertainty_m(1e4) == 0.0  # (no ground seen yet: nothing to grow from)
