#!/usr/bin/env python3
"""The PyPI `ur-rtde` package, as an independent RTDE client, against the digital twin.

Checks: RTDEReceiveInterface reads actual_q and actual_TCP_pose; RTDEControlInterface
streams servoJ for 5 s and the twin's joints follow the commanded trajectory within
1e-3 rad; speedJ moves the joint at the commanded speed; stopJ brings it to rest.
Prints "N passed, N failed".

How servoJ tracking is measured. The trajectory is a function of the controller's own
clock (the `timestamp` of its data packages): on each package the client commands the
trajectory at that package's controller time. Every sample of actual_q is then
compared with the trajectory at its own package's timestamp minus one constant lag, fitted
over the whole stream and reported. That lag is the device's: the servo's lookahead time
(servoj trails a moving target by it, on a real controller as on the twin) plus the
cycles a target takes to reach the controller. It is bounded by the check (lookahead time
+ MAX_TRANSPORT_S), so a late or drifting arm cannot hide in it. On one clock, a twin
whose physics runs slower than real time (a loaded machine) stretches the motion in wall
time but cannot fake or spoil the tracking; its real-time factor is printed.
"""
import argparse
import math
import sys
import time

import rtde_control
import rtde_receive

FAILED = []
PASSED = []

# servoj's parameters for the stream (ur_rtde's defaults for lookahead and gain).
LOOKAHEAD_S = 0.1
GAIN = 300.0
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
    controller's own cycle, one target per package, as a client synchronised to its robot
    is (a free-running loop beside it would beat against the cycle and deliver targets one
    cycle early or late in turn)."""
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
    speed 0.126 rad/s); at rest at q0 for s <= 0."""
    env = smoothstep(s)
    return [q0[i] + 0.1 * env * (math.sin(2 * math.pi * 0.2 * s + i) - math.sin(i)) for i in range(6)]


def tracking_error(samples, q0, t_start, lag):
    return max(max(abs(a - b) for a, b in zip(q, trajectory(q0, t - t_start - lag))) for t, q in samples)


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

    # servoJ: the trajectory on the controller's clock, streamed once per period.
    first = sample(recv)
    t_start, q0 = first if first else (recv.getTimestamp(), recv.getActualQ())
    samples = []
    sent = 0
    wall0 = time.monotonic()
    last_t = t_start
    while time.monotonic() - wall0 < 8.0 * args.seconds:
        s = next_package(recv, last_t)
        if s is None:
            continue
        t, q = s
        last_t = t
        if t - t_start >= args.seconds:
            break
        samples.append((t, q))
        ctrl.servoJ(trajectory(q0, t - t_start), 0.5, 0.5, dt, LOOKAHEAD_S, GAIN)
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
            ctrl.servoJ(last, 0.5, 0.5, dt, LOOKAHEAD_S, GAIN)
    final = recv.getActualQ()
    ctrl.servoStop()

    # The lag that fits best, in 0.5 ms steps up to the bound and a little past it (so that
    # a lag beyond the bound shows as such rather than as a large error).
    measured = [(t, q) for t, q in samples if t - t_start > 0.5]
    bound = LOOKAHEAD_S + MAX_TRANSPORT_S
    lags = [k * 0.0005 for k in range(int((bound + 0.1) / 0.0005) + 1)]
    best_lag, worst = (math.nan, math.inf)
    if measured:
        best_lag, worst = min(((lag, tracking_error(measured, q0, t_start, lag)) for lag in lags), key=lambda x: x[1])
    same_time = tracking_error(measured, q0, t_start, 0.0) if measured else math.inf
    print(
        f"     servoJ stream: {sent} targets, {len(measured)} samples over {covered:.2f} s of controller time "
        f"in {wall:.2f} s wall (twin real-time factor {covered / wall if wall > 0 else 0:.2f}); "
        f"error at the same time stamp {same_time:.2e} rad",
        flush=True,
    )
    check(
        "servoJ 5 s: joints follow within 1e-3 rad",
        len(measured) > 100 and covered > 0.9 * args.seconds and worst < TOLERANCE_RAD,
        f"worst {worst:.2e} rad over {len(measured)} samples, behind the trajectory by the fitted lag",
    )
    check(
        "servoJ: the lag is the servo's own, bounded",
        LOOKAHEAD_S - 0.005 <= best_lag <= bound,
        f"lag {best_lag * 1e3:.1f} ms (lookahead {LOOKAHEAD_S * 1e3:.0f} ms; bound {bound * 1e3:.0f} ms)",
    )
    settle = max(abs(a - b) for a, b in zip(final, last))
    check("servoJ: at rest on the held last target within 1e-3 rad", settle < TOLERANCE_RAD, f"{settle:.2e} rad")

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
