"""Fault injection between fakebot's robot and its transport: lines lost, bits flipped,
replies duplicated or held back, each with its probability, from one seeded generator."""

from __future__ import annotations

import random
import time
from dataclasses import dataclass


@dataclass
class Faults:
    """What to break, and how often (probabilities per line)."""

    drop_rx: float = 0.0  # lines from the host lost before the robot sees them
    drop_tx: float = 0.0  # lines from the robot lost on the way
    corrupt_rx: float = 0.0  # one bit flipped in a line from the host
    corrupt_tx: float = 0.0  # one bit flipped in a line from the robot
    duplicate_tx: float = 0.0  # a reply sent twice
    delay_tx_s: float = 0.0  # replies held back this long (they arrive late)
    seed: int = 0


def flip_bit(line: bytes, rand: random.Random) -> bytes:
    """One bit flipped somewhere before the newline (the damage stays in one line)."""
    b = bytearray(line)
    if len(b) > 1:
        i = rand.randrange(len(b) - 1)
        b[i] ^= 1 << rand.randrange(7)
        if b[i] == 0x0A:
            b[i] = 0x0B
    return bytes(b)


class FaultyLine:
    """Applies ``faults`` to what passes: ``incoming`` on the host's bytes, ``outgoing`` on
    the robot's lines (which returns what to write now; delayed lines come out of ``due``)."""

    def __init__(self, faults: Faults) -> None:
        self.faults = faults
        self.rand = random.Random(faults.seed)
        self._delayed: list[tuple[float, bytes]] = []

    def incoming(self, data: bytes) -> bytes:
        f = self.faults
        if not (f.drop_rx or f.corrupt_rx):
            return data
        out = bytearray()
        for line in data.splitlines(keepends=True):
            if f.drop_rx and self.rand.random() < f.drop_rx:
                continue
            if f.corrupt_rx and self.rand.random() < f.corrupt_rx:
                line = flip_bit(line, self.rand)
            out += line
        return bytes(out)

    def outgoing(self, lines: list[bytes], reply: bool) -> list[bytes]:
        f = self.faults
        now_out = []
        for line in lines:
            if f.drop_tx and self.rand.random() < f.drop_tx:
                continue
            if f.corrupt_tx and self.rand.random() < f.corrupt_tx:
                line = flip_bit(line, self.rand)
            copies = 2 if reply and f.duplicate_tx and self.rand.random() < f.duplicate_tx else 1
            for _ in range(copies):
                if reply and f.delay_tx_s > 0:
                    self._delayed.append((time.monotonic() + f.delay_tx_s, line))
                else:
                    now_out.append(line)
        return now_out

    def due(self) -> list[bytes]:
        if not self._delayed:
            return []
        now = time.monotonic()
        due = [line for t, line in self._delayed if t <= now]
        self._delayed = [x for x in self._delayed if x[0] > now]
        return due
