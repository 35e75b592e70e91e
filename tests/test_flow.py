"""The CNF objectives against analytic answers: linear fields, the change of variables, an oracle field."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from tinode.flow import draw_probe, fm_loss, log_prob, ml_loss, sample, sample_times
from tinode.network import Dynamics, NetworkConfig
from tinode.integrators import odeint


class LinearField(nn.Module):
    """h(z, c, t) = A z: the flow is z(t) = expm(A t) z(0) and div h = tr(A)."""

    def __init__(self, A: torch.Tensor):
        super().__init__()
        self.A = nn.Parameter(A.clone())

    def condition(self, cond):
        return None

    def dynamics(self, t, z, conditioned):
        return z @ self.A.T

    def forward(self, t, z, cond):
        return self.dynamics(t, z, None)


def log_normal(z: torch.Tensor) -> torch.Tensor:
    return -0.5 * z.square().sum(1) - 0.5 * z.shape[1] * math.log(2 * math.pi)


def analytic_log_prob(A: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """log p(q) for z ~ N(0, I) pushed through q = expm(A) z: log N(expm(-A) q) - tr(A)."""
    z0 = q @ torch.linalg.matrix_exp(-A).T
    return log_normal(z0) - torch.trace(A)


@pytest.fixture
def gen():
    return torch.Generator().manual_seed(7)


def test_linear_field_log_prob_matches_analytic(gen):
    A = 0.6 * torch.randn(4, 4, generator=gen, dtype=torch.float64)
    q = torch.randn(50, 4, generator=gen, dtype=torch.float64)
    cond = torch.zeros(50, 1, dtype=torch.float64)
    net = LinearField(A)
    want = analytic_log_prob(A, q)
    err = {n: float((log_prob(net, q, cond, steps=n, method="rk4", trace="exact") - want).abs().max().detach())
           for n in (32, 64)}
    assert err[64] < 2e-7
    assert 10 < err[32] / err[64] < 24  # fourth order: halving the step divides the error by ~16
    # A diagonal A makes a Rademacher probe exact (eᵢ² = 1, no cross terms).
    D = torch.diag(torch.tensor([0.3, -0.7, 1.1, 0.2], dtype=torch.float64))
    hutch = log_prob(LinearField(D), q, cond, steps=64, trace="hutchinson", generator=gen).detach()
    exact_d = log_prob(LinearField(D), q, cond, steps=64, trace="exact").detach()
    assert torch.allclose(hutch, exact_d, atol=1e-12, rtol=0)
    assert torch.allclose(hutch, analytic_log_prob(D, q), atol=2e-7, rtol=0)
    # Too few Euler steps must not match: the test can tell a wrong integration.
    coarse = log_prob(net, q, cond, steps=2, method="euler", trace="exact").detach()
    assert (coarse - want).abs().max() > 1e-2


@pytest.mark.parametrize("probe", ["rademacher", "gaussian"])
def test_hutchinson_averages_to_exact_trace(gen, probe):
    """On a real (nonlinear) Dynamics the probe-averaged log p equals the exact-trace one."""
    torch.manual_seed(3)
    net = Dynamics(NetworkConfig(dof=3, cond_dim=9, width=32, depth=2, activation="tanh")).double()
    q = torch.rand(4, 3, generator=gen, dtype=torch.float64) * 2 - 1
    cond = torch.randn(4, 9, generator=gen, dtype=torch.float64)
    reps = 4000
    with torch.no_grad():
        exact = log_prob(net, q, cond, steps=4, trace="exact").detach()
        est = log_prob(net, q.repeat(reps, 1), cond.repeat(reps, 1), steps=4, trace="hutchinson",
                       generator=gen, probe=probe).detach().view(reps, 4)
    mean, sem = est.mean(0), est.std(0) / math.sqrt(reps)
    assert est.std(0).min() > 1e-4  # the estimate really is random per probe
    assert torch.all((mean - exact).abs() < 5 * sem + 1e-9), (mean, exact, sem)


def test_exact_log_prob_matches_change_of_variables(gen):
    """log p(q) = log N(z0) + log|det dz0/dq| with z0 the backward flow of q (independent route)."""
    torch.manual_seed(5)
    net = Dynamics(NetworkConfig(dof=3, cond_dim=9, width=24, depth=2, activation="silu")).double()
    q = torch.rand(3, 3, generator=gen, dtype=torch.float64) * 2 - 1
    cond = torch.randn(3, 9, generator=gen, dtype=torch.float64)
    got = log_prob(net, q, cond, steps=64, trace="exact").detach()
    for i in range(3):
        c = cond[i:i + 1]
        conditioned = net.condition(c)

        def backward_flow(x):
            return odeint(lambda t, z: net.dynamics(t, z, conditioned), x[None], 1.0, 0.0, 64, "rk4")[0]

        jac = torch.autograd.functional.jacobian(backward_flow, q[i])
        want = log_normal(backward_flow(q[i])[None])[0] + torch.linalg.slogdet(jac)[1]
        assert abs(float((got[i] - want).detach())) < 1e-7


def test_log_prob_is_differentiable_and_ml_loss_is_its_negative_mean(gen):
    torch.manual_seed(1)
    net = Dynamics(NetworkConfig(dof=3, cond_dim=9, width=16, depth=2))
    q = torch.rand(8, 3, generator=gen) * 2 - 1
    cond = torch.randn(8, 9, generator=gen)
    g1, g2 = torch.Generator().manual_seed(4), torch.Generator().manual_seed(4)
    loss = ml_loss(net, q, cond, steps=2, generator=g1)
    assert torch.allclose(loss, -log_prob(net, q, cond, steps=2, generator=g2).mean())
    loss.backward()
    grads = [p.grad for p in net.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert sum(float(g.abs().sum()) for g in grads) > 0


class OracleField(nn.Module):
    """Knows the single answer q* = cond: h = (q* - z) / (1 - t) + b, the FM target plus an offset b."""

    def __init__(self, offset: torch.Tensor):
        super().__init__()
        self.offset = offset

    def forward(self, t, z, cond):
        return (cond - z) / (1 - t) + self.offset


def test_fm_loss_of_the_oracle_field_is_its_offset_squared(gen):
    """With one answer per condition the FM target (q - z) equals (q - z_t)/(1 - t) for every draw,
    so the oracle's loss is exactly |b|² (0 at the minimum), whatever z and t were drawn."""
    q = torch.rand(256, 5, generator=gen, dtype=torch.float64) * 2 - 1
    for b in (torch.zeros(5, dtype=torch.float64), torch.tensor([0.1, -0.2, 0.3, 0.0, 0.5], dtype=torch.float64)):
        for ts in ("uniform", "logit-normal"):
            loss = fm_loss(OracleField(b), q, q, generator=gen, time_sampling=ts)
            assert abs(float(loss) - float(b.square().sum())) < 1e-9
    # A field that ignores the condition cannot reach 0.
    wrong = fm_loss(OracleField(torch.zeros(5, dtype=torch.float64)), q, q.flip(0), generator=gen)
    assert float(wrong) > 0.5


def test_fm_loss_with_paired_latents_follows_their_coupling(gen):
    """Latents given with q (a distillation's pairs) start each path: a field that knows the coupling
    q = 2 z + 0.1 has no loss with them, and some with latents drawn independently of q."""
    z = torch.randn(256, 3, generator=gen, dtype=torch.float64)
    q = 2 * z + 0.1

    def field(t, zt, cond):  # the velocity q - z = z + 0.1 at z_t = (1 + t) z + 0.1 t
        return (zt - 0.1 * t) / (1 + t) + 0.1

    assert float(fm_loss(field, q, q, generator=gen, z=z)) < 1e-20
    assert float(fm_loss(field, q, q, generator=gen)) > 0.5


def test_fm_loss_gradient_matches_finite_differences(gen):
    torch.manual_seed(2)
    net = Dynamics(NetworkConfig(dof=3, cond_dim=9, width=8, depth=1)).double()
    q = torch.rand(16, 3, generator=gen, dtype=torch.float64) * 2 - 1
    cond = torch.randn(16, 9, generator=gen, dtype=torch.float64)

    def loss():
        return fm_loss(net, q, cond, generator=torch.Generator().manual_seed(11))

    loss().backward()
    w = net.layers[0].linear.weight
    analytic = w.grad[0, 1].item()
    h = 1e-6
    with torch.no_grad():
        w[0, 1] += h
        up = loss().item()
        w[0, 1] -= 2 * h
        down = loss().item()
        w[0, 1] += h
    assert abs(analytic - (up - down) / (2 * h)) < 1e-6 * max(1.0, abs(analytic))


def test_time_sampling_and_probes(gen):
    like = torch.zeros(20000, 3)
    t = sample_times(20000, like, "uniform", gen)
    assert t.shape == (20000, 1) and 0 <= t.min() and t.max() < 1 and abs(float(t.mean()) - 0.5) < 0.01
    t = sample_times(20000, like, "logit-normal", gen)
    u = torch.logit(t)
    assert abs(float(u.mean())) < 0.03 and abs(float(u.std()) - 1) < 0.03
    e = draw_probe(like, "rademacher", gen)
    assert set(e.unique().tolist()) == {-1.0, 1.0}
    e = draw_probe(like, "gaussian", gen)
    assert abs(float(e.var()) - 1) < 0.03
    with pytest.raises(ValueError):
        sample_times(3, like, "beta", gen)


def test_sample_integrates_the_linear_field(gen):
    A = 0.5 * torch.randn(3, 3, generator=gen, dtype=torch.float64)
    z0 = torch.randn(10, 3, generator=gen, dtype=torch.float64)
    got = sample(LinearField(A), torch.zeros(10, 1, dtype=torch.float64), z0, steps=32)
    assert torch.allclose(got, z0 @ torch.linalg.matrix_exp(A).T, atol=1e-10)
