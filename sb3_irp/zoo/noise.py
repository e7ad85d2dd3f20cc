"""``noise_tau`` in the zoo YAML: Ornstein-Uhlenbeck exploration with a correlation time in seconds.

rl_zoo3 turns ``noise_type`` / ``noise_std`` into an action noise in
``ExperimentManager._preprocess_action_noise``; its ``ornstein-uhlenbeck`` keeps SB3's ``theta = 0.15,
dt = 0.01`` (a random walk over an episode of these envs). With ``noise_tau: TAU`` (seconds) in the
YAML or ``-params``, :func:`patch_action_noise` builds :func:`sb3_irp.noise.exploration_noise` instead:
stationary std ``noise_std``, correlation time ``TAU`` at the env's policy step (its
``world_spec.dt``). ``noise_tau`` needs ``noise_type: ornstein-uhlenbeck``; anything else is an error.
``noise_tau: None`` (``-params noise_tau:None``) leaves the noise to rl_zoo3, e.g. with
``noise_type:"'normal'"`` for i.i.d. Gaussian noise.
"""

from __future__ import annotations

from typing import Any

from sb3_irp.zoo import ZooError

NOISE_TAU_KEY = "noise_tau"


def policy_step(env: Any) -> float:
    """The policy period ``dt`` (s) of a vec env of the IRP scenarios (``world_spec.dt``)."""
    try:
        return float(env.get_attr("world_spec")[0].dt)
    except Exception as exc:
        raise ZooError(f"{NOISE_TAU_KEY} needs an env with a world_spec (the policy step dt): {exc}") from exc


def correlated_noise(hyperparams: dict[str, Any], env: Any) -> dict[str, Any]:
    """``hyperparams`` with ``noise_type/noise_std/noise_tau`` replaced by ``action_noise`` (a copy)."""
    from sb3_irp.noise import exploration_noise

    out = dict(hyperparams)
    tau = out.pop(NOISE_TAU_KEY)
    kind = str(out.pop("noise_type", "")).strip()
    if "ornstein-uhlenbeck" not in kind:
        raise ZooError(f"{NOISE_TAU_KEY} is the correlation time of noise_type: ornstein-uhlenbeck, got noise_type {kind!r}")
    if "noise_std" not in out:
        raise ZooError(f"{NOISE_TAU_KEY} needs noise_std (the stationary std of the noise)")
    std = out.pop("noise_std")
    try:
        out["action_noise"] = exploration_noise("ou", float(std), float(tau), policy_step(env), env.action_space.shape[0])
    except (TypeError, ValueError) as exc:
        raise ZooError(f"noise_std={std!r}, {NOISE_TAU_KEY}={tau!r}: {exc}") from exc
    print(f"Applying ornstein-uhlenbeck noise with stationary std {std} and correlation time {tau} s")
    return out


def patch_action_noise() -> None:
    """Make rl_zoo3's ``ExperimentManager`` honour ``noise_tau`` (idempotent)."""
    from rl_zoo3.exp_manager import ExperimentManager

    original = ExperimentManager._preprocess_action_noise
    if getattr(original, "_sb3_irp", False):
        return

    def _preprocess_action_noise(self, hyperparams, saved_hyperparams, env):
        if hyperparams.get(NOISE_TAU_KEY) is not None:
            self.n_actions = env.action_space.shape[0]
            return correlated_noise(hyperparams, env)
        # noise_tau: None (e.g. -params noise_tau:None) hands noise_type/noise_std back to rl_zoo3
        rest = {k: v for k, v in hyperparams.items() if k != NOISE_TAU_KEY}
        return original(self, rest, saved_hyperparams, env)

    _preprocess_action_noise._sb3_irp = True  # type: ignore[attr-defined]
    ExperimentManager._preprocess_action_noise = _preprocess_action_noise
