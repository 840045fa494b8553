"""recognise() takes what it scores beside the recogniser one way: a Scoring, checked once when
built; its fields are not keywords of recognise() (no model needed to see either)."""

import dataclasses

import numpy as np
import pytest

from cernet_cli.data.dataset import Dataset
from cernet_cli.experiments.recognise import Scoring, Trials, recognise


def test_the_keyword_form_of_recognise_is_gone():
    trials = Trials(np.zeros((1, 5, 3)), ["a"], "test")
    for keyword in ("truth", "dtw", "templates", "commit_at"):
        with pytest.raises(TypeError, match=keyword):
            recognise(object(), trials, None, **{keyword: None})
    with pytest.raises(TypeError, match="Scoring"):
        recognise(object(), trials, None, {"dtw": False})


def test_a_scoring_is_checked_once_when_built():
    ok = Scoring(truth=Dataset(np.zeros((1, 5, 3)), ["a"]), dtw=False, commit_at=0.9)
    assert ok.commit_at == 0.9 and ok.dtw is False
    for bad, field in ((dict(commit_at=0), "commit_at"), (dict(commit_at=1.5), "commit_at"), (dict(dtw="no"), "dtw")):
        with pytest.raises(ValueError, match=field):
            Scoring(**bad)
    for field in ("truth", "templates"):
        with pytest.raises(ValueError, match=field):
            Scoring(**{field: "builtin"})  # a Dataset, not a source: data.truth.truth_for reads one
    with pytest.raises(dataclasses.FrozenInstanceError):
        ok.dtw = True
