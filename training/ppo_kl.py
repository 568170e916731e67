"""PPO with RLlib's adaptive KL penalty and value-loss clipping, as a small SB3 subclass.

The study trained with RLlib's PPO (2021 defaults for what it did not state). SB3's PPO has
no KL penalty, normalises advantages per minibatch and clips values differently, so
:class:`KLPenaltyPPO` replaces ``train()`` with RLlib's loss::

    loss = -mean(min(A r, A clip(r, 1 - eps, 1 + eps)))
           + kl_coeff * mean(KL(pi_old || pi))
           + vf_coef * mean(max((V - R)^2, (V_old + clip(V - V_old, +-vf_clip) - R)^2))
           - ent_coef * mean(H(pi))

with advantages standardised over the whole train batch, and after every iteration::

    kl > 2 kl_target   -> kl_coeff *= 1.5
    kl < kl_target / 2 -> kl_coeff *= 0.5

where ``kl`` is the mean exact categorical KL between the policy before the iteration and
after each minibatch step of the last epoch. Minibatches are drawn straight from
pre-flattened tensors (no per-minibatch buffer copies).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.utils import explained_variance


class KLPenaltyPPO(PPO):
    def __init__(self, *args: Any, kl_coeff: float = 0.2, kl_target: float = 0.01,
                 vf_clip: float | None = 10.0, **kwargs: Any) -> None:
        self.kl_coeff = float(kl_coeff)
        self.kl_target = float(kl_target)
        self.vf_clip = vf_clip
        super().__init__(*args, **kwargs)

    def _heads(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Action logits (B, A) and values (B,) for a batch of observations."""
        p = self.policy
        features = p.extract_features(obs, p.pi_features_extractor)
        if p.share_features_extractor:
            latent_pi, latent_vf = p.mlp_extractor(features)
        else:
            pi_f, vf_f = features
            latent_pi, latent_vf = p.mlp_extractor.forward_actor(pi_f), p.mlp_extractor.forward_critic(vf_f)
        return p.action_net(latent_pi), p.value_net(latent_vf).flatten()

    def train(self) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        clip = float(self.clip_range(self._current_progress_remaining))
        full = next(self.rollout_buffer.get(batch_size=None))
        obs, actions = full.observations, full.actions.long().flatten()
        old_logp_a, old_v, returns = full.old_log_prob, full.old_values, full.returns
        adv = full.advantages
        if self.normalize_advantage and adv.numel() > 1:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        with th.no_grad():
            old_logits, _ = self._heads(obs)
            old_logp_all = th.log_softmax(old_logits, dim=-1)
            old_p_all = old_logp_all.exp()
        n = obs.shape[0]
        bs = self.batch_size or n
        stats: dict[str, list[float]] = {"pg": [], "vf": [], "kl": [], "ent": [], "clipfrac": []}
        for epoch in range(self.n_epochs):
            perm = th.randperm(n)
            last_epoch = epoch == self.n_epochs - 1
            for start in range(0, n, bs):
                idx = perm[start:start + bs]
                logits, values = self._heads(obs[idx])
                logp_all = th.log_softmax(logits, dim=-1)
                logp = logp_all.gather(1, actions[idx, None]).squeeze(1)
                ratio = th.exp(logp - old_logp_a[idx])
                a = adv[idx]
                surrogate = th.min(a * ratio, a * th.clamp(ratio, 1 - clip, 1 + clip))
                kl = (old_p_all[idx] * (old_logp_all[idx] - logp_all)).sum(-1)
                entropy = -(logp_all.exp() * logp_all).sum(-1)
                vf1 = (values - returns[idx]) ** 2
                if self.vf_clip is not None:
                    v_clipped = old_v[idx] + th.clamp(values - old_v[idx], -self.vf_clip, self.vf_clip)
                    vf = th.max(vf1, (v_clipped - returns[idx]) ** 2)
                else:
                    vf = vf1
                loss = (-surrogate.mean() + self.kl_coeff * kl.mean()
                        + self.vf_coef * vf.mean() - self.ent_coef * entropy.mean())
                self.policy.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if self.max_grad_norm is not None and np.isfinite(self.max_grad_norm):
                    th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()
                if last_epoch:
                    stats["pg"].append(float(-surrogate.mean().detach()))
                    stats["vf"].append(float(vf.mean().detach()))
                    stats["kl"].append(float(kl.mean().detach()))
                    stats["ent"].append(float(entropy.mean().detach()))
                    stats["clipfrac"].append(float(((ratio - 1).abs() > clip).float().mean()))
            self._n_updates += 1
        mean_kl = float(np.mean(stats["kl"])) if stats["kl"] else 0.0
        if mean_kl > 2.0 * self.kl_target:
            self.kl_coeff *= 1.5
        elif mean_kl < 0.5 * self.kl_target:
            self.kl_coeff *= 0.5
        self.last_train_stats = {
            "policy_loss": float(np.mean(stats["pg"])), "value_loss": float(np.mean(stats["vf"])),
            "kl": mean_kl, "entropy": float(np.mean(stats["ent"])),
            "clip_fraction": float(np.mean(stats["clipfrac"])), "kl_coeff": self.kl_coeff,
            "explained_variance": float(explained_variance(
                self.rollout_buffer.values.flatten(), self.rollout_buffer.returns.flatten())),
        }
        for k, v in self.last_train_stats.items():
            self.logger.record(f"train/{k}", v)
