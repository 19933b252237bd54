"""Link models: seeded, reproducible, and losing what their models say."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from dectrig_net.links import Link, ge_stationary_loss
from dectrig_net.scenario import Jitter, LinkSpec, Loss


def test_same_seed_same_decisions_and_independent_streams() -> None:
    spec = LinkSpec(
        latency=0.002, jitter=Jitter("uniform", 0.0, 0.001), loss=Loss("bernoulli", 0.2)
    )
    l1, l2, l3 = Link("x", spec, 7), Link("x", spec, 7), Link("y", spec, 7)
    d1 = [l1.transmit(i * 0.01) for i in range(500)]
    d2 = [l2.transmit(i * 0.01) for i in range(500)]
    d3 = [l3.transmit(i * 0.01) for i in range(500)]
    assert d1 == d2 and d1 != d3


def test_fifo_and_latency_bounds() -> None:
    spec = LinkSpec(latency=0.002, jitter=Jitter("normal", 0.0, 0.003, mean=0.001, std=0.001))
    link = Link("j", spec, 1)
    ds = [link.transmit(i * 1e-4) for i in range(2000)]
    assert all(b >= a for a, b in itertools.pairwise(ds))  # never reordered
    lat = np.array(ds) - np.arange(2000) * 1e-4
    assert lat.min() >= 0.002 - 1e-12


@pytest.mark.parametrize(
    "loss",
    [
        Loss("bernoulli", p=0.05),
        Loss("gilbert-elliott", p_gb=0.02, p_bg=0.25, loss_good=0.01, loss_bad=0.7),
    ],
)
def test_drop_rate_matches_model_within_3_sigma(loss: Loss) -> None:
    n = 200_000
    link = Link("l", LinkSpec(loss=loss), 3)
    dropped = sum(link.transmit(0.0) is None for _ in range(n))
    p = ge_stationary_loss(loss)
    if loss.model == "bernoulli":
        sigma = math.sqrt(p * (1 - p) / n)
    else:  # correlated losses: inflate by the burst factor of the chain
        rho = 1 - loss.p_gb - loss.p_bg
        sigma = math.sqrt(p * (1 - p) / n * (1 + rho) / (1 - rho)) * 1.5
    assert abs(dropped / n - p) <= 3 * sigma
    assert link.stats.dropped == dropped and link.stats.sent == n
