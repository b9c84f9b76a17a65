"""Blob-to-marker association: Mahalanobis gating, optimal assignment, ambiguity refusal."""
import itertools

import numpy as np
import pytest
from scipy.stats import chi2

from fusion import association as A


def _scene(seed=0, n=4, sigma=2.0):
    rng = np.random.default_rng(seed)
    pred = rng.uniform(100, 900, (n, 2))
    # spread the predictions so that the plain case is unambiguous
    pred += np.arange(n)[:, None] * np.array([[0.0, 60.0]])
    L = rng.normal(size=(n, 2, 2)) * 0.3 + np.eye(2)
    S = sigma ** 2 * (L @ np.transpose(L, (0, 2, 1)))
    return rng, pred, S


def _draw(rng, pred, S):
    return np.array([rng.multivariate_normal(p, s) for p, s in zip(pred, S)])


def test_mahalanobis_against_explicit_inverse():
    rng, pred, S = _scene(1)
    y = rng.uniform(0, 1000, (5, 2))
    d2 = A.mahalanobis_d2(y, pred, S)
    ref = np.array([[(yi - pj) @ np.linalg.inv(Sj) @ (yi - pj) for pj, Sj in zip(pred, S)] for yi in y])
    assert np.allclose(d2, ref, rtol=1e-12)
    with pytest.raises(ValueError, match="positive definite"):
        A.mahalanobis_d2(y, pred[:1], np.array([[[1.0, 2.0], [2.0, 1.0]]]))


def test_chi2_gate():
    assert np.isclose(A.chi2_gate(0.999), chi2.ppf(0.999, 2))
    assert np.isclose(A.chi2_gate(0.99, dof=3), chi2.ppf(0.99, 3))
    with pytest.raises(ValueError):
        A.chi2_gate(1.0)


def test_d2_of_correct_pairs_is_chi2_2():
    rng, pred, S = _scene(2)
    d2, missed = [], 0
    for _ in range(500):
        y = _draw(rng, pred, S)
        a = A.associate(y, pred, S)
        assert np.array_equal(a.marker_idx, a.blob_idx)  # never a wrong pair
        missed += 4 - len(a.blob_idx)
        d2.extend(a.d2)
    assert missed <= 8  # 0.1 % of 2000 pairs fall outside the 99.9 % gate
    assert 1.85 < np.mean(d2) < 2.15  # E[chi2_2] = 2


def test_shuffled_blobs():
    rng, pred, S = _scene(3)
    y = _draw(rng, pred, S)
    p = rng.permutation(4)
    bi, mj, rej, d2 = A.associate(y[p], pred, S)
    assert np.array_equal(p[bi], mj)  # blob bi is y[p[bi]], i.e. marker p[bi]
    assert len(rej) == 0 and len(d2) == 4


def test_missing_marker_and_spurious_blob():
    rng, pred, S = _scene(4)
    y = _draw(rng, pred, S)
    y = np.vstack([y[[0, 1, 3]], [[5.0, 5.0]]])  # marker 2 missing, a spurious blob far away
    bi, mj, rej, _ = A.associate(y, pred, S)
    assert bi.tolist() == [0, 1, 2] and mj.tolist() == [0, 1, 3]
    assert rej.tolist() == [3]


def test_gating_rejects_a_far_outlier_even_alone():
    _, pred, S = _scene(5)
    y = pred[:1] + np.array([[0.0, 10.0 * np.sqrt(S[0, 1, 1])]])  # 10 sigma off marker 0
    a = A.associate(y, pred, S)
    assert len(a.blob_idx) == 0 and a.rejected_blob_idx.tolist() == [0]
    # a looser gate takes it
    a = A.associate(y, pred, S, gate_d2=1e6)
    assert a.marker_idx.tolist() == [0]


def test_near_ambiguity_is_refused_not_guessed():
    pred = np.array([[400.0, 300.0], [406.0, 300.0], [600.0, 500.0]])
    S = np.tile(np.eye(2) * 9.0, (3, 1, 1))  # 3 px sigma: markers 0 and 1 are 2 sigma apart
    y = np.array([[401.0, 300.0], [600.5, 500.0]])  # marker 1 not seen
    a = A.associate(y, pred, S)
    assert a.blob_idx.tolist() == [1] and a.marker_idx.tolist() == [2]
    assert a.rejected_blob_idx.tolist() == [0]
    # both seen, but closer to each other than the margin allows: the swap is nearly as likely
    y2 = np.array([[402.5, 300.0], [403.5, 300.0], [600.5, 500.0]])
    a = A.associate(y2, pred, S)
    assert a.marker_idx.tolist() == [2] and sorted(a.rejected_blob_idx.tolist()) == [0, 1]
    # without the margin, the optimum is taken
    a = A.associate(y2, pred, S, ambiguity_margin_d2=0.0)
    assert a.blob_idx.tolist() == [0, 1, 2] and a.marker_idx.tolist() == [0, 1, 2]
    # well separated within the gate: no refusal
    y3 = np.array([[399.0, 300.0], [407.0, 300.5], [600.5, 500.0]])
    S3 = np.tile(np.eye(2) * 1.0, (3, 1, 1))
    a = A.associate(y3, pred, S3)
    assert a.marker_idx.tolist() == [0, 1, 2]


def test_spurious_blob_next_to_a_marker_is_refused():
    pred = np.array([[400.0, 300.0], [600.0, 500.0]])
    S = np.tile(np.eye(2) * 4.0, (2, 1, 1))
    y = np.array([[400.5, 300.0], [401.5, 300.5], [600.0, 500.5]])  # a reflection 1 px off marker 0
    a = A.associate(y, pred, S)
    assert a.marker_idx.tolist() == [1] and sorted(a.rejected_blob_idx.tolist()) == [0, 1]


def _brute_force_cost(d2, gate):
    """Lowest ``sum d2 + gate * unassigned blobs`` over all partial injective assignments."""
    m, n = d2.shape
    best = gate * m
    for k in range(1, min(m, n) + 1):
        for blobs in itertools.combinations(range(m), k):
            for marks in itertools.permutations(range(n), k):
                c = d2[list(blobs), list(marks)]
                if np.all(c <= gate):
                    best = min(best, float(c.sum()) + gate * (m - k))
    return best


@pytest.mark.parametrize("seed", range(12))
def test_assignment_is_optimal(seed):
    rng = np.random.default_rng(100 + seed)
    m, n = rng.integers(1, 6), rng.integers(1, 6)
    pred = rng.uniform(0, 40, (n, 2))  # crowded: many pairs within the gate
    y = rng.uniform(0, 40, (m, 2))
    S = np.tile(np.eye(2) * 16.0, (n, 1, 1))
    gate = A.chi2_gate(0.999)
    a = A.associate(y, pred, S, ambiguity_margin_d2=0.0)
    d2 = A.mahalanobis_d2(y, pred, S)
    cost = float(a.d2.sum()) + gate * len(a.rejected_blob_idx)
    assert np.isclose(cost, _brute_force_cost(d2, gate))
    assert len(set(a.marker_idx.tolist())) == len(a.marker_idx)
    assert sorted(a.blob_idx.tolist() + a.rejected_blob_idx.tolist()) == list(range(m))
    assert np.all(a.d2 <= gate)


def test_pixel_gate_association():
    pred = np.array([[100.0, 100.0], [300.0, 100.0], [500.0, 400.0]])
    y = np.array([[501.0, 399.0], [99.0, 101.0], [800.0, 50.0]])
    bi, mj, rej, d2 = A.associate_px(y, pred, gate_px=5.0)
    assert bi.tolist() == [0, 1] and mj.tolist() == [2, 0] and rej.tolist() == [2]
    assert np.allclose(d2, [2.0, 2.0])
    valid = np.array([True, True, False])
    a = A.associate_px(y, pred, gate_px=5.0, valid=valid)
    assert a.marker_idx.tolist() == [0]


def test_empty_inputs():
    a = A.associate(np.zeros((0, 2)), np.zeros((3, 2)), np.tile(np.eye(2), (3, 1, 1)))
    assert len(a.blob_idx) == 0 and len(a.rejected_blob_idx) == 0
    a = A.associate(np.ones((2, 2)), np.zeros((0, 2)), np.zeros((0, 2, 2)))
    assert a.rejected_blob_idx.tolist() == [0, 1]


def test_several_bodies_share_one_frame_each_blob_to_one_marker_of_one_body():
    rng, pred_a, S_a = _scene(5, n=4, sigma=1.5)
    pred_b = pred_a + np.array([400.0, 30.0])  # a second body elsewhere in the image
    S_b = S_a.copy()
    y = np.concatenate([_draw(rng, pred_b[:3], S_b[:3]), _draw(rng, pred_a, S_a), [[5.0, 5.0]]])
    g = A.chi2_gate(0.999)
    a, b = A.associate_bodies(y, [(pred_a, S_a, None), (pred_b, S_b, None)], gate_d2=g)
    assert list(a.blob_idx) == [3, 4, 5, 6] and list(a.marker_idx) == [0, 1, 2, 3]
    assert list(b.blob_idx) == [0, 1, 2] and list(b.marker_idx) == [0, 1, 2]
    assert set(a.blob_idx).isdisjoint(b.blob_idx) and list(a.rejected_blob_idx) == [7]
    # one body: the same as associate()
    (one,) = A.associate_bodies(y, [(pred_a, S_a, None)], gate_d2=g)
    ref = A.associate(y, pred_a, S_a, gate_d2=g)
    assert all(np.array_equal(u, v) for u, v in zip(one, ref))


def test_a_blob_between_two_bodies_is_refused_not_guessed():
    pred_a = np.array([[100.0, 100.0], [300.0, 100.0], [100.0, 300.0]])
    pred_b = np.array([[104.0, 100.0], [700.0, 500.0], [900.0, 500.0]])  # marker 0 of b next to a's
    S = np.repeat(np.eye(2)[None] * 9.0, 3, axis=0)
    y = np.array([[102.0, 100.0], [300.0, 100.0], [700.0, 500.0]])
    a, b = A.associate_bodies(y, [(pred_a, S, None), (pred_b, S, None)], gate_d2=A.chi2_gate(0.999))
    assert 0 not in a.blob_idx and 0 not in b.blob_idx  # equally near a's marker 0 and b's marker 0
    assert list(a.blob_idx) == [1] and list(b.blob_idx) == [2] and 0 in a.rejected_blob_idx
    # with one body only the blob is unambiguous
    (only_a,) = A.associate_bodies(y, [(pred_a, S, None)], gate_d2=A.chi2_gate(0.999))
    assert list(only_a.blob_idx) == [0, 1]


def test_explained_blobs_are_assigned_or_inside_a_gate():
    """What may start another body: neither assigned to an active body nor inside one of its gates."""
    S = np.tile(np.eye(2), (2, 1, 1))
    pred_a = np.array([[100.0, 100.0], [200.0, 100.0]])
    pred_b = np.array([[100.0, 300.0], [200.0, 300.0]])
    y = np.array([[100.5, 100.0],  # marker 0 of a
                  [200.0, 300.4],  # marker 1 of b
                  [201.0, 101.0],  # near a's marker 1, but a's marker 1 is refused below (not valid)
                  [100.0, 299.0],  # two blobs at b's marker 0: refused as ambiguous, yet explained
                  [100.0, 301.0],
                  [500.0, 500.0]])  # nobody's
    preds = [(pred_a, S, np.array([True, False])), (pred_b, S, None)]
    gate = A.chi2_gate(0.999, 2)
    assocs = A.associate_bodies(y, preds, gate_d2=gate)
    mask = A.explained_blobs(y, preds, assocs, gate)
    assert list(assocs[0].blob_idx) == [0] and list(assocs[1].blob_idx) == [1]
    assert mask.tolist() == [True, True, False, True, True, False]
    assert A.explained_blobs(np.zeros((0, 2)), preds, assocs, gate).shape == (0,)
