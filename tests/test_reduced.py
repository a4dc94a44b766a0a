"""The reduced quadratic of Eq. (7)-(8) agrees with the objective it is derived from.

Checks are identities, so tolerances are rounding-level: A A^-1 = I to 1e-9 (A has
condition numbers up to ~1e6 on these cameras), values to 1e-10 relative.
"""

from __future__ import annotations

import numpy as np
import pytest

import st_opt


@pytest.fixture(scope="module")
def red(noisy_scene):
    return noisy_scene.problem().reduced


def test_inverse_closed_form(red):
    eye = np.eye(red.A.shape[1])
    assert np.abs(red.A @ red.A_inv - eye).max() < 1e-9
    assert np.allclose(red.A, red.A.transpose(0, 2, 1))
    assert np.all(np.linalg.eigvalsh(red.A)[:, 0] > 0)


def test_unconstrained_minimiser(red):
    assert np.allclose(red.b0.reshape(red.n_frames, -1),
                       np.linalg.solve(red.A, red.beta.reshape(red.n_frames, -1, 1))[..., 0], rtol=1e-9, atol=1e-9)
    assert np.abs(red.gradient(red.b0)).max() < 1e-6 * np.abs(red.beta).max()


def test_value_matches_the_objective(red, noisy_scene):
    rng = np.random.default_rng(0)
    b = red.b0 + rng.normal(scale=30.0, size=red.b0.shape)
    X = red.joints(b)
    f_obj = noisy_scene.problem().objective.value(X)
    quad = 0.5 * np.einsum("fi,fij,fj->f", b.reshape(len(b), -1), red.A, b.reshape(len(b), -1)) \
        - np.einsum("fja,fja->f", red.beta, b) + red.d
    assert np.allclose(red.value(b), f_obj, rtol=1e-10)
    assert np.allclose(quad, f_obj, rtol=1e-7)          # the expanded form loses digits to cancellation


def test_root_map_is_optimal(red, noisy_scene):
    """Moving the root away from the root map's choice only increases the objective."""
    rng = np.random.default_rng(1)
    b = red.b0 + rng.normal(scale=30.0, size=red.b0.shape)
    X = red.joints(b)
    obj = noisy_scene.problem().objective
    base = obj.value(X)
    for delta in np.eye(3) * 1.0:
        assert np.all(obj.value(X + delta) > base)
        assert np.all(obj.value(X - delta) > base)


def test_gradient_by_finite_differences(red):
    rng = np.random.default_rng(2)
    b = red.b0 + rng.normal(scale=30.0, size=red.b0.shape)
    g = red.gradient(b)
    h = 1e-3
    for k, a in [(0, 0), (5, 2), (15, 1)]:
        e = np.zeros_like(b)
        e[:, k, a] = h
        fd = (red.value(b + e) - red.value(b - e)) / (2 * h)
        assert np.allclose(fd, g[:, k, a], rtol=1e-5, atol=1e-6 * np.abs(g).max())


def test_ls_is_per_joint_triangulation(noisy_scene):
    """b0 is the difference of per-joint least-squares points (the core speed hint)."""
    problem = noisy_scene.problem()
    ls = st_opt.solve(problem, "ls")
    assert np.allclose(problem.skeleton.bone_vectors(ls.joints), problem.reduced.b0)
