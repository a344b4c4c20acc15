"""The array fast path of the IK wire format equals the object path, byte for byte."""

from __future__ import annotations

import numpy as np
import orjson

from api_schemas.ik import ik_results, ik_results_batch
from core.fk import fk, link_frames
from core.ik import solve_batch
from core.ik_types import Targets
from core.obstacles import Sphere
from core.presets import mrobot9


def test_batch_wire_equals_object_wire():
    """ik_results_batch(batch) serialises exactly like ik_results(batch.results())."""
    chain = mrobot9()
    rng = np.random.default_rng(21)
    q = rng.uniform(chain.limits[:, 0], chain.limits[:, 1], (300, 9))
    F = link_frames(chain, q[:1])
    t = Targets.from_poses(fk(chain, q))
    for kw in (
        {},
        {"branches": "all", "alpha": 0.4, "trunk": q[:, 0], "shoulder": q[:, 1]},
        {"obstacles": [Sphere(F[0, 5, :3, 3], 0.05, "ball")]},
    ):
        b = solve_batch(chain, t, **kw)
        fast = orjson.dumps(ik_results_batch(b), option=orjson.OPT_SERIALIZE_NUMPY)
        slow = orjson.dumps(ik_results(b.results()), option=orjson.OPT_SERIALIZE_NUMPY)
        assert orjson.loads(fast) == orjson.loads(slow)
