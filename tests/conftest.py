import math
from pathlib import Path

import numpy as np
import pytest

from sim_plant.dynamics import Link, OneLink, TwoLink

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


@pytest.fixture
def links():
    """Two links with off-axis centres of mass, as in configs/two_link_sim.toml (first link tilted)."""
    return [Link(1.0, 0.30, 0.15, math.radians(-4.0), 0.0075, 0.0, 0.0),
            Link(0.8, 0.25, 0.12, math.radians(5.0), 0.0042, 0.0, 0.0)]


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def tick_bytes(path) -> list[bytes]:
    """Each /tick message of a log, byte for byte up to its ``timing`` part (last in the
    message): the wall-clock stage times are the one thing two lockstep runs may differ in."""
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        return [m.data.split(b',"timing":')[0] for _, _, m in make_reader(f).iter_messages(topics=["/tick"])]
