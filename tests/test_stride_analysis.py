"""STRIDE skill analysis (§4.6.2-4.6.3, Fig. 4.6): reuse matrix, Gini, clustering, skill trace, usage, CSV, plots."""

import csv

import numpy as np
import pytest

from jaxprior.stride import analysis


def _png(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000


def test_gini_known_vectors_and_rows():
    for n in (2, 5, 16):
        assert analysis.gini(np.ones(n)) == pytest.approx(0.0, abs=1e-12)
        assert analysis.gini(np.eye(n)[0] * 3.0) == pytest.approx((n - 1) / n)
        assert analysis.gini(np.eye(n)[0], corrected=True) == pytest.approx(1.0)
    # Σ|xi − xj| = 20 over ordered pairs of [1, 2, 3, 4]; 2 n Σx = 80
    assert analysis.gini([4.0, 1.0, 3.0, 2.0]) == pytest.approx(0.25)
    assert analysis.gini(np.zeros(4)) == 0.0
    rows = analysis.gini(np.array([[1, 1, 1, 1], [0, 0, 5, 0], [4, 1, 3, 2]], float))
    np.testing.assert_allclose(rows, [0.0, 0.75, 0.25], atol=1e-12)
    # the definition by mean absolute difference, on random data
    x = np.random.default_rng(0).random((6, 7))
    brute = np.abs(x[:, :, None] - x[:, None, :]).sum((1, 2)) / (2 * 7 * x.sum(1))
    np.testing.assert_allclose(analysis.gini(x), brute, rtol=1e-12)
    with pytest.raises(ValueError, match="non-negative"):
        analysis.gini([1.0, -0.5])


def test_reuse_gini_counts_only_the_slots_that_exist_on_a_matrix_derived_by_hand():
    # Row i (1-based) can weight slots 1..i only. By hand, G = Σ_ordered pairs |x_a − x_b| / (2 m Σx):
    #   row 1 [1]:              slots ≤ 1: 0 (one weight);       5 columns: 4 pairs of 1 with a 0, ×2 → 8/10 = 0.8
    #   row 2 [.25, .75]:       slots ≤ 2: 2·0.5/(2·2) = 0.25;   5 columns: 2·(0.5 + 3·1.0)/(2·5) = 0.7
    #   row 3 [.5, .3, .2]:     slots ≤ 3: 2·0.6/(2·3) = 0.2;    5 columns: 2·(0.6 + 2·1.0)/(2·5) = 0.52
    # earlier slots only (renormalised): row 2 [1] → 0; row 3 [.625, .375] → 2·0.25/(2·2) = 0.125
    m = np.array([[1.0, 0, 0, 0, 0], [0.25, 0.75, 0, 0, 0], [0.5, 0.3, 0.2, 0, 0]])
    e = np.array([[0.0, 0, 0, 0, 0], [1.0, 0, 0, 0, 0], [0.625, 0.375, 0, 0, 0]])
    g = analysis.reuse_gini(m, e)
    np.testing.assert_allclose(g["gini_existing"], [0.0, 0.25, 0.2], atol=1e-12)
    np.testing.assert_allclose(g["gini_all_columns"], [0.8, 0.7, 0.52], atol=1e-12)
    np.testing.assert_allclose(g["gini_earlier_existing"], [0.0, 0.125], atol=1e-12)
    assert g["mean_gini_existing"] == pytest.approx(0.225)  # rows 2-3: the root row says nothing
    assert g["mean_gini_all_columns_rows2"] == pytest.approx(0.61)
    assert g["mean_gini_all_columns"] == pytest.approx(2.02 / 3)
    assert g["mean_gini_earlier_existing"] == pytest.approx(0.0625)
    one = analysis.reuse_gini([[1.0, 0.0]])
    assert one["gini_existing"] == [0.0] and one["mean_gini_existing"] is None
    with pytest.raises(ValueError, match="cols >= rows"):
        analysis.reuse_gini(np.ones((3, 2)))


def test_reuse_matrix_rows_are_normalised_mean_weights():
    rng = np.random.default_rng(1)
    w1 = np.tile([1.0, 0.0, 0.0], (50, 1))
    w2 = rng.dirichlet([1, 1], size=(20, 4))  # (T, B, 2): behaviour 2 only has 2 slots
    w3 = rng.dirichlet([1, 1, 1], size=40)
    m = analysis.reuse_matrix({"Run": w1, "Walk": w2, "Crouch": w3})
    assert m.shape == (3, 3)
    np.testing.assert_allclose(m.sum(1), 1.0)
    np.testing.assert_allclose(m[1, :2], w2.reshape(-1, 2).mean(0) / w2.reshape(-1, 2).mean(0).sum())
    assert m[1, 2] == 0.0
    np.testing.assert_allclose(m[2], w3.mean(0) / w3.mean(0).sum())
    earlier = analysis.reuse_matrix([w1, w2, w3], include_current=False)  # Fig. 4.6: frozen slices only
    np.testing.assert_array_equal(earlier[0], 0.0)
    np.testing.assert_allclose(earlier[1], [1.0, 0.0, 0.0])
    np.testing.assert_allclose(earlier[2, :2], w3.mean(0)[:2] / w3.mean(0)[:2].sum())
    np.testing.assert_allclose(earlier[1:].sum(1), 1.0)
    with pytest.raises(ValueError, match="non-zero weight on slot 2"):
        analysis.reuse_matrix([w3], num_slices=2)


def test_cluster_rows_orders_similar_rows_together():
    m = np.array([
        [0.9, 0.1, 0.0, 0.0],
        [0.0, 0.0, 0.8, 0.2],
        [0.85, 0.15, 0.0, 0.0],
        [0.0, 0.1, 0.7, 0.2],
        [0.8, 0.2, 0.0, 0.0],
    ])
    order, link = analysis.cluster_rows(m)
    assert sorted(order.tolist()) == list(range(5))
    assert link.shape == (4, 4)
    pos = {r: i for i, r in enumerate(order.tolist())}
    assert sorted(pos[r] for r in (0, 2, 4)) in ([0, 1, 2], [2, 3, 4])  # the two clusters are contiguous
    one_order, one_link = analysis.cluster_rows(m[:1])
    assert one_order.tolist() == [0] and one_link.shape == (0, 4)


def test_skill_trace_records_segments_and_names():
    code = np.array([[3, 0], [3, 0], [5, 0], [17, 1], [17, 1]])  # (T=5, B=2)
    slc = code // 16
    trace = {"code": code, "slice": slc, "local_code": code % 16,
             "weights": np.stack([np.array([0.7, 0.3])] * 5)[:, None].repeat(2, 1)}
    rec = analysis.skill_trace(trace, names=["Run", "Walk"])
    assert [r["step"] for r in rec] == [0, 1, 2, 3, 4]
    assert [r["code_name"] for r in rec] == ["Run/3", "Run/3", "Run/5", "Walk/1", "Walk/1"]
    assert [r["weight"] for r in rec] == [0.7, 0.7, 0.7, 0.3, 0.3]
    segs = analysis.trace_segments(rec)
    assert [(s["start"], s["end"], s["code"]) for s in segs] == [(0, 2, 3), (2, 3, 5), (3, 5, 17)]
    named = analysis.skill_trace(trace, names={3: "turn right"}, world=1, start_step=10)
    assert named[0]["code_name"] == "s0c0" and named[0]["step"] == 10
    assert analysis.skill_trace({k: v[:, 0] for k, v in trace.items()}, names={3: "turn right"})[0]["code_name"] == "turn right"
    with pytest.raises(ValueError, match="'local_code'"):
        analysis.skill_trace({"code": code, "slice": slc})


def test_usage_over_training_from_cumulative_counters():
    cum = np.array([[2, 2, 0, 0], [2, 6, 4, 0], [2, 6, 4, 0]], float)
    u = analysis.usage_over_training([100, 200, 300], cum, slice_ids=[0, 0, 1, -1])
    np.testing.assert_allclose(u["counts"], [[2, 2, 0, 0], [0, 4, 4, 0], [0, 0, 0, 0]])
    np.testing.assert_allclose(u["fraction"], [[0.5, 0.5, 0, 0], [0, 0.5, 0.5, 0], [0, 0, 0, 0]])
    np.testing.assert_allclose(u["slice_fraction"], [[1.0, 0.0], [0.5, 0.5], [0.0, 0.0]])
    with pytest.raises(ValueError, match="went down"):
        analysis.usage_over_training([1, 2], [[3, 0], [1, 0]])


def test_csv_writers_and_plots(tmp_path):
    rng = np.random.default_rng(2)
    m = analysis.reuse_matrix([rng.dirichlet(np.ones(4), 30) for _ in range(4)])
    names = ["Run", "Jaunty", "Stomp", "Crouch"]
    p = analysis.write_matrix_csv(tmp_path / "reuse.csv", m, names, names)
    rows = list(csv.reader(p.open()))
    assert rows[0] == ["behaviour", *names] and len(rows) == 5
    np.testing.assert_allclose([float(v) for v in rows[2][1:]], m[1])
    _png(analysis.plot_reuse_matrix(m, tmp_path / "reuse.png", names, names))
    _png(analysis.plot_reuse_matrix(m[:1], tmp_path / "reuse1.png", names[:1], names))

    code = rng.integers(0, 32, size=60)
    trace = {"code": code, "slice": code // 16, "local_code": code % 16, "weights": rng.dirichlet([1, 1], 60)}
    rec = analysis.skill_trace(trace, names=names[:2])
    p = analysis.write_records_csv(tmp_path / "trace.csv", rec)
    back = list(csv.DictReader(p.open()))
    assert len(back) == 60 and back[5]["code_name"] == rec[5]["code_name"]
    _png(analysis.plot_skill_trace(rec, tmp_path / "trace.png", weights=trace["weights"], slice_names=names[:2]))

    usage = analysis.usage_over_training([1, 2, 3], np.cumsum(rng.integers(0, 5, size=(3, 32)), 0), slice_ids=np.arange(32) // 16)
    p = analysis.write_usage_csv(tmp_path / "usage.csv", usage, by="slice")
    assert next(csv.reader(p.open())) == ["step", "slice_0", "slice_1"]
    _png(analysis.plot_usage(usage, tmp_path / "usage_slice.png"))
    _png(analysis.plot_usage(usage, tmp_path / "usage_code.png", by="code"))
