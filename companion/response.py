"""A fixed setpoint sequence flown through any autopilot, and how the vehicle answered it.

The same manoeuvres, sent the same way the companion sends its setpoints (position,
velocity and acceleration feed-forward, 20 Hz of the autopilot's clock), through PX4 or
Trilha's SITL, so that their responses can be compared and the SITL calibrated against
PX4: a position step, a cruise that stops dead (the companion's trajectory hold), a turn
at speed, a climb and a descent.

`manoeuvres()` and `analyse()` are pure; `fly_manoeuvres()` talks MAVLink (pymavlink,
blocking: a command-line tool and tests run it, never the service's event loop).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

HOVER_ENU = np.array([0.0, 0.0, 2.0])  # relative to where the vehicle stands when it starts
SETPOINT_PERIOD_S = 0.05


@dataclass(frozen=True)
class Sequence:
    """Setpoints at a fine step: t (s), position, velocity, acceleration (ENU), phase name."""

    t_s: np.ndarray
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    acceleration_m_s2: np.ndarray
    phase: np.ndarray  # str per sample
    feed_forward: np.ndarray  # bool per sample: False sends the position alone

    def at(self, t_s: float) -> int:
        return int(min(max(np.searchsorted(self.t_s, t_s), 0), len(self.t_s) - 1))

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])


class _Builder:
    def __init__(self, dt: float = 0.01):
        self.dt = dt
        self.rows: list[tuple] = []
        self.t = 0.0
        self.p = HOVER_ENU.copy()

    def hold(self, seconds: float, phase: str, target=None, feed_forward: bool = True) -> None:
        if target is not None:
            self.p = np.asarray(target, dtype=float)
        for _ in range(int(round(seconds / self.dt))):
            self.rows.append((self.t, self.p.copy(), np.zeros(3), np.zeros(3), phase, feed_forward))
            self.t += self.dt

    def line(self, delta, speed_m_s: float, accel_m_s2: float, phase: str, stop: str = "brake") -> None:
        """Along `delta` with a trapezoid speed profile; `stop="dead"` ends at full speed
        (the setpoint then holds where it is: the companion's stall)."""
        delta = np.asarray(delta, dtype=float)
        length = float(np.linalg.norm(delta))
        u = delta / length
        s = v = 0.0
        start = self.p.copy()
        while s < length:
            left = length - s
            if stop == "brake" and left <= v * v / (2 * accel_m_s2) + 1e-9:
                a = -v * v / (2 * max(left, 1e-6))
            elif v < speed_m_s:
                a = accel_m_s2
            else:
                a = 0.0
            self.rows.append((self.t, start + u * s, u * v, u * a, phase, True))
            v = max(min(v + a * self.dt, speed_m_s), 0.0)
            s += v * self.dt
            self.t += self.dt
            if v <= 0 and a < 0:
                break
        self.p = start + u * min(s, length)

    def arc(self, centre, radius_m: float, from_rad: float, to_rad: float, speed_m_s: float, phase: str) -> None:
        """A circular arc at constant speed (horizontal): velocity and centripetal acceleration."""
        omega = speed_m_s / radius_m * math.copysign(1.0, to_rad - from_rad)
        angle = from_rad
        c = np.asarray(centre, dtype=float)
        while (to_rad - angle) * omega > 0:
            radial = np.array([math.cos(angle), math.sin(angle), 0.0])
            tangent = np.array([-math.sin(angle), math.cos(angle), 0.0]) * math.copysign(1.0, omega)
            self.rows.append((self.t, c + radius_m * radial, tangent * speed_m_s,
                              -radial * speed_m_s ** 2 / radius_m, phase, True))
            angle += omega * self.dt
            self.t += self.dt
        self.p = c + radius_m * np.array([math.cos(to_rad), math.sin(to_rad), 0.0])

    def build(self) -> Sequence:
        t, p, v, a, phase, ff = zip(*self.rows)
        return Sequence(np.array(t), np.array(p), np.array(v), np.array(a), np.array(phase), np.array(ff))


def manoeuvres(speed_m_s: float = 1.0, accel_m_s2: float = 1.5, turn_radius_m: float = 0.7) -> Sequence:
    """The sequence, in the frame where the vehicle started (it hovers at `HOVER_ENU` first)."""
    b = _Builder()
    b.hold(5.0, "settle")
    b.hold(6.0, "position step", target=b.p + [2.0, 0.0, 0.0], feed_forward=False)
    b.line([0.0, 3.0, 0.0], speed_m_s, accel_m_s2, "cruise", stop="dead")
    b.hold(5.0, "stop")
    # A turn at speed: east, a quarter circle to the north, north, braking to a stop.
    b.line([1.5, 0.0, 0.0], speed_m_s, accel_m_s2, "cruise", stop="none")
    start = b.p.copy()
    b.arc(start + [0.0, turn_radius_m, 0.0], turn_radius_m, -math.pi / 2, 0.0, speed_m_s, "turn")
    b.line([0.0, 1.5, 0.0], speed_m_s, accel_m_s2, "cruise")
    b.hold(3.0, "stop")
    b.line([0.0, 0.0, 1.5], min(speed_m_s, 0.75), accel_m_s2, "climb")
    b.hold(3.0, "stop")
    b.line([0.0, 0.0, -1.5], min(speed_m_s, 0.75), accel_m_s2, "descent")
    b.hold(3.0, "stop")
    return b.build()


def analyse(sequence: Sequence, t_s, position_m) -> dict:
    """Per phase: distance from the setpoint (p50, p95, max), along-track error (negative
    behind) and, for the dead stop, how far the vehicle overshot the stop point; for the
    position step, the overshoot and the time to come within 10 cm."""
    t = np.asarray(t_s, dtype=float)
    pos = np.asarray(position_m, dtype=float)
    idx = np.array([sequence.at(v) for v in t])
    sp, vel = sequence.position_m[idx], sequence.velocity_m_s[idx]
    phase = sequence.phase[idx]
    err = pos - sp
    dist = np.linalg.norm(err, axis=1)
    out: dict = {}
    for name in dict.fromkeys(sequence.phase):
        m = phase == name
        if not m.any():
            continue
        row = {"p50_m": round(float(np.percentile(dist[m], 50)), 3), "p95_m": round(float(np.percentile(dist[m], 95)), 3),
               "max_m": round(float(dist[m].max()), 3)}
        speed = np.linalg.norm(vel[m], axis=1)
        moving = speed > 0.2
        if moving.any():
            along = np.einsum("ij,ij->i", err[m][moving], vel[m][moving] / speed[moving, None])
            row["along_p5_m"] = round(float(np.percentile(along, 5)), 3)
        out[name] = row
    # The dead stop after the first cruise: overshoot beyond the stop point, along the cruise.
    first_stop = np.flatnonzero(sequence.phase == "stop")[0]
    stop_at, stop_t = sequence.position_m[first_stop], sequence.t_s[first_stop]
    direction = sequence.velocity_m_s[first_stop - 1] / max(np.linalg.norm(sequence.velocity_m_s[first_stop - 1]), 1e-9)
    after = (t >= stop_t) & (t <= stop_t + 5.0)
    if after.any():
        out["dead_stop_overshoot_m"] = round(float(((pos[after] - stop_at) @ direction).max()), 3)
    step = np.flatnonzero(sequence.phase == "position step")
    if len(step):
        step_t, target = sequence.t_s[step[0]], sequence.position_m[step[0]]
        origin = sequence.position_m[step[0] - 1]
        axis = (target - origin) / np.linalg.norm(target - origin)
        m = (t >= step_t) & (t <= sequence.t_s[step[-1]])
        if m.any():
            progress = (pos[m] - origin) @ axis
            out["step_overshoot_m"] = round(float(progress.max() - np.linalg.norm(target - origin)), 3)
            within = np.flatnonzero(np.linalg.norm(pos[m] - target, axis=1) < 0.1)
            out["step_settle_s"] = round(float(t[m][within[0]] - step_t), 2) if len(within) else None
            rise = np.flatnonzero(progress >= 0.9 * np.linalg.norm(target - origin))
            out["step_rise_90_s"] = round(float(t[m][rise[0]] - step_t), 2) if len(rise) else None
    return out


# --- flying it over MAVLink ------------------------------------------------------------

# SET_POSITION_TARGET_LOCAL_NED type_mask: use position, velocity, acceleration and yaw
# (ignore yaw rate), or the position and yaw alone.
MASK_FEED_FORWARD = 0b0000_1000_0000_0000
MASK_POSITION_ONLY = 0b0000_1001_1111_1000
PX4_MAIN_OFFBOARD = 6  # PX4's main mode (custom_mode >> 16)


def fly_manoeuvres(url: str, sequence: Sequence, timeout_s: float = 180.0, correction_gain: float = 0.0,
                   integral_gain: float = 0.0, bias_feed_forward: bool = False) -> dict:
    """Fly `sequence` through the autopilot at `url` (pymavlink, e.g. udpin:127.0.0.1:14540):
    stream the first setpoint, switch to OFFBOARD, arm, then run the sequence on the
    autopilot's clock, land. Returns the recorded t, position (ENU, relative to where it
    started) and the analysis."""
    from pymavlink import mavutil

    from companion.tracking_error import SetpointCorrector, VelocityBiasEstimator
    from mapping.frames import enu_to_ned, ned_to_enu

    mavlink = mavutil.mavlink
    corrector = SetpointCorrector(correction_gain, integral_gain)  # the companion's outer loop, as it flies
    velocity_bias = VelocityBiasEstimator()  # ... and its velocity feed-forward, with `bias_feed_forward`

    master = mavutil.mavlink_connection(url, source_system=245, source_component=191)
    deadline = time.monotonic() + timeout_s
    hb = master.wait_heartbeat(timeout=30)
    if hb is None:
        raise ConnectionError(f"no heartbeat on {url}")
    target = (master.target_system, master.target_component or 1)
    mav = master.mav
    mav.command_long_send(*target, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                          mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20_000, 0, 0, 0, 0, 0)  # 50 Hz

    def position():
        msg = master.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=2)
        if msg is None:
            raise ConnectionError("the autopilot sends no LOCAL_POSITION_NED")
        t = msg.time_boot_ms / 1000.0
        p = ned_to_enu([msg.x, msg.y, msg.z])
        velocity_bias.add(t, p, ned_to_enu([msg.vx, msg.vy, msg.vz]))
        return t, p

    for _ in range(25):  # let the estimate settle a little at rest; the sequence is relative to it
        _, origin = position()

    def send(p, v, a, feed_forward: bool, boot_ms: int) -> None:
        n = enu_to_ned(p + origin)
        vn, an = enu_to_ned(v), enu_to_ned(a)
        mask = MASK_FEED_FORWARD if feed_forward else MASK_POSITION_ONLY
        mav.set_position_target_local_ned_send(boot_ms, *target, mavlink.MAV_FRAME_LOCAL_NED, mask, *n, *vn, *an,
                                               math.radians(90.0), 0.0)

    def heartbeat():
        mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)

    # Stream the hover point, ask for OFFBOARD, arm.
    hover = sequence.position_m[0]
    last_hb = 0.0
    state = "offboard"
    asked = 0.0
    while True:
        if time.monotonic() > deadline:
            raise TimeoutError(f"the autopilot did not take OFFBOARD and arm ({state})")
        t, p = position()
        send(hover - [0, 0, hover[2]], np.zeros(3), np.zeros(3), True, int(t * 1000))
        if time.monotonic() - last_hb > 1.0:
            heartbeat()
            last_hb = time.monotonic()
        beat = master.messages.get("HEARTBEAT")
        offboard = beat is not None and (beat.custom_mode >> 16) & 0xFF == PX4_MAIN_OFFBOARD
        armed = beat is not None and beat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if time.monotonic() - asked > 1.0:
            asked = time.monotonic()
            if not offboard:
                mav.command_long_send(*target, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                      mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_OFFBOARD, 0, 0, 0, 0, 0)
            elif not armed:
                mav.command_long_send(*target, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        if offboard and armed:
            break
        state = "arming" if offboard else "offboard"
    # Climb to the hover point, then the sequence on the autopilot's clock.
    climb_until = None
    times, positions = [], []
    seq_t0 = None
    next_send = -1.0
    while True:
        if time.monotonic() > deadline:
            raise TimeoutError("the sequence did not finish in time")
        t, p = position()
        if time.monotonic() - last_hb > 1.0:
            heartbeat()
            last_hb = time.monotonic()
        if seq_t0 is None:
            if t >= next_send:
                send(hover, np.zeros(3), np.zeros(3), True, int(t * 1000))
                next_send = t + SETPOINT_PERIOD_S
            if climb_until is None:
                climb_until = t + 8.0
            near = np.linalg.norm(p - origin - hover) < 0.3
            if near:
                climb_until = min(climb_until, t + 2.0)
            if t >= climb_until:
                seq_t0 = t
            continue
        tau = t - seq_t0
        if tau > sequence.duration_s:
            break
        times.append(tau)
        positions.append(p - origin)
        if t >= next_send:
            i = sequence.at(tau)
            target_p = corrector(tau, sequence.position_m[i], p - origin, sequence.velocity_m_s[i])
            target_v = sequence.velocity_m_s[i] - (velocity_bias.bias_m_s(t) if bias_feed_forward else 0.0)
            send(target_p, target_v, sequence.acceleration_m_s2[i],
                 bool(sequence.feed_forward[i]), int(t * 1000))
            next_send = t + SETPOINT_PERIOD_S
    mav.command_long_send(*target, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
    master.close()
    t_arr, p_arr = np.array(times), np.array(positions)
    return {"t_s": t_arr, "position_m": p_arr, "analysis": analyse(sequence, t_arr, p_arr)}


# --- `trilha bench response` ---------------------------------------------------------

def register_into(bsub) -> None:
    r = bsub.add_parser("response", help="fly one fixed setpoint sequence (step, dead stop, turn, climb) through PX4 "
                                         "SIH and Trilha's SITL and compare how each vehicle followed it")
    r.add_argument("--autopilots", default="px4,sitl", help="comma-separated: px4, sitl (px4 response), sitl-ideal")
    r.add_argument("--runs", type=int, default=2, help="runs per autopilot (seeds 0..N-1 for the SITL)")
    r.add_argument("--gain", type=float, default=0.0, help="the companion's outer-loop gain (0: setpoints as they are)")
    r.add_argument("--integral-gain", type=float, default=0.0, help="the outer loop's integral gain, 1/s")
    r.add_argument("--bias-feed-forward", action="store_true",
                   help="take the drift of the position estimate beyond the velocity estimate off the velocity "
                        "sent, as the companion does")
    r.add_argument("--out", default="out/bench-response", metavar="DIR")
    r.set_defaults(handler=run_bench)


def fly_with(autopilot: str, seed: int = 0, gain: float = 0.0, sitl_speed: float = 1.0, integral_gain: float = 0.0,
             bias_feed_forward: bool = False) -> dict:
    """Boot the autopilot ("px4", "sitl" or "sitl-ideal"), fly `manoeuvres()` through it, stop it:
    the analysis."""
    import socket
    import subprocess
    import sys

    from companion import px4_sitl

    sequence = manoeuvres()
    if autopilot == "px4":
        px4 = px4_sitl.start()
        try:
            return fly_manoeuvres("udpin:127.0.0.1:14540", sequence, correction_gain=gain, integral_gain=integral_gain,
                                  bias_feed_forward=bias_feed_forward)["analysis"]
        finally:
            px4.stop()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    response = "ideal" if autopilot == "sitl-ideal" else "px4"
    sitl = subprocess.Popen([sys.executable, "-m", "companion", "sitl", "--world", "none", "--mavlink",
                             f"udpout:127.0.0.1:{port}", "--gcs", "none", "--sensors", "none", "--no-camera",
                             "--seed", str(seed), "--response", response, "--speed", f"{sitl_speed:g}"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        return fly_manoeuvres(f"udpin:127.0.0.1:{port}", sequence, correction_gain=gain, integral_gain=integral_gain,
                              bias_feed_forward=bias_feed_forward)["analysis"]
    finally:
        sitl.terminate()
        sitl.wait(timeout=10)


PHASES = ("settle", "cruise", "stop", "turn", "climb", "descent")


def summarise(results: dict[str, list[dict]]) -> str:
    """Per autopilot, the mean over its runs of each phase's p95 distance from the setpoint."""
    names = list(results)
    lines = ["| measure | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]

    def mean(runs, get):
        vals = [get(r) for r in runs if get(r) is not None]
        return f"{np.mean(vals):.2f} ({min(vals):.2f}-{max(vals):.2f})" if vals else "-"

    for phase in PHASES:
        lines.append(f"| {phase}: distance from setpoint p95 m | " +
                     " | ".join(mean(results[n], lambda r, ph=phase: (r.get(ph) or {}).get("p95_m")) for n in names) + " |")
    for key, label in (("dead_stop_overshoot_m", "overshoot after a dead stop from 1 m/s, m"),
                       ("step_rise_90_s", "2 m position step: 90% rise time s"),
                       ("step_overshoot_m", "2 m position step: overshoot m")):
        lines.append(f"| {label} | " + " | ".join(mean(results[n], lambda r, k=key: r.get(k)) for n in names) + " |")
    return "\n".join(lines)


def run_bench(args) -> int:
    import json
    from pathlib import Path

    from companion.bench_cli import _progress

    from companion import px4_sitl
    from companion.cli import UserError

    autopilots = [a.strip() for a in args.autopilots.split(",") if a.strip()]
    unknown = [a for a in autopilots if a not in ("px4", "sitl", "sitl-ideal")]
    if unknown or not autopilots or args.runs < 1:
        raise UserError(f"--autopilots takes px4, sitl, sitl-ideal (got {args.autopilots!r}); --runs at least 1")
    if "px4" in autopilots and px4_sitl.find_runner() is None:
        raise UserError(px4_sitl.how_to_enable())
    results: dict[str, list[dict]] = {}
    jobs = [(a, s) for a in autopilots for s in range(args.runs)]
    for i, (autopilot, seed) in enumerate(jobs):
        _progress(i, len(jobs), f"{autopilot} run {seed}")
        try:
            results.setdefault(autopilot, []).append(fly_with(autopilot, seed, args.gain, integral_gain=args.integral_gain,
                                                              bias_feed_forward=args.bias_feed_forward))
        except Exception as exc:  # one failed run is reported, the others still count
            print(f"\n{autopilot} run {seed} failed: {exc}")
    _progress(len(jobs), len(jobs), "done")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "runs.json").write_text(json.dumps(results, indent=1))
    flags = f" --integral-gain {args.integral_gain:g}" + (" --bias-feed-forward" if args.bias_feed_forward else "")
    summary = (f"`trilha bench response --runs {args.runs} --gain {args.gain:g}{flags}`: mean (min-max) over runs\n\n"
               + summarise(results))
    (out / "summary.md").write_text(summary + "\n")
    print(summary)
    return 0
