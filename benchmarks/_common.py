"""Helpers shared by the benchmark scripts: the SMPL-sized synthetic model and timing."""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from posecli.model.smpl_tables import SMPL_JOINT_NAMES  # noqa: E402
from posecli.model.synthetic import random_model_arrays  # noqa: E402


def smpl_sized_model(path: Path, *, seed: int = 0) -> Path:
    """Write the SMPL-sized synthetic model (6890 vertices, 24 joints, 10 betas, 207
    correctives) as a float32 native NPZ."""
    arrays = random_model_arrays(6890, 24, 10, seed=seed)
    arrays["joint_names"] = np.array(SMPL_JOINT_NAMES)
    arrays = {k: v.astype(np.float32) if v.dtype == np.float64 else v for k, v in arrays.items()}
    np.savez(path, **arrays)
    return path


def motion_file(path: Path, frames: int, *, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    np.savez(path, poses=rng.normal(scale=0.3, size=(frames, 72)),
             trans=rng.normal(scale=0.1, size=(frames, 3)), betas=rng.normal(size=10),
             mocap_framerate=np.array(60.0))
    return path


def posecli_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "posecli", *args]


def env() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def wall(cmd: list[str], repeat: int = 5) -> float:
    """Median wall time of a command, seconds (fails loudly if the command fails)."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        subprocess.run(cmd, check=True, env=env(), stdout=subprocess.DEVNULL)
        times.append(time.perf_counter() - start)
    return statistics.median(times)
