"""The study on 1 and 2 local workers and on a Dask LocalCluster: wall time, rollout bound, same records.

Runs the reduced reproduction study (the one of ``reproduce --quick``; ``--conditions`` makes it
smaller) three times into fresh folders, side by side in one run, on a warm engine cache (a
first run compiles the study's libraries and is reported apart):

1. one local worker (in-process);
2. two local worker processes;
3. a ``distributed.LocalCluster`` of two worker processes (one thread each), through the same
   ``scheduler`` address a remote cluster would have.

For each it prints the wall time of the runs (the stages), the rollout bound (the time inside the
batched compiled rollouts divided by the workers: what the runs would take if nothing but the
rollouts ran), their ratio, the speed-up over one worker, and Dask's wall time against two local
workers (target: within 10 %). It checks that the three give the same records bit for bit (every
field but the wall time) and draws the scaling figure (``--out``, default
``bench-study-scaling.png``).

    python benchmarks/bench_study_scaling.py [--conditions 24] [--out bench-study-scaling.png]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

from sensorless_ctrl.study import StudyConfig, run_study


def records(folder: Path) -> dict[str, dict]:
    """The study's records by key, without the wall time (the one field a worker's speed changes)."""
    out = {}
    for f in sorted((folder / "records").glob("*.json")):
        record = json.loads(f.read_text())
        record.pop("wall_s", None)
        out[record["key"]] = record
    return out


def one(config: StudyConfig, folder: Path, workers: int | None, scheduler: str | None) -> dict:
    start = time.perf_counter()
    result = run_study(folder, config, workers=workers, scheduler=scheduler)
    total = time.perf_counter() - start
    runs = [s for s in result.stages if s["runs"] or s["reused"]]
    wall = sum(s["wall_s"] for s in runs)
    bound = sum(s["rollout_bound_s"] for s in runs)
    return {"total_s": total, "runs_wall_s": wall, "bound_s": bound, "records": records(folder)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--conditions", type=int, default=None, help="Monte Carlo conditions per path (default 24)")
    parser.add_argument("--out", default="bench-study-scaling.png", help="the scaling figure (PNG)")
    args = parser.parse_args()
    import distributed

    config = StudyConfig.reduced()
    if args.conditions is not None:
        config = config.with_conditions(args.conditions)
    with tempfile.TemporaryDirectory(prefix="bench-study-scaling-") as tmp:
        root = Path(tmp)
        start = time.perf_counter()
        run_study(root / "warm", config, workers=2)
        print(f"first study (compiles its libraries into the cache, not counted): {time.perf_counter() - start:.1f} s")
        rows = {}
        rows["1 local worker"] = one(config, root / "w1", 1, None)
        rows["2 local workers"] = one(config, root / "w2", 2, None)
        with distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
        ) as cluster:
            rows["LocalCluster, 2 workers"] = one(config, root / "dask", None, cluster.scheduler_address)
    n_runs = len(rows["1 local worker"]["records"])
    print(f"\nthe reduced study ({n_runs} runs), wall time of its runs against their rollout bound")
    print(f"{'executor':>24} {'runs [s]':>9} {'bound [s]':>9} {'ratio':>6} {'speed-up':>8} {'study [s]':>9}")
    base = rows["1 local worker"]["runs_wall_s"]
    for name, r in rows.items():
        ratio = r["runs_wall_s"] / r["bound_s"]
        print(
            f"{name:>24} {r['runs_wall_s']:9.1f} {r['bound_s']:9.1f} {ratio:6.2f} "
            f"{base / r['runs_wall_s']:7.2f}x {r['total_s']:9.1f}"
        )
    dask, local = rows["LocalCluster, 2 workers"], rows["2 local workers"]
    print(
        f"\nDask against 2 local workers: {dask['total_s'] / local['total_s']:.2f}x the study's wall time "
        f"(target <= 1.10), {dask['runs_wall_s'] / local['runs_wall_s']:.2f}x its runs'"
    )
    same = all(r["records"] == rows["1 local worker"]["records"] for r in rows.values())
    print(f"the same records on all three (every field but the wall time, bit for bit): {'yes' if same else 'NO'}")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    names = list(rows)
    x = range(len(names))
    ax.bar([i - 0.2 for i in x], [rows[n]["runs_wall_s"] for n in names], 0.4, label="runs' wall time")
    ax.bar([i + 0.2 for i in x], [rows[n]["bound_s"] for n in names], 0.4, label="rollout bound")
    ax.set_xticks(list(x), names)
    ax.set_ylabel("s")
    ax.set_title(f"the reduced study, {n_runs} runs")
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print(f"figure: {args.out}")
    if not same:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
