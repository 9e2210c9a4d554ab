"""Issue 9's protocol, on tiny hand-made or synthetic stores: scoring both ways with exact numbers, no fold
leak, the split kinds, camera invariance, the scikit-learn methods' tensor checkpoints, temporal context,
module ablation, the help's names and old artifacts."""

from __future__ import annotations

import numpy as np
from sklearn.utils._openmp_helpers import _openmp_effective_n_threads

from handover_cli.console import QUIET
from handover_cli.learning import sklearn_methods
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
