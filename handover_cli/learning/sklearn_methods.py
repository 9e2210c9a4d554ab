"""Two scikit-learn classifiers beside the MLP: `logreg` (logistic regression on standardised inputs) and `hgb`
(histogram gradient boosting). Their checkpoints hold plain tensors, never a pickle, so `model.pt` stays
loadable with `torch.load(weights_only=True)`; prediction from those tensors equals scikit-learn's (tested).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from sklearn.ensemble import HistGradientBoostingClassifier
from sklearn.linear_model import LogisticRegression
from threadpoolctl import threadpool_limits

from handover_cli.console import Reporter
from handover_cli.errors import InputError
from handover_cli.learning.features import apply_no_object_rule, training_labels, training_weights
from handover_cli.learning.inputs import check_input_names, classifier_inputs, training_records
from handover_cli.learning.mlp import History, Standardiser, feature_checkpoint, save_checkpoint
from handover_cli.schemas import DecisionChoice, FrameRecord, TrainConfig

# scikit-learn's defaults, written out so a newer scikit-learn cannot change a recorded run; no internal early
# stopping, so nothing is chosen from a validation part the caller did not make.
HGB_SETTINGS = {"max_iter": 100, "learning_rate": 0.1, "max_leaf_nodes": 31, "min_samples_leaf": 20}
LOGREG_SETTINGS = {"C": 1.0, "max_iter": 2000}


def _sigmoid(z: np.ndarray) -> np.ndarray:
    return (1.0 / (1.0 + np.exp(-np.clip(z, -60.0, 60.0)))).astype(np.float32)


class SklearnPredictor(ABC):
    """A fitted classifier as arrays: `parameters` (name -> array) and the logit computed from them."""

    method: str
    parameter_names: tuple[str, ...]
    decision: DecisionChoice | None = None

    def __init__(self, config: TrainConfig, feature_names: list[str], parameters: dict[str, np.ndarray]):
        self.config = config
        self.feature_names = feature_names
        self.parameters = parameters
        self.history = History()  # no epochs, nothing held out

    @abstractmethod
    def logits(self, x: np.ndarray) -> np.ndarray:
        """Log-odds of a handover for input rows `x` [n, d]."""

    def predict_proba(self, records: Sequence[FrameRecord]) -> np.ndarray:
        x, _ = classifier_inputs(records, self.config)
        probabilities = _sigmoid(self.logits(x)) if len(x) else np.zeros(0, dtype=np.float32)
        return apply_no_object_rule(probabilities, records, self.config.no_object_rule)

    def checkpoint(self) -> dict:
        parameters = {name: torch.from_numpy(np.ascontiguousarray(v)) for name, v in self.parameters.items()}
        return feature_checkpoint(self.method, self.config, self.feature_names, parameters=parameters)

    def save(self, run_dir: Path) -> None:
        save_checkpoint(self.checkpoint(), run_dir)

    @classmethod
    def from_checkpoint(cls, checkpoint: dict, run_dir: Path) -> SklearnPredictor:
        del run_dir
        config = TrainConfig.stored(checkpoint["config"])
        parameters = {name: value.numpy() for name, value in checkpoint["parameters"].items()}
        missing = sorted(set(cls.parameter_names) - set(parameters))
        if missing:
            raise KeyError(f"parameter {missing[0]!r} missing")
        names = check_input_names(config, checkpoint["feature_names"])
        cls.check(parameters, len(names))
        predictor = cls(config, names, parameters)
        predictor.logits(np.zeros((1, len(names)), dtype=np.float32))  # shapes that disagree fail here, not later
        return predictor

    @classmethod
    @abstractmethod
    def check(cls, parameters: dict[str, np.ndarray], n_inputs: int) -> None:
        """ValueError where `parameters` could not be what a fit made for `n_inputs` inputs, before any is used."""


class LogisticPredictor(SklearnPredictor):
    method = "logreg"
    parameter_names = ("mean", "std", "flagged", "coef", "intercept")

    @classmethod
    def check(cls, parameters: dict[str, np.ndarray], n_inputs: int) -> None:
        _standardiser(parameters).check(n_inputs)

    def logits(self, x: np.ndarray) -> np.ndarray:
        p = self.parameters
        return _standardiser(p).transform(x).astype(np.float64) @ p["coef"] + p["intercept"][0]


def _standardiser(parameters: dict[str, np.ndarray]) -> Standardiser:
    return Standardiser(parameters["mean"], parameters["std"], [int(i) for i in parameters["flagged"]])


class BoostedTreesPredictor(SklearnPredictor):
    """The trees as flat node arrays (children as global node indices, `roots` the first node of each tree);
    a sample goes left where x[feature] <= threshold, or where it is NaN and missing values go left."""

    method = "hgb"
    parameter_names = ("roots", "feature", "threshold", "missing_left", "left", "right", "leaf", "value", "baseline")

    @classmethod
    def check(cls, parameters: dict[str, np.ndarray], n_inputs: int) -> None:
        """The arrays are trees: one entry per node, indices in range, and every child after its parent (as a fit
        numbers them), so that no walk loops and each ends at a leaf within as many steps as there are nodes."""
        p = parameters
        nodes = p["leaf"].size
        for name, (kinds, length) in TREE_ARRAYS.items():
            size = nodes if length == "nodes" else length
            if p[name].dtype.kind not in kinds or p[name].ndim != 1 or size not in (None, len(p[name])):
                count = "" if size is None else f" {size}"
                raise ValueError(f"hgb trees: {name} is not{count} {KIND_WORDS[kinds]}")
        roots, inner = p["roots"], np.flatnonzero(~p["leaf"])
        if not len(roots) or not ((roots >= 0) & (roots < nodes)).all():
            raise ValueError(f"hgb trees: roots are not one or more nodes of 0..{nodes - 1}")
        for child in ("left", "right"):
            if not ((p[child][inner] > inner) & (p[child][inner] < nodes)).all():
                raise ValueError(f"hgb trees: a split's {child} child is not a later node of 0..{nodes - 1}")
        if not ((p["feature"][inner] >= 0) & (p["feature"][inner] < n_inputs)).all():
            raise ValueError(f"hgb trees: a split's feature is not one of the {n_inputs} inputs 0..{n_inputs - 1}")

    def logits(self, x: np.ndarray) -> np.ndarray:
        p = self.parameters
        x = x.astype(np.float64)
        node = np.tile(p["roots"], (len(x), 1))
        rows = np.arange(len(x))[:, None]
        while True:
            inner = ~p["leaf"][node]
            if not inner.any():
                break
            values = x[rows, p["feature"][node]]
            left = np.where(np.isnan(values), p["missing_left"][node], values <= p["threshold"][node])
            node = np.where(inner, np.where(left, p["left"][node], p["right"][node]), node)
        return p["value"][node].sum(axis=1) + p["baseline"][0]


# The trees' arrays as a checkpoint holds them: numpy dtype kinds, and how many entries ("nodes": one per node,
# None: any number).
TREE_ARRAYS = {
    "roots": ("iu", None),
    "feature": ("iu", "nodes"),
    "threshold": ("f", "nodes"),
    "missing_left": ("b", "nodes"),
    "left": ("iu", "nodes"),
    "right": ("iu", "nodes"),
    "leaf": ("b", "nodes"),
    "value": ("f", "nodes"),
    "baseline": ("f", 1),
}
KIND_WORDS = {"iu": "integers", "b": "true/false flags", "f": "numbers"}


def tree_arrays(model: HistGradientBoostingClassifier) -> dict[str, np.ndarray]:
    """A fitted hgb's trees as the plain arrays `BoostedTreesPredictor` keeps and a checkpoint holds."""
    trees = [predictors[0].nodes for predictors in model._predictors]
    offsets = np.cumsum([0] + [len(nodes) for nodes in trees[:-1]])
    nodes = np.concatenate(trees)
    shift = np.repeat(offsets, [len(t) for t in trees])
    if nodes["is_categorical"].any():
        raise InputError("hgb: categorical splits are not supported")
    return {
        "roots": offsets.astype(np.int64),
        "feature": nodes["feature_idx"].astype(np.int64),
        "threshold": nodes["num_threshold"].astype(np.float64),
        "missing_left": nodes["missing_go_to_left"].astype(bool),
        "left": (nodes["left"] + shift).astype(np.int64),
        "right": (nodes["right"] + shift).astype(np.int64),
        "leaf": nodes["is_leaf"].astype(bool),
        "value": nodes["value"].astype(np.float64),
        "baseline": np.asarray(model._baseline_prediction, dtype=np.float64).ravel(),
    }


def one_thread():
    """One OpenMP/BLAS thread while fitting: the gradient sums of boosting then never depend on the machine's
    cores (as `mlp.fixed_threads`), and on a busy machine OpenMP's spinning threads made a fit 10x slower."""
    return threadpool_limits(limits=1)


def fit_data(
    records: Sequence[FrameRecord], config: TrainConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, list[str]]:
    """What a fit sees: the inputs, the labels (0/1), the sample weights (None: all 1) and the column names."""
    fitted = training_records(records, config)
    x, names = classifier_inputs(fitted, config)
    y = training_labels(fitted, config.no_object_rule)
    if len(np.unique(y)) < 2:
        raise InputError("the training frames hold one class only (after the no-object rule); label both classes")
    return x, y.astype(int), training_weights(fitted), names


def fit_hgb(records: Sequence[FrameRecord], config: TrainConfig, store_dir: Path, reporter: Reporter):
    del store_dir, reporter
    x, y, weights, names = fit_data(records, config)
    model = HistGradientBoostingClassifier(**HGB_SETTINGS, early_stopping=False, random_state=config.seed)
    with one_thread():
        model.fit(x, y, sample_weight=weights)
    return BoostedTreesPredictor(config, names, tree_arrays(model))


def fit_logreg(records: Sequence[FrameRecord], config: TrainConfig, store_dir: Path, reporter: Reporter):
    del store_dir, reporter
    x, y, weights, names = fit_data(records, config)
    standardiser = Standardiser.fit(x)
    with one_thread():
        model = LogisticRegression(**LOGREG_SETTINGS, random_state=config.seed).fit(
            standardiser.transform(x), y, sample_weight=weights
        )
    parameters = {
        "mean": standardiser.mean,
        "std": standardiser.std,
        "flagged": np.asarray(standardiser.flagged, dtype=np.int64),
        "coef": model.coef_[0].astype(np.float64),
        "intercept": model.intercept_.astype(np.float64),
    }
    return LogisticPredictor(config, names, parameters)


SKLEARN_FITS = {"logreg": fit_logreg, "hgb": fit_hgb}
SKLEARN_LOADERS = {"logreg": LogisticPredictor.from_checkpoint, "hgb": BoostedTreesPredictor.from_checkpoint}
