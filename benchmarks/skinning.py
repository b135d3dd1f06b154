"""Cost of the skinning methods: poses per second of ``lbs``, ``dqs`` and ``cor`` through
:meth:`BodyModel.forward`, and each method's time per pose as a ratio to ``lbs`` measured in the
same run, on the SMPL-sized synthetic model (6890 vertices, 24 joints, 10 betas, 207 pose
correctives) and on the built-in ``makehuman`` body (13,380 vertices, 53 joints, no correctives),
at batch 1 and 1,024, float32. Also the one-off cost of computing the centres of rotation.

    python benchmarks/skinning.py            # about a minute
    python benchmarks/skinning.py --quick

The methods are timed in alternating rounds, so a load that comes and goes on the machine hits
all alike; figures are medians over rounds, the ratios medians of the per-round ratios.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from _common import ROOT  # noqa: F401  (puts the project on the path)

from posecli.kernels.cor import cor_centers, cor_work
from posecli.model.synthetic import random_model_arrays, random_pose
from posecli.readers import load_model
from posecli.readers.native import model_from_arrays

METHODS = ("lbs", "dqs", "cor")


def models() -> dict:
    smpl = model_from_arrays(random_model_arrays(6890, 24, 10, seed=0), source="synthetic",
                             dtype=np.float32, name="smpl-sized")
    return {"smpl-sized": smpl, "makehuman": load_model("makehuman")}


def per_pose(model, pose, betas, method: str, calls: int) -> float:
    start = time.perf_counter()
    for _ in range(calls):
        model.forward(pose, betas, skinning=method)
    return (time.perf_counter() - start) / calls / len(pose)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    rounds = 3 if args.quick else 7
    print(f"{'model':<11} {'batch':>5} {'method':<4} {'poses/s':>10} {'x lbs':>6}")
    for name, model in models().items():
        for batch in (1, 1024):
            pose = random_pose(model.num_joints, (batch,), scale=0.4, seed=1).astype(np.float32)
            betas = None
            calls = 60 if batch == 1 else 1
            for method in METHODS:  # warm up: plans, kernels, centres
                model.forward(pose[:2], skinning=method)
            times: dict[str, list[float]] = {m: [] for m in METHODS}
            for _ in range(rounds):
                for method in METHODS:
                    times[method].append(per_pose(model, pose, betas, method, calls))
            for method in METHODS:
                ratio = statistics.median(a / b for a, b in zip(times[method], times["lbs"],
                                                                strict=True))
                rate = 1.0 / statistics.median(times[method])
                print(f"{name:<11} {batch:>5} {method:<4} {rate:>10.1f} {ratio:>6.2f}")
        start = time.perf_counter()
        cor_centers(model.v_template, model.faces, model.weights)
        took = time.perf_counter() - start
        work = cor_work(np.asarray(model.weights, np.float64), model.faces)
        print(f"{name:<11} centres of rotation: {took:.2f} s ({work:,} vertex-triangle terms)")


if __name__ == "__main__":
    main()
