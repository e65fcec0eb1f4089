"""The people forecast (shared/forecast.py, models/forecast/train.py): training and the committed model."""

from pathlib import Path

import numpy as np
import pytest

from shared.forecast import Forecaster

COMMITTED = Path(__file__).resolve().parents[1] / "models" / "forecast" / "forecast.npz"


def test_a_short_training_run_writes_a_forecaster_that_loads(tmp_path):
    pytest.importorskip("torch")
    from models.forecast.train import main

    assert main(["--seeds", "2", "--steps", "500", "--epochs", "1", "--modes", "2", "--out", str(tmp_path)]) == 0
    fc = Forecaster.load(tmp_path / "forecast.npz")
    paths, prob = fc.predict(np.cumsum(np.full((3, 11, 2), 0.1), axis=1))
    assert paths.shape == (3, 2, 25, 2) and np.allclose(prob.sum(1), 1.0)
    assert (tmp_path / "metrics.json").exists()


def test_the_committed_forecast_beats_keeping_the_velocity_on_a_fresh_crowd():
    """On a seed it never saw, its closest likely path ends nearer the truth than constant velocity."""
    from models.forecast.train import samples, walk

    fc = Forecaster.load(COMMITTED)
    hist, fut = samples(walk("campus", 77, 1500), fc.length, fc.h, fc.dt)
    paths, prob = fc.predict(hist)
    end = np.where(prob >= fc.min_prob, np.linalg.norm(paths[:, :, -1] - fut[:, None, -1], axis=-1), np.inf).min(1)
    cv = np.linalg.norm(hist[:, -1] + (hist[:, -1] - hist[:, -2]) * fc.h - fut[:, -1], axis=-1)
    assert len(hist) > 1000
    assert (end > 0.5).mean() < 0.8 * (cv > 0.5).mean()  # fewer misses of half a metre at 2.5 s
    assert np.median(end) < np.median(cv)
