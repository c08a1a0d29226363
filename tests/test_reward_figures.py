"""Dataset figures of thesis §2.2.3 (Fig. 2.6 and Fig. 2.7) on a small synthetic dataset (no simulation)."""

import json

import numpy as np

from jaxprior.reward.dataset import load_dataset
from synthetic_operators import write_synthetic_dataset
from jaxprior.reward.figures import pearson, session_table, write_dataset_figures


def test_pearson_matches_numpy_and_zeroes_constant_columns():
    x = np.random.default_rng(0).normal(size=(30, 3))
    x = np.c_[x, np.full(30, 2.0)]
    r = pearson(x)
    assert np.allclose(r[:3, :3], np.corrcoef(x[:, :3].T))
    assert np.all(r[3] == 0) and np.all(r[:, 3] == 0)


def test_session_table_and_figures(tmp_path):
    ds = write_synthetic_dataset(tmp_path / "ds", n_expert=3, n_novice=4, steps=(60, 90), seed=0)
    labels, values = session_table(ds)
    assert values.shape == (7, len(labels)) and "Table 2.2 score" in labels and "avg power % (end)" in labels
    j = labels.index("Table 2.2 score")
    assert values[:, j].tolist() == [ds.index[i].score for i in ds.ids]
    assert not any(label.startswith("operator ") for label in labels)  # no operators.json: no operator side
    (tmp_path / "ds" / "operators.json").write_text(json.dumps({"params": {"skill": [0.1 * k for k in range(7)]}}))
    labels, values = session_table(ds)
    k = labels.index("operator skill")
    assert np.allclose(values[:, k], [0.1 * int(i.rsplit("_", 1)[1]) for i in ds.ids])
    paths = write_dataset_figures(ds)
    assert all(p.stat().st_size > 0 for p in paths)
    saved = json.loads(paths[2].read_text())
    assert saved["labels"] == labels and np.allclose(saved["pearson"], pearson(values), atol=1e-4)
    load_dataset(tmp_path / "ds")  # the figure files do not upset the loader
