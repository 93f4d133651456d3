"""Evaluation measures against hand-computed cases and an independent plain implementation;
losses against hand-computed cases."""

import numpy as np
import pytest
import torch

from trainer.losses import generalised, hardest_triplet
from trainer.metrics import amos_test_map, fpr95, matching_ap


def plain_ap(q, db):
    """The HPatches definition written out with loops, as a second opinion."""
    n = len(q)
    hits = []
    for i in range(n):
        dist = [float(np.sqrt(((q[i] - db[j]) ** 2).sum())) for j in range(n)]
        j = min(range(n), key=lambda k: dist[k])
        hits.append((dist[j], i, j == i))
    hits.sort(key=lambda h: (h[0], h[1]))
    prec, rec, tp = [1.0], [0.0], 0
    for k, (_, _, ok) in enumerate(hits, start=1):
        tp += ok
        prec.append(tp / k)
        rec.append(tp / n)
    return sum((rec[k] - rec[k - 1]) * (prec[k] + prec[k - 1]) / 2 for k in range(1, n + 1))


def test_perfect_and_reversed_rankings():
    x = np.arange(5, dtype=float)[:, None]
    assert matching_ap(x, x) == pytest.approx(1.0)
    assert matching_ap(x, x[::-1].copy() + 0.0) == pytest.approx(plain_ap(x, x[::-1].copy()))
    wrong = np.array([[0.0], [10.0]]), np.array([[10.0], [0.0]])
    assert matching_ap(*wrong) == pytest.approx(0.0)


def test_hand_computed_mixed_and_tied_cases():
    # q0 matches db0 at distance 0; q1 is 5 from both, argmin takes db0: wrong, ranked second
    q, db = np.array([[0.0], [5.0]]), np.array([[0.0], [10.0]])
    assert matching_ap(q, db) == pytest.approx(0.5)  # P-R: (0, 1) (.5, 1) (.5, .5)
    # q1 -> db0 at 0.4 (wrong) is ranked before q0 -> db0 at 0.5 (correct)
    q, db = np.array([[1.0], [0.1]]), np.array([[0.5], [100.0]])
    assert matching_ap(q, db) == pytest.approx(0.125)  # P-R: (0, 1) (0, 0) (.5, .5)
    tied = np.array([[0.0], [1.0]]), np.array([[0.5], [0.5]])  # both at 0.5: query order
    assert matching_ap(*tied) == pytest.approx(plain_ap(*tied))


def test_matches_plain_implementation_on_random_data():
    rng = np.random.default_rng(0)
    for n, noise in ((50, 0.3), (80, 1.0), (30, 3.0)):
        a = rng.normal(size=(n, 8))
        b = a + rng.normal(scale=noise, size=a.shape)
        assert matching_ap(a, b) == pytest.approx(plain_ap(a, b), abs=1e-12)


def test_duplicated_descriptors_rank_like_hpatches_benchmark():
    # quantised descriptors repeat rows: exact zero distances and ties must stay exact (the
    # a^2 + b^2 - 2ab shortcut turned them into noise and moved AP by up to 0.07 here)
    rng = np.random.default_rng(3)
    for _ in range(10):
        base = rng.normal(size=(20, 16)).astype(np.float32)
        base /= np.linalg.norm(base, axis=1, keepdims=True)
        a = base[rng.integers(0, 20, 60)]
        b = a.copy()
        b[rng.random(60) < 0.3] = base[rng.integers(0, 20)]
        assert matching_ap(a, b) == pytest.approx(
            plain_ap(a.astype(np.float64), b.astype(np.float64)), abs=1e-12
        )


def test_amos_test_map_averages_pairs():
    rng = np.random.default_rng(1)
    base = rng.normal(size=(40, 1, 16))
    desc = np.repeat(base, 4, axis=1) + rng.normal(scale=0.01, size=(40, 4, 16))
    cams = np.repeat([0, 1], 20)
    assert amos_test_map(desc, cams) == pytest.approx(1.0)
    assert amos_test_map(rng.normal(size=(40, 4, 16)), cams) < 0.3


def test_fpr95():
    d = np.r_[np.linspace(0, 1, 20), np.linspace(0.5, 2, 20)]
    same = np.r_[np.ones(20), np.zeros(20)]
    # 95 % of positives are below 1.0; negatives in [0.5, 1.0] are accepted: 7 of 20
    assert fpr95(d, same) == pytest.approx(7 / 20)
    with pytest.raises(ValueError):
        fpr95(d, np.ones(40))


def test_hardest_triplet_hand_case():
    a = torch.tensor([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    p = torch.tensor([[0.8, 0.6], [0.0, 1.0], [-1.0, 0.0]])
    loss, edge = hardest_triplet(a, p, margin=1.0)
    D = torch.cdist(a, p)
    neg0 = min(D[0, 1], D[0, 2], D[1, 0], D[2, 0])  # row 0 and column 0, anchor swap
    assert edge[0] == pytest.approx(float(D[0, 0] - neg0), abs=1e-5)
    assert loss == pytest.approx(float((1 + edge).clamp_min(0).mean()), abs=1e-6)
    _, no_swap = hardest_triplet(a, p, anchor_swap=False)
    assert no_swap[0] == pytest.approx(float(D[0, 0] - min(D[0, 1], D[0, 2])), abs=1e-5)


def test_near_duplicates_are_not_negatives():
    a = torch.tensor([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])  # rows 0 and 1 are the same patch
    _, edge = hardest_triplet(a, a.clone())
    assert edge[0] == pytest.approx(-float(torch.dist(a[0], a[2])), abs=1e-3)


def test_generalised_loss_and_bad_shapes():
    x = torch.tensor([[[1.0, 0.0], [0.9, 0.1]], [[0.0, 1.0], [0.1, 0.9]]])
    loss, edge = generalised(x, margin=1.0)
    intra = [float(torch.dist(x[c, 0], x[c, 1])) for c in (0, 1)]
    inter = float(torch.cdist(x[0], x[1]).min())  # the same nearest pair for both classes
    want = [i - inter for i in intra]
    assert edge.tolist() == pytest.approx(want, abs=1e-5)
    assert float(loss) == pytest.approx(sum(max(0.0, 1.0 + e) for e in want) / 2, abs=1e-5)
    assert float(generalised(x, margin=0.0)[0]) == 0.0  # separated classes: hinge inactive
    with pytest.raises(ValueError):
        hardest_triplet(torch.zeros(1, 4), torch.zeros(1, 4))
    with pytest.raises(ValueError):
        generalised(torch.zeros(3, 1, 4))


def test_generalised_loss_with_two_positives_sees_anchor_anchor_negatives():
    """HardNet8-Univ's loss: 2 positives, but the hardest negative may be another set's
    *first* patch, which the triplet loss (anchors against positives) never looks at."""
    x = torch.tensor(
        [
            [[1.0, 0.0], [0.6, 0.8]],  # set 0
            [[0.96, 0.28], [-1.0, 0.0]],  # set 1: its first patch is near set 0's first
            [[0.0, -1.0], [0.28, -0.96]],  # set 2
        ]
    )
    loss, edge = generalised(x, margin=1.0)
    d = lambda u, v: float(torch.dist(u, v))  # noqa: E731
    hand = [
        d(x[0, 0], x[0, 1]) - d(x[0, 0], x[1, 0]),  # 0.894 - 0.283
        d(x[1, 0], x[1, 1]) - d(x[1, 0], x[0, 0]),  # 1.980 - 0.283
        d(x[2, 0], x[2, 1]) - min(d(u, v) for u in x[2] for v in x[:2].reshape(4, 2)),
    ]
    assert edge.tolist() == pytest.approx(hand, abs=1e-4)
    assert float(loss) == pytest.approx(sum(max(0.0, 1 + e) for e in hand) / 3, abs=1e-4)
    _, triplet = hardest_triplet(x[:, 0], x[:, 1])
    # the triplet loss misses that negative: its hardest is p0 to a1 (0.632), edge 0.262
    assert float(edge[0]) > float(triplet[0]) + 0.3


def test_loss_setting():
    from pipeline.config import ConfigError
    from trainer.config import TrainConfig

    assert TrainConfig().loss_kind() == "triplet"
    assert TrainConfig(positives=3).loss_kind() == "generalised"
    assert TrainConfig.from_dict({"loss": "generalised"}).loss_kind() == "generalised"
    with pytest.raises(ConfigError, match="2 positives"):
        TrainConfig.from_dict({"loss": "triplet", "positives": 3})
