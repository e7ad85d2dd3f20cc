"""Where do the critic targets' bootstrap values come from? (the divergence diagnosis)

    python scripts/diagnose_bootstrap.py --steps 9500 --n-critics 1 --config '{"policy_frequency": 5}'
    python scripts/diagnose_bootstrap.py --model M.zip --buffer B.pkl     # a saved model and buffer

Trains RP (or IRP) with the settings of ``check_learning.py`` for ``--steps`` env steps (or loads a
model and its replay buffer), samples ``--samples`` transitions and prints:

* the mean and max of the bootstrap value ``min_i Q'_i(o_H', pi'(o_H'))`` next to ``Q(o_t, a_t)`` on
  the buffer and ``r_max / (1 - gamma)``, the largest return the reward can pay;
* per ego feature, the fraction of bootstrap observations ``o_H'`` outside the range the buffer's
  observations span (states the critic is never fitted on);
* the correlation of the bootstrap value with each ego feature of ``o_H'``;
* the ego state ``[s, d, d_dot, d_ddot, s_dot, s_ddot]`` at ``t`` and at ``H'`` and the action of the
  samples with the largest bootstrap values.

``o_H'`` is the one the model's own targets use (``TargetOutput.obs_h``): the end of the plan of
``a_t`` for RP, the end of the target actor's re-planned rollout for IRP.
"""

from __future__ import annotations

import argparse
import json

import check_learning  # this folder (sys.path[0] when run as a script)
import numpy as np
import torch as th

from sb3_irp import IRP
from sb3_irp.irp.irp import max_return
from sb3_irp.irp.targets import TargetBuilder
from sb3_irp.world.layout import EGO_FEATURES

EGO_NAMES = ("d", "d_dot", "d_ddot", "s_dot", "s_ddot", "heading", "v_limit", "l", "w", "room_right", "room_left")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default=None, help="a saved model (then --buffer is required)")
    parser.add_argument("--buffer", default=None, help="its saved replay buffer (save_replay_buffer)")
    parser.add_argument("--prediction", default="rp", choices=["rp", "irp"])
    parser.add_argument("--steps", type=int, default=9500)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--n-critics", type=int, default=1)
    parser.add_argument("--config", type=json.loads, default={}, help="env config overrides (JSON)")
    parser.add_argument("--samples", type=int, default=4096)
    parser.add_argument("--top", type=int, default=5)
    args = parser.parse_args(argv)
    if (args.model is None) != (args.buffer is None):
        parser.error("--model and --buffer go together")
    th.set_num_threads(1)
    if args.model:
        model = IRP.load(args.model, device="cpu")
        model.load_replay_buffer(args.buffer)
    else:  # check_learning.py's run with these arguments
        run = check_learning.build_parser().parse_args(
            ["--prediction", args.prediction, "--steps", str(args.steps), "--seed", str(args.seed),
             "--n-critics", str(args.n_critics), "--config", json.dumps(args.config)]
        )  # fmt: skip
        model = check_learning.make_model(run)
        model.learn(args.steps)
    samples = model.replay_buffer.sample(args.samples)
    with th.no_grad():
        out = model._target_builder(samples, model.actor_target, model.critic_target)  # the model's own targets
        obs_h, ego_h = out.obs_h, out.ego_h
        q_h = TargetBuilder._q(model.actor_target, model.critic_target, obs_h)
        q_sa = model.critic(samples.observations, samples.actions)[0][:, 0]
    bound = max_return(model._world_spec, model.gamma)
    print(
        f"bootstrap Q'(o_H', pi'(o_H')): mean {q_h.mean():.2f}, max {q_h.max():.2f}; Q(o_t, a_t) on the buffer: "
        f"mean {q_sa.mean():.2f}; largest achievable return: {bound}"
    )
    obs, oh = samples.observations.numpy(), obs_h.numpy()
    lo, hi = obs.min(0), obs.max(0)
    outside = ((oh < lo - 1e-6) | (oh > hi + 1e-6)).mean(0)
    q = q_h.numpy()
    print(f"{'ego feature':>12} {'o_H outside buffer range':>26} {'corr(bootstrap, feature)':>26}")
    for j in range(EGO_FEATURES):
        corr = np.corrcoef(q, oh[:, j])[0, 1] if oh[:, j].std() > 1e-6 else float("nan")
        print(f"{EGO_NAMES[j]:>12} {outside[j]:>26.3f} {corr:>26.2f}")
    print(f"others' features: at most {outside[EGO_FEATURES:].max():.3f} outside")
    np.set_printoptions(precision=2, suppress=True, linewidth=160)
    print("largest bootstrap values: value | ego [s, d, d_dot, d_ddot, s_dot, s_ddot] at t | at H' | action")
    for i in th.argsort(q_h, descending=True)[: args.top]:
        print(f"  {float(q_h[i]):9.1f} | {samples.ego[i, :6].numpy()} | {ego_h[i, :6].numpy()} | {samples.actions[i].numpy()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
