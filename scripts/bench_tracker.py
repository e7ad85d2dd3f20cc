"""Milliseconds per call of the plan tracker's control law (``envs.tracking.PlanTracker.control``).

    python scripts/bench_tracker.py [--calls 2000] [--rounds 5]

The tracked goal mode calls the tracker once per simulation substep (twice per 0.1 s policy step at the
default 20 Hz simulation), so its cost adds directly to an env step's. The scene: a lane change of
3.5 m at 10 m/s over a 4 s plan, the tracker queried 0.3 s into it from a state slightly off the plan
(the call solves the tracker's linearised preview problem there). Prints the median over ``--rounds``
rounds of ``--calls`` calls; torch is not involved (numpy only).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from envs.tracking import PlanTracker
from sb3_irp.world import plan
from sb3_irp.world.layout import EGO_D, EGO_DIM, EGO_LENGTH, EGO_S_DOT, EGO_WIDTH

SIM_DT = 0.05  # s, the default 20 Hz simulation step


def ms_per_call(calls: int) -> float:
    """Mean ms of ``calls`` calls of :meth:`PlanTracker.control` (after one warm-up call)."""
    tracker = PlanTracker(SIM_DT)
    ego = np.zeros(EGO_DIM)
    ego[EGO_D], ego[EGO_S_DOT], ego[EGO_LENGTH], ego[EGO_WIDTH] = -3.5, 10.0, 5.0, 2.0
    p = plan(ego, np.array([4.0, 0.0, 40.0, 10.0]))
    state = np.array([1.0, -3.4, 0.01, 10.0])  # x, y, heading, speed
    tracker.control(state, p, 0.3, 0.0)
    t0 = time.perf_counter()
    for _ in range(calls):
        tracker.control(state, p, 0.3, 0.0)
    return (time.perf_counter() - t0) / calls * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calls", type=int, default=2000)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    times = [ms_per_call(args.calls) for _ in range(args.rounds)]
    print(f"PlanTracker.control: {statistics.median(times):.3f} ms per call (median of {args.rounds} rounds)")


if __name__ == "__main__":
    main()
