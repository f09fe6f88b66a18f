#!/usr/bin/env python3
"""The PyPI `websockets` package, as an independent client, against the twin's XELA server.

Decodes the stream per the XELA format: a welcome message (`"message": "Welcome"`, one member
per sensor with its model and taxel count), then frames whose numeric keys "1", "2", ... are
the sensors, each with `time`, `model`, `taxels` and `data` (comma-separated hex X,Y,Z per
taxel, row by row). Checks the four fingertips are there, every frame decodes to 3 x taxels
16-bit values, the frame counter increases, the rate is near the configured one, readings at
rest are steady, and a client sending garbage does not stop the server. Prints
"N passed, N failed" and exits non-zero on a failure.
"""
import argparse
import asyncio
import json
import statistics
import sys
import time

import websockets

PASSED = []
FAILED = []


def check(name, ok, detail=""):
    (PASSED if ok else FAILED).append(name)
    print(f"{'ok  ' if ok else 'FAIL'} {name} {detail}", flush=True)


def sensor_keys(obj):
    return sorted((k for k in obj if k.isdigit()), key=int)


def decode_sensor(s):
    """(taxels, [(x, y, z), ...]) of one sensor member; raises ValueError when malformed."""
    taxels = int(s["taxels"])
    values = [int(v, 16) for v in s["data"].split(",")]
    if len(values) != 3 * taxels:
        raise ValueError(f"{len(values)} values for {taxels} taxels")
    if any(not 0 <= v <= 0xFFFF for v in values):
        raise ValueError("value outside 16 bits")
    return taxels, [tuple(values[3 * i : 3 * i + 3]) for i in range(taxels)]


async def run(url, seconds, rate_hz, fingertips):
    async with websockets.connect(url, max_size=1 << 20, open_timeout=20) as ws:
        welcome = json.loads(await asyncio.wait_for(ws.recv(), 20))
        check("welcome message", welcome.get("message") == "Welcome", str({k: welcome[k] for k in sensor_keys(welcome)}))
        keys = sensor_keys(welcome)
        check("four fingertips announced", len(keys) == fingertips, f"keys {keys}")
        announced = {k: (welcome[k].get("model"), int(welcome[k].get("taxels", 0))) for k in keys}

        frames, bad, last_number, increasing = 0, 0, None, True
        z_by_taxel = {}
        start = time.monotonic()
        first = last = None
        while time.monotonic() - start < seconds:
            msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
            now = time.monotonic()
            first = first if first is not None else now
            last = now
            number = msg.get("message")
            if not isinstance(number, int):
                bad += 1
                continue
            if last_number is not None and number <= last_number:
                increasing = False
            last_number = number
            try:
                for k in keys:
                    s = msg[k]
                    taxels, xyz = decode_sensor(s)
                    if (s.get("model"), taxels) != announced[k] or not isinstance(s.get("time"), (int, float)):
                        raise ValueError(f"sensor {k} does not match its announcement")
                    for i, (_, _, z) in enumerate(xyz):
                        z_by_taxel.setdefault((k, i), []).append(z)
                frames += 1
            except (KeyError, ValueError) as e:
                bad += 1
                print(f"     malformed frame: {e}")
        check("every frame decodes", frames > 0 and bad == 0, f"{frames} frames, {bad} malformed")
        check("frame counter increases", increasing)
        rate = (frames - 1) / (last - first) if frames > 1 and last > first else 0.0
        check("frame rate", abs(rate - rate_hz) <= 0.15 * rate_hz, f"{rate:.1f} Hz (configured {rate_hz} Hz)")
        spread = max(statistics.pstdev(v) for v in z_by_taxel.values()) if z_by_taxel else float("inf")
        example = next(iter(z_by_taxel.values()))[-1] if z_by_taxel else None
        check("rest readings steady", spread < 200, f"largest normal-axis std {spread:.1f} counts, e.g. {example}")

        # Garbage from a client is ignored, the stream goes on.
        await ws.send("{not json")
        await ws.send(b"\x00\xff\x13")
        msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
        check("server survives garbage", isinstance(msg.get("message"), int))

    # A second client gets its own welcome.
    async with websockets.connect(url, open_timeout=20) as ws2:
        again = json.loads(await asyncio.wait_for(ws2.recv(), 20))
        check("a new client is welcomed", again.get("message") == "Welcome")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", default="ws://127.0.0.1:5000")
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--rate-hz", type=float, default=100.0)
    ap.add_argument("--fingertips", type=int, default=4)
    args = ap.parse_args()
    asyncio.run(run(args.url, args.seconds, args.rate_hz, args.fingertips))
    print(f"{len(PASSED)} passed, {len(FAILED)} failed")
    return 1 if FAILED else 0


if __name__ == "__main__":
    sys.exit(main())
