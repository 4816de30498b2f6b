"""The experiments of ``escort-paper``, in the order of the paper (and of results.json)."""

from __future__ import annotations

from .exp_density import Density, PayloadDRL, PayloadSF
from .exp_policies import LossGain, NoCordon, ValueMap
from .exp_robustness import Fluctuation, Sigma, Transform
from .experiment import Experiment

EXPERIMENTS: dict[str, Experiment] = {e.name: e for e in (
    Density(), PayloadDRL(), PayloadSF(), Fluctuation(), Transform(), NoCordon(), LossGain(), ValueMap(), Sigma())}
