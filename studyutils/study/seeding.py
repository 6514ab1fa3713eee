"""Named, independent random streams from one seed.

A notebook has one ``SEED``; each consumer asks for its own stream by name, so adding a new
consumer never shifts the numbers another one draws::

    rng = stream(seed, "terrain/boulders")      # numpy Generator
    g = torch_generator(seed, "train/noise")    # torch Generator

The name is hashed (sha256, stable across runs and machines) into the ``spawn_key`` of a
``numpy.random.SeedSequence``.
"""

from __future__ import annotations

import hashlib

import numpy as np


def _name_key(name: str) -> tuple[int, ...]:
    if not isinstance(name, str) or not name:
        raise ValueError(f"a stream needs a non-empty name, got {name!r}")
    digest = hashlib.sha256(name.encode("utf-8")).digest()
    return tuple(int.from_bytes(digest[i : i + 4], "little") for i in range(0, 16, 4))


def seed_sequence(seed: int, name: str) -> np.random.SeedSequence:
    """The ``SeedSequence`` of stream ``name`` under ``seed``."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return np.random.SeedSequence(entropy=int(seed), spawn_key=_name_key(name))


def stream(seed: int, name: str) -> np.random.Generator:
    """A numpy ``Generator`` for stream ``name``; the same (seed, name) gives the same numbers."""
    return np.random.default_rng(seed_sequence(seed, name))


def streams(seed: int, *names: str) -> dict[str, np.random.Generator]:
    """Several named streams at once: ``{name: Generator}``."""
    return {name: stream(seed, name) for name in names}


def int_seed(seed: int, name: str) -> int:
    """A 63-bit integer seed for libraries that want an int (torch, open3d)."""
    return int(seed_sequence(seed, name).generate_state(1, np.uint64)[0] >> np.uint64(1))


def torch_generator(seed: int, name: str, device: str = "cpu"):
    """A ``torch.Generator`` for stream ``name`` (imports torch lazily)."""
    import torch

    g = torch.Generator(device=device)
    g.manual_seed(int_seed(seed, name))
    return g
