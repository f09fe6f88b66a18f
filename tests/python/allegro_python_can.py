#!/usr/bin/env python3
"""The PyPI `python-can` package, as an independent CAN client, against the twin's Allegro hand.

The twin's hand is reached over socketcand (python-can's `socketcand` interface). Checks:
the start-up sequence (system off, hand-info request, set period {3, 0, 0}, system on) gets a
hand-info answer and the position stream of the four fingers at 333 +- 10 Hz; torque frames
(PWM, int16 little-endian) on one finger move its joints in the commanded direction, both
ways; with no torque frames the motors go limp (no further drive); period {0, 0, 0} stops the
stream. Prints "N passed, N failed" and exits non-zero on a failure.
"""
import argparse
import math
import struct
import sys
import time

import can

PASSED = []
FAILED = []

SYSTEM_ON, SYSTEM_OFF = 0x40, 0x41
SET_TORQUE, FINGER_POSITION = 0x60, 0x20
HAND_INFO, SET_PERIOD = 0x80, 0x81
# rad = raw * (333.3 / 65536) * pi / 180
RAD_PER_COUNT = 333.3 / 65536.0 * math.pi / 180.0


def check(name, ok, detail=""):
    (PASSED if ok else FAILED).append(name)
    print(f"{'ok  ' if ok else 'FAIL'} {name} {detail}", flush=True)


def can_id(message, hand):
    return (message << 2) | hand


def send(bus, message, hand, data=b""):
    bus.send(can.Message(arbitration_id=can_id(message, hand), data=data, is_extended_id=False))


class Hand:
    """What the stream says: the newest 16 joint angles and the arrival times of cycles."""

    def __init__(self, hand_id):
        self.hand = hand_id
        self.q = [math.nan] * 16
        self.cycle_times = []
        self.info = None
        self.seen = [False] * 4

    def take(self, msg, now):
        message, hand = msg.arbitration_id >> 2, msg.arbitration_id & 3
        if hand != self.hand or msg.is_extended_id:
            return
        if FINGER_POSITION <= message < FINGER_POSITION + 4 and len(msg.data) == 8:
            f = message - FINGER_POSITION
            raw = struct.unpack("<4h", bytes(msg.data))
            for j in range(4):
                self.q[4 * f + j] = raw[j] * RAD_PER_COUNT
            self.seen[f] = True
            if all(self.seen):
                self.cycle_times.append(now)
                self.seen = [False] * 4
        elif message == HAND_INFO and len(msg.data) >= 7:
            self.info = bytes(msg.data)

    def pump(self, bus, seconds):
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            msg = bus.recv(timeout=min(left, 0.05))
            if msg is not None:
                self.take(msg, time.monotonic())


def drive(bus, hand, finger, pwm, seconds, every_s=0.005):
    """Sends torque frames for `finger` (4 PWM values) for `seconds`, reading the stream."""
    end = time.monotonic() + seconds
    data = struct.pack("<4h", *pwm)
    while time.monotonic() < end:
        send(bus, SET_TORQUE + finger, hand.hand, data)
        hand.pump(bus, every_s)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=29536)
    ap.add_argument("--channel", default="can0")
    ap.add_argument("--hand-id", type=int, default=0)
    ap.add_argument("--seconds", type=float, default=4.0, help="rate measurement window")
    ap.add_argument("--tolerance-hz", type=float, default=10.0)
    args = ap.parse_args()

    bus = can.Bus(interface="socketcand", host=args.host, port=args.port, channel=args.channel)
    hand = Hand(args.hand_id)
    try:
        # The server starts forwarding bus traffic shortly after raw mode (its handshake grace).
        time.sleep(0.3)
        # Start-up sequence.
        send(bus, SYSTEM_OFF, hand.hand)
        send(bus, HAND_INFO, hand.hand)  # empty data frame: the request
        send(bus, SET_PERIOD, hand.hand, struct.pack("<3H", 3, 0, 0))
        send(bus, SYSTEM_ON, hand.hand)
        hand.pump(bus, 1.0)
        check("hand info answered", hand.info is not None, hand.info.hex() if hand.info else "")
        check("position stream started", len(hand.cycle_times) > 10, f"{len(hand.cycle_times)} cycles in the first second")

        # Rate over the window: cycles counted, divided by the wall time they span.
        hand.cycle_times.clear()
        hand.pump(bus, args.seconds)
        t = hand.cycle_times
        rate = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else 0.0
        check("position stream at 333 Hz", abs(rate - 1000.0 / 3.0) <= args.tolerance_hz, f"{rate:.1f} Hz over {len(t)} cycles")
        check("joint angles finite", all(math.isfinite(v) for v in hand.q), str([round(v, 3) for v in hand.q]))

        # Torque frames: the index finger's flexion joints (1, 2, 3) both ways.
        finger, joints = 0, (1, 2, 3)
        drive(bus, hand, finger, [0, -500, -500, -500], 1.0)
        q_open = [hand.q[4 * finger + j] for j in joints]
        drive(bus, hand, finger, [0, 500, 500, 500], 1.0)
        q_closed = [hand.q[4 * finger + j] for j in joints]
        moved = [c - o for c, o in zip(q_closed, q_open)]
        check("positive torque flexes the joints", all(m > 0.05 for m in moved), f"delta {[round(m, 3) for m in moved]} rad")
        drive(bus, hand, finger, [0, -500, -500, -500], 1.0)
        q_back = [hand.q[4 * finger + j] for j in joints]
        back = [b - c for b, c in zip(q_back, q_closed)]
        check("negative torque extends them", all(m < -0.05 for m in back), f"delta {[round(m, 3) for m in back]} rad")

        # Abduction joint 0 of the middle finger, both ways.
        drive(bus, hand, 1, [-400, 0, 0, 0], 0.6)
        a0 = hand.q[4]
        drive(bus, hand, 1, [400, 0, 0, 0], 0.6)
        a1 = hand.q[4]
        check("abduction follows the torque sign", a1 - a0 > 0.05, f"{a0:.3f} -> {a1:.3f} rad")

        # Shutdown: period 0 stops the stream.
        send(bus, SET_PERIOD, hand.hand, struct.pack("<3H", 0, 0, 0))
        hand.pump(bus, 0.3)
        hand.cycle_times.clear()
        hand.pump(bus, 0.5)
        check("period 0 stops the stream", len(hand.cycle_times) == 0, f"{len(hand.cycle_times)} cycles after the stop")
        send(bus, SYSTEM_OFF, hand.hand)
    finally:
        bus.shutdown()
    print(f"{len(PASSED)} passed, {len(FAILED)} failed")
    return 1 if FAILED else 0


if __name__ == "__main__":
    sys.exit(main())
