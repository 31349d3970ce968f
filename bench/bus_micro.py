"""Micro-benchmark of the two CAN paths a tick uses (issue 12): µs per send+recv pair on
python-can's ``virtual`` vs ``inproc``, and µs per frame read by python-can's ``slcan`` vs
``slcan_buffered`` over a pty carrying the plant's answers (two replies per tick).

    python bench/bus_micro.py
"""
from __future__ import annotations

import os
import time

import can

from firmware_bridge.slcan_bus import SlcanBufferedBus


def pair_us(interface: str, n: int = 50_000) -> float:
    a = can.Bus(interface=interface, channel=f"bench-{interface}")
    b = can.Bus(interface=interface, channel=f"bench-{interface}")
    try:
        best = float("inf")
        for _ in range(5):
            t0 = time.perf_counter()
            for k in range(n):
                a.send(can.Message(arbitration_id=1, data=b"\x01\x02\x03\x04\x05\x06\x07\x08", is_extended_id=False))
                b.recv(0.0)
            best = min(best, (time.perf_counter() - t0) / n * 1e6)
        return best
    finally:
        a.shutdown()
        b.shutdown()


def recv_empty_us(interface: str, n: int = 100_000) -> float:
    b = can.Bus(interface=interface, channel=f"bench-empty-{interface}")
    try:
        t0 = time.perf_counter()
        for _ in range(n):
            b.recv(0.0)
        return (time.perf_counter() - t0) / n * 1e6
    finally:
        b.shutdown()


REPLIES = b"t0118011A2B3C4D5E6F70\rt0128012A2B3C4D5E6F70\r"  # two 8-byte replies, as a tick's answers


def slcan_us(cls, ticks: int = 5_000) -> float:
    master, slave = os.openpty()
    bus = cls(os.ttyname(slave), bitrate=1_000_000, timeout=0, sleep_after_open=0)
    try:
        os.read(master, 4096)  # the host's S8 / O
        best = float("inf")
        for _ in range(3):
            spent = 0.0
            for _ in range(ticks):
                os.write(master, REPLIES)
                while bus.serialPortOrig.in_waiting < len(REPLIES):  # the pty delivers asynchronously
                    pass
                t0 = time.perf_counter()
                got = 0
                while bus.recv(0.0) is not None:
                    got += 1
                spent += time.perf_counter() - t0
                assert got == 2, got
            best = min(best, spent / (2 * ticks) * 1e6)
        return best
    finally:
        bus.shutdown()
        os.close(master)
        os.close(slave)


if __name__ == "__main__":
    for interface in ("virtual", "inproc"):
        print(f"{interface:16s} send+recv pair {pair_us(interface):6.2f} µs   recv(0) on empty {recv_empty_us(interface):5.2f} µs")
    from can.interfaces.slcan import slcanBus
    for cls in (slcanBus, SlcanBufferedBus):
        print(f"{cls.__name__:16s} per frame read over a pty {slcan_us(cls):6.1f} µs (poll until empty, 2 frames a tick)")
