"""An advantage-decomposed critic for DDPG/TD3/IRP (an option; not in the paper).

``AdvantagePolicy`` is SB3's ``TD3Policy`` whose critic ``i`` is

    Q_i(s, a) = V_i(s) + c * (A_i(s, a) - A_i(s, a_0)),      a_0 = 0 (the centre of the action box)

with ``V_i`` and ``A_i`` two MLPs of ``net_arch`` and ``c`` the ``advantage_scale``. The difference
``A_i(s, a) - A_i(s, a_0)`` is zero at ``a_0`` for every state, so the state-to-state spread of the
values is carried by ``V_i`` alone and ``A_i`` fits only what depends on the action. This is Baird's
advantage updating in the form of Tallec, Blier and Ollivier ("Making deep Q-learning methods robust to
time discretization", ICML 2019), who take ``c = dt`` so that ``A`` stays of order one when the action
acts for a short ``dt``; they subtract ``A(s, pi(s))`` instead of ``A(s, a_0)``, which needs the actor
inside the critic (the gradient ``dQ/da`` is the same either way, the subtracted term does not depend
on ``a``).

Why here: with re-planning every 0.1 s the IRP critic's dependence on the action is 20x smaller than
its spread over states (``docs/algorithm.md``, "Learning check", 5), so a single MLP's fitting error
swamps ``dQ/da``. The interface is ``ContinuousCritic``'s (``forward`` returns one ``[B, 1]`` per critic,
``q1_forward``), so the targets, the actor update and the diagnostics are unchanged.
"""

from __future__ import annotations

from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, create_mlp
from stable_baselines3.td3.policies import TD3Policy
from torch import nn


class AdvantageCritic(ContinuousCritic):
    """``n_critics`` pairs ``(V_i, A_i)``; ``Q_i(s, a) = V_i(s) + c (A_i(s, a) - A_i(s, 0))``.

    :param advantage_scale: ``c`` (> 0); ``dt`` of the policy step is the choice of Tallec et al.
    The other parameters are ``ContinuousCritic``'s.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        n_critics: int = 2,
        share_features_extractor: bool = True,
        advantage_scale: float = 1.0,
    ):
        # the parent builds q_networks of the Q(s, a) shape; we replace them by (V, A) pairs
        super().__init__(
            observation_space,
            action_space,
            net_arch,
            features_extractor,
            features_dim,
            activation_fn=activation_fn,
            normalize_images=normalize_images,
            n_critics=0,
            share_features_extractor=share_features_extractor,
        )
        scale = float(advantage_scale)
        if not scale > 0 or scale != scale or scale == float("inf"):
            raise ValueError(f"advantage_scale must be a finite number > 0, got {advantage_scale!r}")
        self.advantage_scale = scale
        self.n_critics = n_critics
        action_dim = get_action_dim(self.action_space)
        self.v_networks: list[nn.Module] = []
        self.a_networks: list[nn.Module] = []
        for idx in range(n_critics):
            v_net = nn.Sequential(*create_mlp(features_dim, 1, net_arch, activation_fn))
            a_net = nn.Sequential(*create_mlp(features_dim + action_dim, 1, net_arch, activation_fn))
            self.add_module(f"vf{idx}", v_net)
            self.add_module(f"af{idx}", a_net)
            self.v_networks.append(v_net)
            self.a_networks.append(a_net)

    def _q(self, idx: int, features: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """``V(s) + c (A(s, a) - A(s, 0))`` for critic ``idx``, ``[B, 1]``; ``A`` runs once on ``2B`` rows."""
        both = th.cat(
            [th.cat([features, actions], dim=1), th.cat([features, th.zeros_like(actions)], dim=1)],
            dim=0,
        )
        adv = self.a_networks[idx](both)
        n = features.shape[0]
        return self.v_networks[idx](features) + self.advantage_scale * (adv[:n] - adv[n:])

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        with th.set_grad_enabled(not self.share_features_extractor):
            features = self.extract_features(obs, self.features_extractor)
        return tuple(self._q(i, features, actions) for i in range(self.n_critics))

    def q1_forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        with th.no_grad():
            features = self.extract_features(obs, self.features_extractor)
        return self._q(0, features, actions)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(advantage_scale=self.advantage_scale)
        return data


class AdvantagePolicy(TD3Policy):
    """``TD3Policy`` with :class:`AdvantageCritic` critics (``policy="AdvantagePolicy"`` in ``IRP``).

    :param advantage_scale: ``c`` of :class:`AdvantageCritic` (default 1.0)
    The other parameters are ``TD3Policy``'s.
    """

    def __init__(self, *args: Any, advantage_scale: float = 1.0, **kwargs: Any):
        self.advantage_scale = float(advantage_scale)
        super().__init__(*args, **kwargs)

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> AdvantageCritic:
        critic_kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        return AdvantageCritic(**critic_kwargs, advantage_scale=self.advantage_scale).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(advantage_scale=self.advantage_scale)
        return data
