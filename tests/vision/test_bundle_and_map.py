"""Local bundle adjustment, the map's bookkeeping and the keyframe cap rule."""

from __future__ import annotations

import numpy as np
import pytest

from vision.bundle import BundleProblem, bundle_adjust, hold_scale_gauge
from vision.geometry import Pose
from vision.map import Keyframe, Map, keyframe_to_drop
from vision.pose import tangent_bases

F = 300.0


def _ba_scene(rng, n_kf=6, m=600, noise_px=0.5):
    x = np.column_stack([rng.uniform(-4, 4, m), rng.uniform(-3, 3, m), rng.uniform(1.8, 2.2, m)])
    poses = [Pose.from_rotvec(rng.normal(0, 0.05, 3), np.array([0.2 * i, 0.05 * i, 0.0]))
             for i in range(n_kf)]
    kf, pt, bear = [], [], []
    for i, p in enumerate(poses):
        pc = p.apply(x)
        b = pc / np.linalg.norm(pc, axis=1, keepdims=True)
        vis = (b[:, 2] > 0.5) & (rng.random(m) < 0.7)
        b = b + rng.normal(0, noise_px / F, b.shape)
        b /= np.linalg.norm(b, axis=1, keepdims=True)
        kf += [i] * int(vis.sum())
        pt += list(np.flatnonzero(vis))
        bear.append(b[vis])
    return x, poses, np.array(kf), np.array(pt), np.concatenate(bear)


def test_bundle_adjustment_recovers_poses_and_points():
    rng = np.random.default_rng(0)
    x, poses, kf, pt, bear = _ba_scene(rng)
    free = np.array([False, False, True, True, True, True])
    init = [p if not f else p.retract(rng.normal(0, 0.01, 6))
            for p, f in zip(poses, free, strict=True)]
    x0 = x + rng.normal(0, 0.03, x.shape)
    calls = []
    res = bundle_adjust(BundleProblem(tuple(init), free, x0, kf, pt, tangent_bases(bear), bear,
                                      F), max_iterations=10, should_yield=lambda: calls.append(1))
    assert res.final_cost < 0.05 * res.initial_cost
    for est, tru, f in zip(res.poses, poses, free, strict=True):
        if not f:
            assert est is not None and np.allclose(est.translation, tru.translation)
        assert np.linalg.norm(est.centre - tru.centre) < 0.005
    assert np.median(np.linalg.norm(res.points - x, axis=1)) < 0.8 * np.median(
        np.linalg.norm(x0 - x, axis=1))
    assert np.median(res.errors_px) < 1.0
    assert len(calls) >= res.iterations  # yields at least once per iteration


def _scaled_about(poses, points, c0, s):
    """The scene scaled by ``s`` about ``c0`` (a similarity: the same bearings)."""
    out = tuple(Pose(p.rotation, -p.rotation @ (c0 + s * (p.centre - c0))) for p in poses)
    return out, c0 + s * (points - c0)


def _bearings(poses, points, kf, pt):
    pc = np.array([poses[k].apply(points[j][None])[0] for k, j in zip(kf, pt, strict=True)])
    return pc / np.linalg.norm(pc, axis=1, keepdims=True)


@pytest.mark.parametrize("s", [0.5, 0.97, 1.0, 1.03, 2.0])
@pytest.mark.parametrize("fixed", [0, 3])
def test_the_scale_gauge_is_taken_back_to_where_it_started(s, fixed):
    # GIVEN a scene and the same scene drifted along the gauge (scaled by s about the fixed
    # keyframe's centre): WHEN the gauge is held, THEN the scene is the one it started from,
    # and every bearing (so every residual) is unchanged
    rng = np.random.default_rng(2)
    x, poses, kf, pt, _ = _ba_scene(rng, m=80)
    poses = tuple(poses)
    c0 = poses[fixed].centre
    drifted, xd = _scaled_about(poses, x, c0, s)
    held, xh = hold_scale_gauge(poses, drifted, xd, fixed)
    for a, b in zip(held, poses, strict=True):
        np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-12)
        np.testing.assert_allclose(a.centre, b.centre, atol=1e-9)
    np.testing.assert_allclose(xh, x, atol=1e-9)
    np.testing.assert_allclose(_bearings(held, xh, kf, pt), _bearings(drifted, xd, kf, pt),
                               atol=1e-12)


def test_an_adjustment_held_by_one_keyframe_keeps_the_keyframes_spread():
    # the mapper's case: all keyframes but the oldest free, the scale free with them
    rng = np.random.default_rng(3)
    x, poses, kf, pt, bear = _ba_scene(rng)
    free = np.array([False] + [True] * 5)
    init = tuple(p if not f else p.retract(rng.normal(0, 0.01, 6))
                 for p, f in zip(poses, free, strict=True))
    res = bundle_adjust(BundleProblem(init, free, x + rng.normal(0, 0.03, x.shape), kf, pt,
                                      tangent_bases(bear), bear, F), max_iterations=10)
    held, xh = hold_scale_gauge(init, res.poses, res.points, 0)

    def spread(ps):
        return sum(float(np.linalg.norm(p.centre - ps[0].centre)) for p in ps)

    assert spread(held) == pytest.approx(spread(init), rel=1e-12)
    np.testing.assert_allclose(held[0].translation, init[0].translation)
    np.testing.assert_allclose(_bearings(held, xh, kf, pt),
                               _bearings(res.poses, res.points, kf, pt), atol=1e-12)


def test_no_spread_leaves_the_adjustment_as_it_is():
    p = (Pose.identity(), Pose.identity())
    pts = np.ones((3, 3))
    held, xh = hold_scale_gauge(p, p, pts, 0)
    assert held is p and xh is pts


def test_bundle_adjustment_downweights_outliers():
    rng = np.random.default_rng(1)
    x, poses, kf, pt, bear = _ba_scene(rng, noise_px=0.3)
    bad = rng.random(len(bear)) < 0.05
    bear[bad] = bear[bad] + rng.normal(0, 0.05, (bad.sum(), 3))
    bear /= np.linalg.norm(bear, axis=1, keepdims=True)
    free = np.array([False, False, True, True, True, True])
    init = [p if not f else p.retract(rng.normal(0, 0.005, 6))
            for p, f in zip(poses, free, strict=True)]
    res = bundle_adjust(BundleProblem(tuple(init), free, x, kf, pt, tangent_bases(bear), bear,
                                      F), max_iterations=10)
    assert max(np.linalg.norm(e.centre - t.centre) for e, t in
               zip(res.poses, poses, strict=True)) < 0.005
    assert np.median(res.errors_px[bad]) > 5.0


def test_keyframe_to_drop_is_the_farthest():
    centres = {0: np.zeros(3), 1: np.array([1.0, 0, 0]), 2: np.array([0, 3.0, 0]),
               3: np.array([0.5, 0.5, 0])}
    assert keyframe_to_drop(centres, np.array([0.4, 0.4, 0.0]), frozenset({3})) == 2
    assert keyframe_to_drop(centres, np.array([0.0, 3.0, 0.0]), frozenset({2})) == 1
    # ties go to the oldest id
    assert keyframe_to_drop({5: np.ones(3), 4: -np.ones(3)}, np.zeros(3)) == 4
    with pytest.raises(ValueError):
        keyframe_to_drop({1: np.zeros(3)}, np.zeros(3), frozenset({1}))


def _kf(m, x, t=0):
    return Keyframe(m.new_keyframe_id(), Pose(np.eye(3), np.array([-x, 0.0, 0.0])),
                    np.zeros((4, 4), np.uint8), t)


def test_cap_drops_the_farthest_keyframe_with_its_points():
    m = Map()
    kfs = [_kf(m, x) for x in (0.0, 1.0, 2.0, 3.0)]
    for k in kfs:
        m.add_keyframe(k)
    # each keyframe creates two points, all seen by their neighbour too
    for i, k in enumerate(kfs):
        other = kfs[min(i + 1, 3) if i < 3 else 2]
        for j in range(2):
            m.add_point(np.array([k.id, j, 1.0]), k.id, np.array([1.0, 1.0]), None,
                        {k.id: np.array([1.0, 1.0]), other.id: np.array([2.0, 2.0])})
    new = _kf(m, 3.5)
    m.add_keyframe(new)
    dropped = m.enforce_cap(4, new.id)
    assert dropped == [kfs[0].id]  # centre at x = 0 is farthest from x = 3.5
    assert kfs[0].id not in m.keyframes and len(m.keyframes) == 4
    assert all(p.source_kf != kfs[0].id for p in m.points.values())
    assert len(m.points) == 6
    # no dangling observations either way
    for p in m.points.values():
        assert all(p.id in m.keyframes[k].obs for k in p.kfs)
    for k in m.keyframes.values():
        assert all(k.id in m.points[pid].kfs for pid in k.obs)
    snap = m.snapshot()
    assert snap.n_points == 6 and set(snap.keyframes) == set(m.keyframes)
    assert {snap.index_of[int(i)] for i in snap.point_ids} == set(range(6))


def test_removing_points_and_observations():
    m = Map()
    a, b = _kf(m, 0.0), _kf(m, 1.0)
    m.add_keyframe(a)
    m.add_keyframe(b)
    pid = m.add_point(np.ones(3), a.id, np.zeros(2), None, {a.id: np.zeros(2), b.id: np.ones(2)})
    m.remove_observation(b.id, pid)
    assert m.points[pid].kfs == {a.id} and pid not in b.obs
    m.remove_point(pid)
    assert pid not in m.points and pid not in a.obs
