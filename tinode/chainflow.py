"""The factorized conditional CNF: one network per factor (see :mod:`tinode.factors`), trained and sampled together.

    flow = ChainFlow(factors, configs)          # torch module, one Dynamics per factor
    inputs = FlowInputs(robot, space, factors)  # joints and poses -> what the networks see
    sampler = ChainSampler(robot, space, flow)  # latents -> joints, factor by factor

Training is teacher-forced: every factor sees the conditions of the true
joints (a wrist's frame placed by FK of the true upstream joints), so the
loss is the sum of independent per-factor losses and the log-likelihood the
sum of the factors' log-likelihoods. Sampling runs the factors stage by stage
(:func:`tinode.factors.stages`): the first factor, one batched FK of the next
stage's frame links, that stage's factors, and so on.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from . import factors as _factors
from . import flow as _flow
from .kernels import fk as _fk
from .arrays import namespace
from .kernels.runtime import gpu_layout, is_tensor, kept
from .integration import per_factor
from .integrators import odeint
from .network import Dynamics, NetworkConfig
from .sampler import Sampler


# numpy batches of at most this many samples get their frames by a held FK launch (one per
# batch size, runtime.kept): a small solve's launch context costs more than its FK.
HELD_BELOW = 256


class ChainFlow(nn.Module):
    """One Dynamics network per factor.

    Args:
        factors: the split (:func:`tinode.factors.split`), upstream first.
        configs: one NetworkConfig per factor, its dof and cond_dim matching the factor.
    """

    def __init__(self, factors: tuple, configs: list[NetworkConfig]):
        super().__init__()
        if len(factors) != len(configs):
            raise ValueError(f"{len(factors)} factors but {len(configs)} network configs")
        self.factors = tuple(factors)
        self.configs = list(configs)
        self.nets = nn.ModuleList(Dynamics(c) for c in configs)

    @property
    def dof(self) -> int:
        return sum(f.dof for f in self.factors)

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def _parts(self, qn: torch.Tensor):
        return [qn[:, list(f.joints)] for f in self.factors]

    def _terms(self, qn: torch.Tensor, conds: list, only, z: torch.Tensor | None = None):
        """(network, joints, condition, paired latents or None) of each factor in ``only`` (default: all)."""
        zs = [None] * len(self.factors) if z is None else self._parts(z)
        return [(self.nets[k], x, conds[k], zs[k]) for k, x in enumerate(self._parts(qn)) if only is None or k in only]

    def fm_loss(self, qn: torch.Tensor, conds: list, generator=None, time_sampling: str = "uniform", only=None,
                z: torch.Tensor | None = None):
        """Sum of the factors' flow-matching losses: qn (N, dof) normalized joints, conds per factor (N, cond_dim);
        ``only``: the factor indices to include (default: all); ``z``: (N, dof) latents paired with qn,
        joint order, as :meth:`ChainSampler.sample` takes them (default: drawn independently)."""
        return sum(_flow.fm_loss(net, x, c, generator, time_sampling, zk)
                   for net, x, c, zk in self._terms(qn, conds, only, z))

    def log_prob(self, qn: torch.Tensor, conds: list, only=None, **kw) -> torch.Tensor:
        """(N,) log p(q | target) in normalized joint space: the sum of the factors' (see :func:`tinode.flow.log_prob`),
        or of the ``only`` ones'."""
        return sum(_flow.log_prob(net, x, c, **kw) for net, x, c, _ in self._terms(qn, conds, only))

    def ml_loss(self, qn: torch.Tensor, conds: list, only=None, **kw):
        """-mean log p(q | target): the factors' (or the ``only`` ones') maximum-likelihood losses summed."""
        return -self.log_prob(qn, conds, only, **kw).mean()


def configs_for(robot, factors: tuple, width: int, depth: int, activation: str) -> list[NetworkConfig]:
    """A NetworkConfig per factor, all of one width, depth and activation."""
    return [NetworkConfig(dof=f.dof, cond_dim=f.cond_dim(robot.n_ee), width=width, depth=depth,
                          activation=activation) for f in factors]


class FlowInputs:
    """Joints and their poses -> the networks' inputs: normalized folded joints and each factor's condition.

    Args:
        robot: the Robot; space: its FlowSpace; factors: the split.
        frame_noise: std, in normalized joint units (a fraction of each joint's
            half range), of the noise added to the joints that place the framed
            factors' links in training. Teacher forcing shows a factor only
            frames its own target is exactly reachable from; at sampling the
            upstream sample is off by the flow's error, so a factor that sees
            the relative position would be asked about poses it never saw.
            Noisy frames teach it to do its best from where upstream left it.
        wrist_shift: std [m] of a random translation, in training, of the frame
            each pose-conditioned wrist sees its target from. Its joints still
            turn the target's rotation exactly (the frame keeps its rotation),
            so it learns to take the position only as far as the upstream's
            error lets it be trusted: enough to pick the branch an offset wrist
            needs (docs/training.md, "The wrist branches"), without being asked
            at sampling about a relative position it never saw.
    """

    def __init__(self, robot, space, factors: tuple, frame_noise: float = 0.0, wrist_shift: float = 0.0):
        self.robot, self.space, self.factors = robot, space, tuple(factors)
        self.frame_noise, self.wrist_shift = float(frame_noise), float(wrist_shift)
        self.frames_chain = _factors.frames_chain(robot.chain, self.factors)
        self.offsets = _factors.wrist_offsets(robot) if any(f.wrist_point for f in self.factors) else None
        rows = {id(f): r for r, f in enumerate(_factors.framed(self.factors))}
        # Frame rows of the wrists that see the target's position: the ones a shift moves.
        self.shifted = [rows[id(self.factors[k])] for k in _factors.wrists(robot.chain, self.factors)
                        if not self.factors[k].rotation_only and id(self.factors[k]) in rows]
        self._held: dict = {}    # batch size -> HeldForward of the frames, for small numpy batches

    def frames(self, q):
        """(N, n_framed, 7) FK poses of the framed factors' links for (N, dof) joints (None: no such factor).

        A tensor's frames are computed on its device and come back as a tensor there.
        """
        if self.frames_chain is None:
            return None
        if is_tensor(q):
            return _fk.forward(self.frames_chain, q.double())[0]
        if len(q) > HELD_BELOW or gpu_layout():
            return _fk.forward(self.frames_chain, np.ascontiguousarray(q, dtype=np.float64))[0]
        held = kept(self._held, len(q), lambda: _fk.HeldForward(self.frames_chain, len(q)))
        return held(q).copy()

    def __call__(self, q: np.ndarray, poses: np.ndarray, rng: np.random.Generator | None = None
                 ) -> tuple[np.ndarray, list[np.ndarray]]:
        """(N, dof) joints [rad, m] and (N, n_ee, 7) their poses -> float32 (N, dof) and per-factor conditions.

        ``rng`` draws the frame noise (none without it, or with ``frame_noise`` 0).
        """
        qn = self.space.normalize(q)
        placed = q
        if rng is not None and self.frame_noise > 0 and self.frames_chain is not None:
            placed = self.space.denormalize(qn + self.frame_noise * rng.standard_normal(qn.shape))
        frames = self.frames(placed)
        if rng is not None and self.wrist_shift > 0 and self.shifted:
            frames[:, self.shifted, :3] += self.wrist_shift * rng.standard_normal((len(q), len(self.shifted), 3))
        conds = _factors.conditions(self.factors, poses, frames, offsets=self.offsets)
        return qn.astype(np.float32), [conds[k].astype(np.float32) for k in range(len(self.factors))]


class ChainSampler:
    """Latents -> joints through every factor, one integrator backend for all (see :class:`tinode.sampler.Sampler`).

    Args:
        robot, space: the Robot and its FlowSpace.
        flow: the ChainFlow (its weights are copied for the Taichi backends).
        backend, matmul: as for :class:`tinode.sampler.Sampler`.
        device: the torch device the Taichi backends' tensors live on, that of the
            kernels (default the CPU); the torch backend runs the live networks
            wherever they are (validation during training, on the training device).
    """

    def __init__(self, robot, space, flow: ChainFlow, backend: str = "auto", matmul: str = "auto", device=None):
        self.robot, self.space, self.flow = robot, space, flow
        self.inputs = FlowInputs(robot, space, flow.factors)
        self.stages = _factors.stages(robot.chain, flow.factors)
        if backend == "torch":
            self.samplers = None
            self.device = next(flow.parameters()).device
        else:
            self.device = torch.device(device) if device is not None else torch.device("cpu")
            self.samplers = [Sampler(net, backend=backend, matmul=matmul, device=self.device) for net in flow.nets]

    @property
    def matmul(self) -> str:
        return "float32" if self.samplers is None else self.samplers[0].matmul

    def choose(self, n: int) -> str:
        """The backend the upstream factor uses for ``n`` samples."""
        return "torch" if self.samplers is None else self.samplers[0].choose(n)

    def _integrate(self, i: int, cond, z, steps: int, method: str, repeats=None):
        """Factor i's (M, d) normalized joints, float64, for conditions and latents on the device (tensors)
        or, where :meth:`numpy_ready`, numpy arrays."""
        if not is_tensor(z):
            counts = np.broadcast_to(np.asarray(1 if repeats is None else repeats), (len(cond),))
            rows = np.repeat(np.arange(len(cond), dtype=np.int32), counts)
            return self.samplers[i].sample_numpy(np.ascontiguousarray(cond, dtype=np.float32), z, steps, method,
                                                 rows).astype(np.float64)
        cond, z = cond.to(torch.float32).contiguous(), z.contiguous()
        with torch.inference_mode():
            if self.samplers is not None:
                return self.samplers[i].sample(cond, z, steps, method, repeats).double()
            if repeats is not None:
                cond = torch.repeat_interleave(cond, torch.as_tensor(repeats, device=cond.device), 0, output_size=len(z))
            return _flow.sample(self.flow.nets[i], cond, z, steps, method).double()

    def latents(self, q: np.ndarray, targets: np.ndarray, steps=8, method="rk4") -> np.ndarray:
        """The inverse of :meth:`sample`: latents that the flow carries to ``q`` for ``targets``.

        Each factor integrates back from t = 1 to 0 (the torch integrator),
        conditioned as in training on the frames ``q`` itself gives. Sampled
        with the same integrator, these latents land on ``q`` up to the
        integration error; a path whose candidate shares such a latent starts
        where the robot is.

        Args:
            q: (M, dof) joints [rad, m]; targets: (M, n_ee, 7) poses.
            steps, method: as for :meth:`sample`.
        Returns:
            (M, dof) float32 latents, on the scale :meth:`sample` takes them.
        """
        qn, conds = self.inputs(np.asarray(q, dtype=np.float64), targets)
        z = np.empty_like(qn)
        with torch.inference_mode():
            for f, net, c, n, m in zip(self.flow.factors, self.flow.nets, conds, per_factor(steps, len(conds)),
                                       per_factor(method, len(conds))):
                cols = list(f.joints)
                device = next(net.parameters()).device
                conditioned = net.condition(torch.from_numpy(c).to(device))
                x1 = torch.from_numpy(np.ascontiguousarray(qn[:, cols])).to(device)
                z[:, cols] = odeint(lambda t, x: net.dynamics(t, x, conditioned), x1, 1.0, 0.0, n,
                                    m).cpu().numpy()
        return z

    def sample(self, targets, z, steps=4, method="rk4", repeats=None, held: dict | None = None):
        """Joints for latents.

        Args:
            targets: (k, n_ee, 7) target poses; one per latent, or shared as ``repeats`` says.
            z: (M, dof) float32 latents (already scaled by the latent std), joint order.
            steps, method: the fixed-step integrator ('euler', 'midpoint', 'rk4' and a count),
                each one value for every factor or a sequence of one per factor (:func:`tinode.integration.per_factor`).
            repeats: None (k = M), an int n (each target serves n consecutive latents) or a
                (k,) array of counts.
            held: {joint index: value [rad, m]}: joints set to these values, before the
                later stages see them, so the factors below a held joint are conditioned
                on the frames it gives (a locked waist: the arms reach from where it is).
        Returns:
            (M, dof) float64 joints [rad, m] within the flow limits (so within the robot's),
            held joints at their values. Tensors in, tensors out, on the sampler's device,
            nothing crossing to the host between the factors; numpy in, numpy out, and a small
            CPU batch that every factor integrates with the fused kernel runs on numpy arrays
            throughout, without a torch operation.
        """
        factors = self.flow.factors
        steps, method = per_factor(steps, len(factors)), per_factor(method, len(factors))
        if not is_tensor(z) and not self.numpy_ready(len(z)):
            dev = self.device
            counts = repeats if repeats is None or np.isscalar(repeats) else torch.as_tensor(
                np.asarray(repeats, dtype=np.int64), device=dev)
            return self.sample(torch.as_tensor(np.asarray(targets, dtype=np.float64), device=dev),
                               torch.as_tensor(np.ascontiguousarray(z, dtype=np.float32), device=dev),
                               steps, method, counts, held).cpu().numpy()
        if is_tensor(z):
            targets, z = targets.to(torch.float64), z.to(torch.float32).contiguous()
        else:
            targets, z = np.asarray(targets, dtype=np.float64), np.ascontiguousarray(z, dtype=np.float32)
        xp = namespace(z)
        x = xp.zeros(z.shape, dtype=xp.float64, device=z.device)
        held = held or {}
        cols_held = list(held)

        def hold(x):
            if held:
                x[:, cols_held] = _like(x, self.space.normalize(np.array(
                    [[held.get(j, 0.0) for j in range(x.shape[1])]]))[0, cols_held])

        per_sample = None
        for stage in self.stages:
            if stage == [0] and factors[0].ee is None:
                # Conditioned on the targets alone: a shared target's conditioning is computed once.
                cols = _columns(factors[0])
                cond = _factors.base_features(factors[0], targets, self.inputs.offsets)
                x[:, cols] = self._integrate(0, cond, z[:, cols], steps[0], method[0], repeats)
                hold(x)
                continue
            if per_sample is None:
                per_sample = targets if repeats is None else _repeat(targets, repeats, len(z))
            conds = _factors.conditions(factors, per_sample, self.inputs.frames(self.space.denormalize(x)), only=stage,
                                        offsets=self.inputs.offsets)
            for i in stage:
                cols = _columns(factors[i])
                x[:, cols] = self._integrate(i, conds[i], z[:, cols], steps[i], method[i])
            hold(x)
        q = self.space.denormalize(x)
        if held:
            q[:, cols_held] = _like(q, np.array([held[j] for j in cols_held]))
        return q

    def numpy_ready(self, n: int) -> bool:
        """Whether ``n`` numpy latents are integrated on numpy arrays, every factor by the fused kernel
        on the CPU (:meth:`tinode.sampler.Sampler.sample_numpy`)."""
        return self.samplers is not None and all(s.numpy_ready(n) for s in self.samplers)


def _like(x, values: np.ndarray):
    """numpy ``values`` where ``x`` lives: themselves beside numpy, a tensor on ``x``'s device (in its dtype)."""
    return torch.as_tensor(values, dtype=x.dtype, device=x.device) if is_tensor(x) else values


def _repeat(x, repeats, total: int):
    """Rows of ``x`` repeated ``repeats`` times each (an int or a (k,) array of counts), ``total`` in all."""
    if is_tensor(x):
        return torch.repeat_interleave(x, torch.as_tensor(repeats, device=x.device), 0, output_size=total)
    return np.repeat(x, repeats, axis=0)


def _columns(factor) -> slice | list:
    """A factor's joint columns: a slice when they are consecutive (a view, not a gather), else their list."""
    j = factor.joints
    return slice(j[0], j[-1] + 1) if list(j) == list(range(j[0], j[-1] + 1)) else list(j)
