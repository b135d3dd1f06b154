"""Shared fixtures: small synthetic models built in code, a CLI runner."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from posecli.model.synthetic import random_model_arrays
from posecli.readers.native import model_from_arrays


def make_model(num_vertices=60, num_joints=5, num_betas=3, *, dtype=np.float64, seed=0,
               **kwargs):
    arrays = random_model_arrays(num_vertices, num_joints, num_betas, seed=seed, **kwargs)
    return model_from_arrays(arrays, source="synthetic", dtype=dtype)


def save_npz(path, arrays):
    np.savez(path, **arrays)
    return path


@pytest.fixture
def runner():
    return CliRunner()


@pytest.fixture
def small_model():
    return make_model()
