#!/usr/bin/env python3
"""The PyPI `ur-rtde` package, as an independent RTDE client, against the digital twin.

Checks: RTDEReceiveInterface reads actual_q and actual_TCP_pose; RTDEControlInterface
streams servoJ for 5 s and the twin's joints follow within 1e-3 rad (compared with the
targets of the last few controller cycles, the servo loop's own delay); speedJ moves the
joint at the commanded speed; stopJ brings it to rest. Prints "N passed, N failed".
"""
import argparse
import math
import sys
import time

import rtde_control
import rtde_receive

FAILED = []
PASSED = []


def check(name, ok, detail=""):
    (PASSED if ok else FAILED).append(name)
    print(f"{'ok  ' if ok else 'FAIL'} {name} {detail}", flush=True)


def finite6(v):
    return len(v) == 6 and all(math.isfinite(x) for x in v)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--frequency", type=float, default=125.0, help="controller rate (CB3 125 Hz)")
    args = ap.parse_args()

    recv = rtde_receive.RTDEReceiveInterface(args.host)
    q0 = recv.getActualQ()
    pose = recv.getActualTCPPose()
    check("receive actual_q", finite6(q0), str([round(x, 4) for x in q0]))
    check("receive actual_TCP_pose", finite6(pose) and 0.1 < math.dist(pose[:3], [0, 0, 0]) < 1.2, str([round(x, 4) for x in pose]))

    ctrl = rtde_control.RTDEControlInterface(args.host)
    check("control script running", ctrl.isProgramRunning())
    freq = args.frequency
    dt = 1.0 / freq

    # servoJ: a smooth excursion of every joint, 0.1 rad at 0.2 Hz.
    sent = []
    worst = 0.0
    samples = 0
    start = time.monotonic()
    n = int(args.seconds * freq)
    for k in range(n):
        t_start = ctrl.initPeriod()
        t = time.monotonic() - start
        ramp = 1.0 - math.exp(-2.0 * t)
        q = [q0[i] + 0.1 * ramp * math.sin(2 * math.pi * 0.2 * t + i) - 0.1 * math.sin(i) for i in range(6)]
        ctrl.servoJ(q, 0.5, 0.5, dt, 0.1, 300)
        sent.append(q)
        actual = recv.getActualQ()
        if k > freq * 0.5:
            err = min(max(abs(a - b) for a, b in zip(actual, s)) for s in sent[-8:])
            worst = max(worst, err)
            samples += 1
        ctrl.waitPeriod(t_start)
    ctrl.servoStop()
    time.sleep(0.5)
    final = recv.getActualQ()
    settle = max(abs(a - b) for a, b in zip(final, sent[-1]))
    check("servoJ 5 s: joints follow within 1e-3 rad", samples > 0 and worst < 1e-3, f"worst {worst:.2e} rad over {samples} samples")
    check("servoJ: at rest on the last target within 1e-3 rad", settle < 1e-3, f"{settle:.2e} rad")

    # speedJ: joint 0 at 0.2 rad/s for 1 s.
    before = recv.getActualQ()[0]
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.0:
        t_start = ctrl.initPeriod()
        ctrl.speedJ([0.2, 0, 0, 0, 0, 0], 1.0, dt)
        ctrl.waitPeriod(t_start)
    qd = recv.getActualQd()[0]
    moved = recv.getActualQ()[0] - before
    check("speedJ reaches the commanded speed", abs(qd - 0.2) < 0.02, f"qd {qd:.3f} rad/s")
    check("speedJ moves the joint", 0.1 < moved < 0.25, f"moved {moved:.3f} rad")

    # stopJ: decelerate to rest.
    ctrl.stopJ(2.0)
    time.sleep(0.5)
    qd = recv.getActualQd()
    check("stopJ brings the arm to rest", max(abs(v) for v in qd) < 1e-3, f"max |qd| {max(abs(v) for v in qd):.2e}")
    held = recv.getActualQ()
    time.sleep(0.3)
    drift = max(abs(a - b) for a, b in zip(held, recv.getActualQ()))
    check("arm stays at rest after stopJ", drift < 1e-4, f"drift {drift:.2e} rad")

    ctrl.stopScript()
    ctrl.disconnect()
    recv.disconnect()
    print(f"{len(PASSED)} passed, {len(FAILED)} failed")
    return 0 if not FAILED else 1


if __name__ == "__main__":
    sys.exit(main())
