"""IK among many obstacles: time and peak memory of one request body, each case in a fresh process.

Targets are those of `bench/http.py` (the FK of random joint vectors of mrobot9, body angles
left to the service); obstacles are random spheres, boxes and capsules within 0.6 m of the
base, so that many targets are blocked and retried at other body angles. Prints a markdown
table; the first request of each process (a few targets) compiles or loads the kernels and
is not timed.

    .venv/bin/python bench/obstacles.py [--cases 2000x64 5000x64 7812x64 20000x8]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def obstacles(n: int, seed: int = 0) -> list[dict[str, object]]:
    """n obstacles as request JSON: spheres, boxes and capsules in turn."""
    import numpy as np

    rng = np.random.default_rng(seed)
    out: list[dict[str, object]] = []
    for k in range(n):
        c = rng.uniform(-0.6, 0.6, 3).tolist()
        if k % 3 == 0:
            out.append({"id": f"o{k}", "type": "sphere", "center": c, "radius": 0.05})
        elif k % 3 == 1:
            out.append({"id": f"o{k}", "type": "box", "center": c, "size": [0.05] * 3})
        else:
            b = rng.uniform(-0.6, 0.6, 3).tolist()
            out.append({"id": f"o{k}", "type": "capsule", "a": c, "b": b, "radius": 0.03})
    return out


def one_case(targets: int, n_obs: int) -> dict[str, float]:
    """Run in the child: solve one body, return seconds, peak RSS and statuses."""
    import importlib.util

    import orjson

    # bench/http.py under another name (as "http" it would shadow the standard library's)
    spec = importlib.util.spec_from_file_location("bench_http", ROOT / "bench" / "http.py")
    assert spec is not None and spec.loader is not None
    bench_http = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench_http)
    batch_body = bench_http.batch_body

    from service.catalog import RobotCatalog
    from service.kinematics import inverse_kinematics
    from service.responses import dump_json

    catalog = RobotCatalog()
    body = orjson.loads(batch_body(targets, seed=0))
    body["obstacles"] = obstacles(n_obs)
    warm = orjson.dumps({**body, "targets": body["targets"][:20]})
    inverse_kinematics(warm, catalog=catalog, max_targets=10**6, max_obstacle_pairs=10**9)
    raw = orjson.dumps(body)
    t = time.perf_counter()
    out = dump_json(
        inverse_kinematics(raw, catalog=catalog, max_targets=10**6, max_obstacle_pairs=10**9)
    )
    seconds = time.perf_counter() - t
    results = orjson.loads(out)["results"]
    ok = sum(r["status"] == "ok" for r in results)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6  # kB -> GB
    return {"seconds": seconds, "peak_gb": peak, "ok": ok, "mb_out": len(out) / 1e6}


def main() -> None:
    """Run every case in its own process and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=["2000x64", "5000x64", "7812x64", "20000x8"])
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        n, m = (int(x) for x in args.child.split("x"))
        print(json.dumps(one_case(n, m)))
        return
    print("| targets | obstacles | pairs | time [s] | peak RSS [GB] | ok | JSON [MB] |")
    print("|---|---|---|---|---|---|---|")
    for case in args.cases:
        n, m = (int(x) for x in case.split("x"))
        run = subprocess.run(
            [sys.executable, __file__, "--child", case],
            capture_output=True,
            text=True,
            check=True,
            cwd=ROOT,
        )
        r = json.loads(run.stdout.strip().splitlines()[-1])
        print(
            f"| {n} | {m} | {n * m} | {r['seconds']:.1f} | {r['peak_gb']:.2f} "
            f"| {r['ok']} | {r['mb_out']:.0f} |"
        )


if __name__ == "__main__":
    main()
