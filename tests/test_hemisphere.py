"""Cosine-weighted direction sets and tangent frames."""

from __future__ import annotations

import numpy as np
import pytest

from sim.errors import InputError
from sim.hemisphere import cosine_directions, sphere_directions, tangent_frames, to_world

#: Stratified sets estimate the cosine-weighted moments far better than 1/sqrt(n).
MOMENT_TOL = 0.01
ORTHO_TOL = 1e-12


@pytest.mark.parametrize("n_rays", [1, 7, 256, 1000])
def test_cosine_directions_unit_upper(n_rays):
    d = cosine_directions(n_rays, seed=3)
    assert d.shape == (n_rays, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=ORTHO_TOL)
    assert np.all(d[:, 2] >= 0.0)


@pytest.mark.parametrize("n_rays", [256, 1000])
def test_cosine_weighting_moments(n_rays):
    """Under p(w) = cos(theta)/pi: E[cos] = 2/3, E[cos^2] = 1/2, E[x] = E[y] = 0."""
    d = cosine_directions(n_rays, seed=0)
    assert abs(d[:, 2].mean() - 2 / 3) < MOMENT_TOL
    assert abs((d[:, 2] ** 2).mean() - 0.5) < MOMENT_TOL
    assert np.all(np.abs(d[:, :2].mean(axis=0)) < MOMENT_TOL)


def test_direction_sets_fixed_per_seed():
    a, b = cosine_directions(64, seed=1), cosine_directions(64, seed=1)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, cosine_directions(64, seed=2))
    assert not a.flags.writeable
    sphere = sphere_directions(64, 1, 1)
    np.testing.assert_array_equal(sphere, sphere_directions(64, 1, 1))
    assert not np.allclose(sphere, sphere_directions(64, 1, 2))
    assert not sphere.flags.writeable


@pytest.mark.parametrize("bad", [0, -3, 2.5, True])
def test_bad_n_rays(bad):
    with pytest.raises(InputError, match="n_rays"):
        cosine_directions(bad)


def test_bad_seed_and_depth():
    with pytest.raises(InputError, match="seed"):
        cosine_directions(8, seed=-1)
    with pytest.raises(InputError, match="stream"):
        sphere_directions(8, 0, 0)


def test_sphere_directions_uniform_and_cosine_about_normal():
    """u uniform on the sphere: E[u] = 0, E[z^2] = 1/3; normal + u is cosine-weighted."""
    u = sphere_directions(4096, seed=0, stream=1)
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0, atol=ORTHO_TOL)
    assert np.all(np.abs(u.mean(axis=0)) < MOMENT_TOL)
    assert abs((u[:, 2] ** 2).mean() - 1 / 3) < MOMENT_TOL
    normal = np.array([0.6, 0.0, -0.8])
    d = normal + u
    cos = d @ normal / np.linalg.norm(d, axis=1)
    assert np.all(cos >= -ORTHO_TOL)
    assert abs(cos.mean() - 2 / 3) < MOMENT_TOL
    assert abs((cos**2).mean() - 0.5) < MOMENT_TOL


def test_tangent_frames_orthonormal_all_directions():
    rng = np.random.default_rng(0)
    normals = np.vstack(
        [rng.normal(size=(200, 3)), [[0, 0, 1], [0, 0, -1], [1e-9, 0, -1], [0, 1e-12, 1], [1, 0, 0]]]
    )
    frames = tangent_frames(normals)
    unit = normals / np.linalg.norm(normals, axis=1)[:, None]
    eye = np.einsum("nij,nkj->nik", frames, frames)
    np.testing.assert_allclose(eye, np.broadcast_to(np.eye(3), eye.shape), atol=1e-9)
    np.testing.assert_allclose(frames[:, 2], unit, atol=ORTHO_TOL)
    np.testing.assert_allclose(np.linalg.det(frames), 1.0, atol=1e-9)


def test_to_world_maps_z_to_normal():
    normals = np.array([[0, 0, 1.0], [0, 1.0, 0], [0.6, 0, -0.8]])
    world = to_world([[0, 0, 1.0], [1.0, 0, 0]], tangent_frames(normals))
    assert world.shape == (3, 2, 3)
    np.testing.assert_allclose(world[:, 0], normals, atol=ORTHO_TOL)
    np.testing.assert_allclose(np.einsum("ij,ij->i", world[:, 1], normals), 0.0, atol=ORTHO_TOL)


def test_tangent_frames_rejects_zero_normal():
    with pytest.raises(InputError, match="zero vector"):
        tangent_frames([[0, 0, 0]])
