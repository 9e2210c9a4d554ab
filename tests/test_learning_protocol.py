"""Issue 9's protocol, on tiny hand-made or synthetic stores: scoring both ways with exact numbers, no fold
leak, the split kinds, camera invariance, the scikit-learn methods' tensor checkpoints, temporal context,
module ablation, the help's names and old artifacts."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.metrics import roc_auc_score
from sklearn.utils._openmp_helpers import _openmp_effective_n_threads

from handover_cli.console import QUIET
from handover_cli.learning import sklearn_methods
from handover_cli.learning.metrics import rank_auc, video_bootstrap
from handover_cli.learning.presets import make_config
from handover_cli.synthetic import synthetic_store


def usable(store) -> list:
    return [record for record in store.frames if record.ok and record.label is not None]


def test_hgb_fits_on_one_thread(monkeypatch, tmp_path):
    # OpenMP's threads spin against each other on a busy machine (a kwan2020 fit took 13 s instead of 1 s), and
    # the gradient sums would depend on the number of cores.
    threads = []

    class Spy(sklearn_methods.HistGradientBoostingClassifier):
        def fit(self, x, y):
            threads.append(_openmp_effective_n_threads())
            return super().fit(x, y)

    monkeypatch.setattr(sklearn_methods, "HistGradientBoostingClassifier", Spy)
    sklearn_methods.fit_hgb(usable(synthetic_store(2, 20, seed=0)), make_config(), tmp_path, QUIET)
    assert threads == [1]


@settings(max_examples=80, deadline=None)
@given(
    st.lists(st.tuples(st.integers(0, 1), st.sampled_from([0.0, 0.25, 0.5, 0.5, 0.75, 1.0])), min_size=2, max_size=40)
)
def test_the_bootstrap_auc_is_roc_auc_score(pairs):
    labels = np.asarray([label for label, _ in pairs])
    scores = np.asarray([score for _, score in pairs], dtype=np.float32)
    if len(set(labels.tolist())) < 2:
        return
    assert rank_auc(labels, scores) == pytest.approx(roc_auc_score(labels, scores), abs=1e-12)


def test_video_bootstrap_interval_is_the_percentiles_of_roc_auc_score():
    rng = np.random.default_rng(3)
    videos = np.repeat([f"v{i}" for i in range(6)], 5)
    labels, scores = rng.integers(0, 2, 30), rng.random(30).astype(np.float32)
    interval = video_bootstrap(videos, labels, scores, 0.5, seed=4)
    draw = np.random.default_rng([4, 2])
    aucs = []
    for _ in range(interval.resamples):
        rows = np.concatenate([np.flatnonzero(videos == f"v{i}") for i in draw.integers(0, 6, 6)])
        if len(set(labels[rows].tolist())) == 2:
            aucs.append(roc_auc_score(labels[rows], scores[rows]))
    assert interval.roc_auc == pytest.approx(np.percentile(aucs, [2.5, 97.5]).tolist(), abs=1e-12)
