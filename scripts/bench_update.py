"""Milliseconds per gradient step: SB3 DDPG vs IRP(rp), IRP(irp), IRP(irp, UP), same nets and batch.

    python scripts/bench_update.py                       # [400, 300], batch 256, 30-step horizon
    python scripts/bench_update.py --net-arch 256 256 --steps 100 --rounds 5
    python scripts/bench_update.py --profile             # where the time of one IRP target goes
    python scripts/bench_update.py --replan 5            # also irp/irp_up re-planning every 5 steps
    python scripts/bench_update.py --counterfactual 1 --candidates 16   # the IRP models with both extensions
    python scripts/bench_update.py --guide 4 --guide-target held         # with the search-guided actor

The buffer holds random but plausible worlds (``sb3_irp.common.envs.random_worlds``, K=5, H=30): the
cost of an update does not depend on the data. Measurements are interleaved over ``--rounds`` and
the median per algorithm is reported. torch runs on one thread (on 2 cores the default is 2-8x slower).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch as th
from stable_baselines3 import DDPG
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_irp import IRP
from sb3_irp.common.envs import FakeWorldEnv, random_worlds
from sb3_irp.irp.guidance import GUIDE_TARGETS
from sb3_irp.irp.irp import world_features
from sb3_irp.irp.targets import BOOTSTRAP_FLOORS
from sb3_irp.world.layout import WorldSpec


def fill(buf, worlds, obs, actions, rewards, dones, with_world: bool) -> None:
    n = len(obs)
    buf.observations[:n, 0] = obs
    buf.next_observations[:n, 0] = np.roll(obs, -1, axis=0)
    buf.actions[:n, 0] = actions
    buf.rewards[:n, 0] = rewards
    buf.dones[:n, 0] = dones
    if with_world:
        buf.world_ego[:n, 0] = worlds["ego"]
        buf.world_others[:n, 0] = worlds["others"]
        buf.world_mask[:n, 0] = worlds["mask"]
        buf.world_road[:n, 0] = worlds["road"]
    buf.pos = n


def build(args):
    rng = np.random.default_rng(0)
    n = args.buffer
    variants = {"ddpg": None, "rp": ("rp", False), "irp": ("irp", False), "irp_up": ("irp", True)}
    if args.bf16:
        variants["irp_up_bf16"] = ("irp", True)
    for c in args.replan or []:
        variants[f"irp_c{c}"] = ("irp", False)
        variants[f"irp_up_c{c}"] = ("irp", True)
    models = {}
    for name, cfg in variants.items():
        extra = name.endswith("_bf16") or "_c" in name
        if args.only and name not in args.only and name != "ddpg" and not extra:
            continue
        up = bool(cfg and cfg[1])
        spec = WorldSpec(inflate_observation=up)
        worlds = random_worlds(n, spec, rng)
        obs = world_features(worlds, spec).astype(np.float32)
        actions = rng.uniform(-1, 1, (n, 4)).astype(np.float32)
        rewards = rng.normal(0.3, 0.5, n).astype(np.float32)
        dones = (rng.uniform(size=n) < 0.01).astype(np.float32)
        env = DummyVecEnv([lambda spec=spec: FakeWorldEnv(spec)])
        policy_kwargs = dict(net_arch=list(args.net_arch), n_critics=args.n_critics)
        kwargs = dict(buffer_size=n, batch_size=args.batch, policy_kwargs=policy_kwargs, seed=0)
        if cfg is None:
            model = DDPG("MlpPolicy", env, **kwargs)
        else:
            model = IRP(
                "MlpPolicy",
                env,
                prediction=cfg[0],
                uncertainty=up,
                horizon=args.horizon * spec.dt,
                compile_targets=not args.eager,
                rollout_dtype="bfloat16" if name.endswith("_bf16") else "float32",
                replan_period=int(name.split("_c")[1]) * spec.dt if "_c" in name else None,
                counterfactual_actions=args.counterfactual,
                bootstrap_candidates=args.candidates,
                guide_candidates=args.guide,
                guide_target=args.guide_target,
                bootstrap_floor=args.floor,
                **kwargs,
            )
        fill(model.replay_buffer, worlds, obs, actions, rewards, dones, cfg is not None)
        model.set_logger(configure(None, []))
        models[name] = model
    return models


def time_train(model, steps: int, batch: int) -> float:
    """ms per gradient step."""
    t0 = time.perf_counter()
    model.train(gradient_steps=steps, batch_size=batch)
    return (time.perf_counter() - t0) / steps * 1e3


def profile(model, batch: int, reps: int = 20) -> None:
    """Split one target computation into its pieces (prologue, re-planning steps, epilogue) and compare
    with the bare actor forwards it contains (the floor of IRP: H'-1 sequential forwards)."""
    builder = model.target_builder
    samples = model.replay_buffer.sample(batch)
    totals: dict[str, float] = {}
    pieces = {name: getattr(builder, name) for name in builder.PIECES}

    def wrap(name, fn):
        def timed(*a):
            t = time.perf_counter()
            out = fn(*a)
            totals[name] = totals.get(name, 0.0) + time.perf_counter() - t
            return out

        return timed

    for name, fn in pieces.items():
        setattr(builder, name, wrap(name, fn))
    try:
        with th.no_grad():
            builder(samples, model.actor_target, model.critic_target)  # warm-up
            totals.clear()
            t0 = time.perf_counter()
            for _ in range(reps):
                builder(samples, model.actor_target, model.critic_target)
            total = (time.perf_counter() - t0) / reps * 1e3
            obs = samples.observations
            n_fwd = builder.horizon_steps - 1 if builder.prediction == "irp" else 0
            t0 = time.perf_counter()
            for _ in range(reps):
                for _ in range(n_fwd):
                    model.actor_target(obs)
            actor_only = (time.perf_counter() - t0) / reps * 1e3
    finally:
        for name, fn in pieces.items():
            setattr(builder, name, fn)
    print(f"  target computation: {total:.2f} ms per batch")
    for k, v in totals.items():
        print(f"    {k:16s} {v / reps * 1e3:7.2f} ms")
    print(f"    {'(glue)':16s} {total - sum(totals.values()) / reps * 1e3:7.2f} ms")
    print(f"  for reference, {n_fwd} bare actor forwards: {actor_only:.2f} ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--net-arch", type=int, nargs="+", default=[400, 300])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--n-critics", type=int, default=1, help="critics per model (2: the zoo's)")
    parser.add_argument("--horizon", type=int, default=30, help="prediction horizon in steps of dt")
    parser.add_argument("--steps", type=int, default=50, help="gradient steps per measurement")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--buffer", type=int, default=5000)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--only", nargs="*", default=None, help="subset of rp irp irp_up (DDPG always runs)")
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--eager", action="store_true", help="do not torch.compile the world-model parts of the targets")
    parser.add_argument("--bf16", action="store_true", help="also time irp_up with rollout_dtype='bfloat16'")
    parser.add_argument(
        "--replan", type=int, nargs="*", default=None, help="also time irp/irp_up with these re-planning periods (steps)"
    )
    parser.add_argument("--counterfactual", type=int, default=0, help="IRP models: counterfactual_actions")
    parser.add_argument("--candidates", type=int, default=0, help="IRP models: bootstrap_candidates")
    parser.add_argument("--guide", type=int, default=0, help="IRP models: guide_candidates")
    parser.add_argument("--guide-target", choices=GUIDE_TARGETS, default="own", help="IRP models: guide_target")
    parser.add_argument("--floor", choices=BOOTSTRAP_FLOORS, default="none", help="IRP models: bootstrap_floor")
    args = parser.parse_args()
    if args.counterfactual < 0 or args.candidates < 0 or args.guide < 0:
        parser.error("--counterfactual, --candidates and --guide must be >= 0")
    th.set_num_threads(args.threads)

    models = build(args)
    bpt = next(m for m in models.values() if isinstance(m, IRP)).replay_buffer.bytes_per_transition()
    print(
        f"torch {th.__version__}, {th.get_num_threads()} thread(s), net_arch {args.net_arch}, "
        f"{args.n_critics} critic(s), batch {args.batch}, horizon {args.horizon} steps, "
        f"counterfactual_actions {args.counterfactual}, bootstrap_candidates {args.candidates}, "
        f"guide_candidates {args.guide} ({args.guide_target}), bootstrap_floor {args.floor}"
    )
    print(f"bytes per transition (per env): {bpt}")
    for model in models.values():  # warm-up
        time_train(model, 3, args.batch)
    results = {name: [] for name in models}
    for _ in range(args.rounds):
        for name, model in models.items():
            results[name].append(time_train(model, args.steps, args.batch))
    base = statistics.median(results["ddpg"])
    print(f"{'algorithm':10s} {'ms/step':>9s} {'x DDPG':>8s}   (rounds: ms/step)")
    for name, times in results.items():
        med = statistics.median(times)
        print(f"{name:10s} {med:9.2f} {med / base:8.2f}   {', '.join(f'{t:.2f}' for t in times)}")
    if args.profile:
        for name, model in models.items():
            if isinstance(model, IRP):
                print(f"profile {name}:")
                profile(model, args.batch)


if __name__ == "__main__":
    main()
