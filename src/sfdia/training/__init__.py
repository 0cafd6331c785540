"""Fitting the estimator banks, hyper-parameter search, threshold calibration, model bundles."""

from sfdia.training.bundle import load_model, save_model
from sfdia.training.fit import SearchGrid, TrainResult, train
from sfdia.training.tune import TuneResult, tune

__all__ = ["SearchGrid", "TrainResult", "TuneResult", "load_model", "save_model", "train", "tune"]
