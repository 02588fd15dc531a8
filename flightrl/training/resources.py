"""What a run may allocate: the memory there is, and the replay buffer's share of it.

`available_memory()` is the least of what the machine has free (Linux MemAvailable, else
psutil, else the physical memory) and what this process's cgroup (a container's limit) still
allows. Sizes are checked against it before anything is allocated, so a too-big config is a
one-line error rather than an OOM kill halfway through start-up.
"""

from __future__ import annotations

import os
from pathlib import Path

from flightrl.agents import replay


def _cgroup_room() -> int | None:
    """Bytes this process's memory cgroup still allows (v2 memory.max, v1 limit_in_bytes)."""
    for limit, usage in (("memory.max", "memory.current"),
                         ("memory/memory.limit_in_bytes", "memory/memory.usage_in_bytes")):
        try:
            lim = Path("/sys/fs/cgroup", limit).read_text().strip()
            used = Path("/sys/fs/cgroup", usage).read_text().strip()
        except OSError:
            continue
        if not lim.isdigit() or not used.isdigit():
            continue  # "max": no limit
        if int(lim) >= 1 << 60:  # v1's "no limit" is a huge number
            continue
        return max(0, int(lim) - int(used))
    return None


def available_memory() -> int | None:
    """Bytes this process can allocate now, or None if nothing can tell."""
    have = replay.available_memory()
    if have is None:
        try:
            import psutil

            have = int(psutil.virtual_memory().available)
        except Exception:  # noqa: BLE001 - not installed, or no answer on this platform
            try:
                have = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
            except (ValueError, OSError, AttributeError):
                have = None
    room = _cgroup_room()
    if room is not None:
        have = room if have is None else min(have, room)
    return have


def replay_bytes(capacity: int, obs_dim: int, act_dim: int, prioritized: bool = False) -> tuple[int, int]:
    """(bytes of a `ReplayBuffer` of `capacity` transitions, bytes of its largest array):
    float32 obs, next obs, action, reward and terminated, two bool flags, and a sum tree when
    prioritised, as `flightrl.agents.replay.ReplayBuffer` lays them out."""
    per = 4 * (2 * obs_dim + act_dim + 2) + 2 + (64 if prioritized else 0)
    return capacity * per, capacity * 4 * obs_dim


def check_replay_memory(capacity: int, obs_dim: int, act_dim: int, prioritized: bool,
                        shared: bool, key: str = "train.buffer_size") -> None:
    """ValueError naming `key` if the replay buffer would not fit in the memory available.
    `shared`: it moves to shared memory for a collector process, holding its largest array
    twice for a moment."""
    need, largest = replay_bytes(capacity, obs_dim, act_dim, prioritized)
    peak = need + (largest if shared else 0)
    have = available_memory()
    if have is not None and peak > have:
        extra = (f" ({peak / 2**30:.1f} GiB while it moves to shared memory for the collector)"
                 if shared else "")
        raise ValueError(f"{key}: a replay buffer of {capacity:,} transitions (obs {obs_dim}, "
                         f"act {act_dim}) needs {need / 2**30:.1f} GiB{extra}, more than the "
                         f"{have / 2**30:.1f} GiB of memory available: lower {key}")
