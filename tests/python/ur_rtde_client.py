#!/usr/bin/env python3
"""The PyPI `ur-rtde` package, as an independent RTDE client, against the digital twin.

Checks: RTDEReceiveInterface reads actual_q and actual_TCP_pose; RTDEControlInterface
streams servoJ for 5 s and the twin's joints follow the commanded trajectory within
1e-3 rad; speedJ moves the joint at the commanded speed; stopJ brings it to rest.
Prints "N passed, N failed".

What the servoJ figure compares, and why not at the same instant. servoj does not put
the joints on its target: per the URScript manual, `gain` is the P-term that adjusts the
current position towards the target and `lookahead_time` "projects the current position
forward in time with the current velocity". A servo that drives the projected position
q + lookahead_time * qd onto the target trails a target moving at constant speed by
exactly lookahead_time (zero acceleration means target - q = lookahead_time * qd). Real
controllers show it: servoj(q, 0, 0, 0.002, 0.03, 1200) streamed at 500 Hz lags its targets
by ~34 ms against 4-6 ms for the communication alone (Universal_Robots_Client_Library
issue #86). At this check's peak speed (0.126 rad/s) and ur_rtde's default lookahead
(0.1 s) that is 13 mrad, so no controller, real or simulated, meets 1e-3 rad against the
target of the same instant; the figure is printed all the same.

So the check compares every sample of actual_q with the commanded trajectory one constant
lag earlier. The trajectory is a function of the controller's own clock (the `timestamp`
of its data packages): on each package the client commands the trajectory at that
package's time, as a client synchronised to its robot does. The lag is fitted over the
whole stream (0.5 ms grid) and must lie between lookahead_time and lookahead_time +
MAX_TRANSPORT_S (the cycles a target takes from the client's read of a package into the
controller's servo), so a late, drifting or too-early arm cannot hide in it. A second,
shorter stream at lookahead 0.03 s / gain 1200 must show its own lag, within its own
bounds (30-80 ms against 100-150 ms): the delay is the servo's, set by its parameters.
On one clock, a twin whose physics runs slower than real time (a loaded machine)
stretches the motion in wall time but cannot fake or spoil the tracking; its real-time
factor is printed.
"""
import argparse
import math
import sys
import time

import rtde_control
import rtde_receive

FAILED = []
PASSED = []

# servoj's parameters of the main stream: ur_rtde's defaults for lookahead and gain.
LOOKAHEAD_S = 0.1
GAIN = 300.0
# The short stream: the other end of the documented range (faster, less damped).
FAST_LOOKAHEAD_S = 0.03
FAST_GAIN = 1200.0
# Largest time a target may take from the client's read of a package to the controller's
# use of it, on top of the servo's lookahead (a few 8 ms cycles).
MAX_TRANSPORT_S = 0.05
TOLERANCE_RAD = 1e-3


def check(name, ok, detail=""):
    (PASSED if ok else FAILED).append(name)
    print(f"{'ok  ' if ok else 'FAIL'} {name} {detail}", flush=True)


def finite6(v):
    return len(v) == 6 and all(math.isfinite(x) for x in v)


def sample(recv):
    """(controller time, actual_q) of one data package: re-read when a package arrived
    between the two getters, so that the joints and the time belong together."""
    for _ in range(20):
        t1 = recv.getTimestamp()
        q = recv.getActualQ()
        if recv.getTimestamp() == t1:
            return t1, q
    return None


def next_package(recv, after, wall_limit_s=2.0):
    """The first package newer than controller time `after`: the stream is paced by the
    controller's own cycle, one target per package (a free-running loop beside it would
    beat against the cycle and deliver targets one cycle early or late in turn)."""
    w0 = time.monotonic()
    while time.monotonic() - w0 < wall_limit_s:
        s = sample(recv)
        if s is not None and s[0] > after:
            return s
        time.sleep(0.0003)
    return None


def wait_controller(recv, seconds, wall_limit_s):
    """Sleeps until the controller's clock advanced `seconds` (or the wall limit passed)."""
    t0 = recv.getTimestamp()
    w0 = time.monotonic()
    while recv.getTimestamp() - t0 < seconds and time.monotonic() - w0 < wall_limit_s:
        time.sleep(0.002)
    return recv.getTimestamp() - t0


def smoothstep(x):
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def trajectory(q0, s):
    """Every joint 0.1 rad at 0.2 Hz around its start, entered smoothly over 1 s (peak
    speed 0.126 rad/s, far inside the UR5's limits); at rest at q0 for s <= 0."""
    env = smoothstep(s)
    return [q0[i] + 0.1 * env * (math.sin(2 * math.pi * 0.2 * s + i) - math.sin(i)) for i in range(6)]


def tracking_error(samples, q0, t_start, lag):
    return max(max(abs(a - b) for a, b in zip(q, trajectory(q0, t - t_start - lag))) for t, q in samples)


def servo_stream(ctrl, recv, seconds, dt, lookahead, gain):
    """Streams the trajectory for `seconds` of controller time, holds its last point for 1 s;
    returns the tracking figures."""
    first = sample(recv)
    t_start, q0 = first if first else (recv.getTimestamp(), recv.getActualQ())
    samples = []
    sent = 0
    wall0 = time.monotonic()
    last_t = t_start
    while time.monotonic() - wall0 < 8.0 * seconds:
        s = next_package(recv, last_t)
        if s is None:
            continue
        t, q = s
        last_t = t
        if t - t_start >= seconds:
            break
        samples.append((t, q))
        ctrl.servoJ(trajectory(q0, t - t_start), 0.5, 0.5, dt, lookahead, gain)
        sent += 1
    wall = time.monotonic() - wall0
    covered = samples[-1][0] - t_start if samples else 0.0
    # Hold the last target: the servo settles on it.
    last = trajectory(q0, covered)
    t_hold = recv.getTimestamp()
    w_hold = time.monotonic()
    last_t = t_hold
    while last_t - t_hold < 1.0 and time.monotonic() - w_hold < 10.0:
        s = next_package(recv, last_t)
        if s is not None:
            last_t = s[0]
            ctrl.servoJ(last, 0.5, 0.5, dt, lookahead, gain)
    final = recv.getActualQ()
    ctrl.servoStop()

    # The lag that fits best, in 0.5 ms steps from 0 to a little past the bound (so that a
    # lag outside the bounds shows as such rather than as a large error).
    measured = [(t, q) for t, q in samples if t - t_start > 0.5]
    bound = lookahead + MAX_TRANSPORT_S
    lags = [k * 0.0005 for k in range(int((bound + 0.1) / 0.0005) + 1)]
    best_lag, worst = (math.nan, math.inf)
    if measured:
        best_lag, worst = min(((lag, tracking_error(measured, q0, t_start, lag)) for lag in lags), key=lambda x: x[1])
    same_time = tracking_error(measured, q0, t_start, 0.0) if measured else math.inf
    print(
        f"     servoJ (lookahead {lookahead * 1e3:.0f} ms, gain {gain:.0f}): {sent} targets, {len(measured)} "
        f"samples over {covered:.2f} s of controller time in {wall:.2f} s wall (twin real-time factor "
        f"{covered / wall if wall > 0 else 0:.2f}); error against the target of the same instant {same_time:.2e} rad",
        flush=True,
    )
    settle = max(abs(a - b) for a, b in zip(final, last))
    return {
        "measured": len(measured),
        "covered": covered,
        "worst": worst,
        "lag": best_lag,
        "bound": bound,
        "settle": settle,
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--seconds", type=float, default=5.0, help="servoJ stream length on the controller's clock")
    ap.add_argument("--frequency", type=float, default=125.0, help="controller rate (CB3 125 Hz)")
    args = ap.parse_args()

    recv = rtde_receive.RTDEReceiveInterface(args.host)
    q0 = recv.getActualQ()
    pose = recv.getActualTCPPose()
    check("receive actual_q", finite6(q0), str([round(x, 4) for x in q0]))
    check("receive actual_TCP_pose", finite6(pose) and 0.1 < math.dist(pose[:3], [0, 0, 0]) < 1.2, str([round(x, 4) for x in pose]))

    ctrl = rtde_control.RTDEControlInterface(args.host)
    check("control script running", ctrl.isProgramRunning())
    dt = 1.0 / args.frequency

    # servoJ at ur_rtde's defaults, then at the short lookahead.
    r = servo_stream(ctrl, recv, args.seconds, dt, LOOKAHEAD_S, GAIN)
    check(
        "servoJ 5 s: joints follow within 1e-3 rad",
        r["measured"] > 100 and r["covered"] > 0.9 * args.seconds and r["worst"] < TOLERANCE_RAD,
        f"worst {r['worst']:.2e} rad over {r['measured']} samples, against the trajectory {r['lag'] * 1e3:.1f} ms earlier",
    )
    check(
        "servoJ: the lag is the servo's lookahead plus the way in, bounded",
        LOOKAHEAD_S <= r["lag"] <= r["bound"],
        f"lag {r['lag'] * 1e3:.1f} ms (lookahead {LOOKAHEAD_S * 1e3:.0f} ms; bound {r['bound'] * 1e3:.0f} ms)",
    )
    check("servoJ: at rest on the held last target within 1e-3 rad", r["settle"] < TOLERANCE_RAD, f"{r['settle']:.2e} rad")
    fast = servo_stream(ctrl, recv, 3.0, dt, FAST_LOOKAHEAD_S, FAST_GAIN)
    check(
        "servoJ at lookahead 30 ms / gain 1200: within 1e-3 rad, its own shorter lag",
        fast["worst"] < TOLERANCE_RAD and FAST_LOOKAHEAD_S <= fast["lag"] <= fast["bound"],
        f"worst {fast['worst']:.2e} rad, lag {fast['lag'] * 1e3:.1f} ms "
        f"(lookahead {FAST_LOOKAHEAD_S * 1e3:.0f} ms; bound {fast['bound'] * 1e3:.0f} ms)",
    )

    # speedJ: joint 0 at 0.2 rad/s (1 rad/s²) for 1 s of controller time.
    t_before, q_before = sample(recv) or (recv.getTimestamp(), recv.getActualQ())
    w0 = time.monotonic()
    while recv.getTimestamp() - t_before < 1.0 and time.monotonic() - w0 < 10.0:
        t_start_period = ctrl.initPeriod()
        ctrl.speedJ([0.2, 0, 0, 0, 0, 0], 1.0, dt)
        ctrl.waitPeriod(t_start_period)
    qd = recv.getActualQd()[0]
    t_after, q_after = sample(recv) or (recv.getTimestamp(), recv.getActualQ())
    moved = q_after[0] - q_before[0]
    # 0.2 s ramp to 0.2 rad/s, then at speed; a few cycles of slack for where in the ramp
    # the first package fell.
    span = t_after - t_before
    expected = 0.2 * span - 0.02
    check("speedJ reaches the commanded speed", abs(qd - 0.2) < 0.02, f"qd {qd:.3f} rad/s")
    check(
        "speedJ moves the joint",
        span > 0.9 and abs(moved - expected) < 0.01,
        f"moved {moved:.3f} rad in {span:.2f} s (expected {expected:.3f})",
    )

    # stopJ: decelerate to rest (0.1 s at 2 rad/s²), then 0.4 s to spare.
    ctrl.stopJ(2.0)
    wait_controller(recv, 0.5, 10.0)
    qd = recv.getActualQd()
    check("stopJ brings the arm to rest", max(abs(v) for v in qd) < 1e-3, f"max |qd| {max(abs(v) for v in qd):.2e}")
    held = recv.getActualQ()
    wait_controller(recv, 0.3, 10.0)
    drift = max(abs(a - b) for a, b in zip(held, recv.getActualQ()))
    check("arm stays at rest after stopJ", drift < 1e-4, f"drift {drift:.2e} rad")

    ctrl.stopScript()
    ctrl.disconnect()
    recv.disconnect()
    print(f"{len(PASSED)} passed, {len(FAILED)} failed")
    return 0 if not FAILED else 1


if __name__ == "__main__":
    sys.exit(main())
