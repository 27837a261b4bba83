"""Umeyama alignment, ATE, TUM files."""

from __future__ import annotations

import numpy as np
import pytest

from vision.evaluation import (
    absolute_trajectory_error,
    associate,
    path_length,
    read_tum,
    umeyama,
    write_tum,
)
from vision.geometry import rotvec_to_matrix


def test_umeyama_recovers_a_similarity():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 3))
    r = rotvec_to_matrix(np.array([0.3, -1.0, 2.0]))
    y = 2.5 * x @ r.T + [1.0, -2.0, 3.0]
    s = umeyama(x, y)
    assert s.scale == pytest.approx(2.5)
    np.testing.assert_allclose(s.rotation, r, atol=1e-10)
    np.testing.assert_allclose(s.apply(x), y, atol=1e-10)
    rigid = umeyama(x, y, with_scale=False)
    assert rigid.scale == 1.0
    with pytest.raises(ValueError):
        umeyama(x[:2], y[:2])


def test_ate_of_a_scaled_copy_is_zero_and_noise_shows():
    rng = np.random.default_rng(1)
    truth = np.cumsum(rng.normal(size=(200, 3)) * 0.05, axis=0)
    est = 0.3 * truth @ rotvec_to_matrix(np.array([0.0, 0.0, 1.0])).T + 5.0
    assert absolute_trajectory_error(est, truth).rmse < 1e-10
    noisy = est + rng.normal(0, 0.003, est.shape)
    res = absolute_trajectory_error(noisy, truth)
    assert res.rmse == pytest.approx(0.01 * np.sqrt(3), rel=0.2)
    assert res.n == 200 and res.max >= res.median
    assert path_length(np.array([[0, 0, 0], [3, 4, 0], [3, 4, 1.0]])) == pytest.approx(6.0)


def test_tum_round_trip_and_association(tmp_path):
    t = np.array([0.0, 0.05, 0.1])
    p = np.arange(9.0).reshape(3, 3)
    q = np.array([[1.0, 0, 0, 0], [0.5, 0.5, 0.5, 0.5], [0, 1.0, 0, 0]])
    path = tmp_path / "traj.tum"
    write_tum(path, t, p, q)
    first = path.read_text().splitlines()[1].split()
    assert first[4:] == ["0.500000000"] * 4 and len(first) == 8
    t2, p2, q2 = read_tum(path)
    np.testing.assert_allclose(t2, t)
    np.testing.assert_allclose(p2, p)
    np.testing.assert_allclose(q2, q)
    i, j = associate(np.array([0.001, 0.065, 0.3]), t, max_dt_s=0.02)
    assert i.tolist() == [0, 1] and j.tolist() == [0, 1]
