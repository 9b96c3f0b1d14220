"""A UDP proxy that injects faults between a drive bridge and a drive (for tests and the
fault benchmark; loopback only): drop, delay, duplicate or corrupt datagrams, per direction.

It forwards the handshake like any datagram. A corrupted packet fails its HMAC at the
receiver, a duplicated one its sequence check; both are dropped and counted there.
"""
from __future__ import annotations

import heapq
import random
import select
import socket
import threading
import time
from dataclasses import dataclass


def free_udp_port() -> int:
    """A UDP port on loopback that is free right now."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@dataclass
class Faults:
    drop: float = 0.0          # probability of dropping a datagram
    duplicate: float = 0.0     # probability of sending it twice
    corrupt: float = 0.0       # probability of flipping one byte
    delay: float = 0.0         # extra latency [s]


class UdpFaultProxy:
    """Listens on 127.0.0.1:<port> for the host, forwards to ``drive`` and back."""

    def __init__(self, drive: tuple[str, int], seed: int = 1):
        self.drive = drive
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        self.address = self.front.getsockname()
        self.to_drive = Faults()
        self.to_host = Faults()
        self.host = None
        self.rng = random.Random(seed)
        self.queue: list = []
        self.counts = {"to_drive": 0, "to_host": 0, "dropped": 0, "corrupted": 0, "duplicated": 0}
        self.running = True
        self.thread = threading.Thread(target=self.loop, daemon=True)
        self.thread.start()

    def _schedule(self, data: bytes, sock, target, faults: Faults) -> None:
        if self.rng.random() < faults.drop:
            self.counts["dropped"] += 1
            return
        if self.rng.random() < faults.corrupt:
            data = bytearray(data)
            data[self.rng.randrange(len(data))] ^= 0x5A
            data = bytes(data)
            self.counts["corrupted"] += 1
        copies = 2 if self.rng.random() < faults.duplicate else 1
        self.counts["duplicated"] += copies - 1
        due = time.monotonic() + faults.delay
        for _ in range(copies):
            heapq.heappush(self.queue, (due, id(data) + _, data, sock, target))

    def loop(self) -> None:
        while self.running:
            timeout = 0.005
            if self.queue:
                timeout = max(0.0, min(timeout, self.queue[0][0] - time.monotonic()))
            readable, _, _ = select.select([self.front, self.back], [], [], timeout)
            for sock in readable:
                data, sender = sock.recvfrom(4096)
                if sock is self.front:
                    self.host = sender
                    self.counts["to_drive"] += 1
                    self._schedule(data, self.back, self.drive, self.to_drive)
                elif self.host is not None:
                    self.counts["to_host"] += 1
                    self._schedule(data, self.front, self.host, self.to_host)
            now = time.monotonic()
            while self.queue and self.queue[0][0] <= now:
                _, _, data, sock, target = heapq.heappop(self.queue)
                try:
                    sock.sendto(data, target)
                except OSError:
                    pass

    def close(self) -> None:
        self.running = False
        self.thread.join(timeout=1.0)
        self.front.close()
        self.back.close()
