"""Shading and compositing on hand-made fragments, against values worked out by hand: the
behaviours wrong versions got past the rest of the suite with (tools/mutants.py)."""

from __future__ import annotations

import numpy as np
import pytest

from posecli.render.camera import Camera
from posecli.render.raster import Fragments
from posecli.render.shading import composite, shade_body

CAMERA = Camera(np.eye(3), np.zeros(3), 5.0, 100.0, 1, 1, perspective=False)
FACES = np.array([[0, 1, 2]])


def fragments(covered: list[list[bool]]) -> Fragments:
    """Samples of one triangle (face 0) at its corner 0 where ``covered``."""
    face = np.where(np.array(covered), 0, -1).astype(np.int32)
    return Fragments(face, np.zeros(face.shape + (2,), np.float32),
                     np.where(face >= 0, 1.0, np.inf).astype(np.float32))


def test_composite_weights_the_body_by_its_coverage():
    rgb = np.array([[[0.8, 0.4, 0.0]]])
    under = np.array([[[0.2, 0.2, 1.0]]])
    got = composite(rgb, np.array([[0.25]]), under)
    # 0.25 body + 0.75 under
    np.testing.assert_allclose(got, [[[0.35, 0.25, 0.75]]], atol=1e-12)
    np.testing.assert_allclose(composite(rgb, np.array([[0.0]]), under), under, atol=0)


@pytest.mark.parametrize("covered, coverage", [
    ([[True, True], [True, True]], 1.0), ([[True, False], [True, False]], 0.5),
    ([[False, False], [False, True]], 0.25), ([[False, False], [False, False]], 0.0)])
def test_coverage_counts_the_supersamples(covered, coverage):
    normals = np.array([[0.0, 0.0, 1.0]] * 3)
    rgb, alpha = shade_body(fragments(covered), 2, normals, FACES, CAMERA)
    assert alpha.tolist() == [[coverage]]
    # the colour does not depend on how much of the pixel is covered (shaded once)
    full, _ = shade_body(fragments([[True, True], [True, True]]), 2, normals, FACES, CAMERA)
    np.testing.assert_array_equal(rgb, full if coverage else np.zeros_like(full))


def test_two_sided_shading_turns_only_the_normals_facing_away():
    towards = np.array([[0.0, 0.0, 1.0]] * 3)
    away = -towards
    one, _ = shade_body(fragments([[True]]), 1, towards, FACES, CAMERA)
    both, _ = shade_body(fragments([[True]]), 1, towards, FACES, CAMERA, two_sided=True)
    back, _ = shade_body(fragments([[True]]), 1, away, FACES, CAMERA, two_sided=True)
    np.testing.assert_array_equal(both, one)
    np.testing.assert_array_equal(back, one)
    dark, _ = shade_body(fragments([[True]]), 1, away, FACES, CAMERA)
    assert np.all(dark < one)  # unturned, a back face gets the ambient and sky light only
