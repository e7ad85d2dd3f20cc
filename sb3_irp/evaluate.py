"""``python -m sb3_irp.evaluate``: run N seeded episodes of a saved model or a reference policy; rates, JSON, GIF.

Reference policy: ``--policy {zero,random,lane_keeper,lattice} --env ID`` (:mod:`sb3_irp.policies`) instead of a
model; the env is built with ``--env-kwargs`` alone, and the policy reads each step's ``info["world"]``.
Model: ``--model path.zip`` (algorithm and scenario read from the zip's ``zoo_meta`` or the run's ``args.yml``)
or rl_zoo3's layout ``-f logs --algo irp_up --env irp-obstacles-v0 [--exp-id N] [--load-best]``. Episode ``i``
is reset with seed ``--seed + i``. The env is built with the kwargs the model was trained with (the run's
``args.yml``, else the config stored in the zip), updated by ``--env-kwargs``.

Prints success, collision, off-road and time-out rates (each with its 95 % Wilson interval, ``<outcome>_ci``) and
average reward per step, writes them (and every episode) atomically to ``--output`` (default ``<model>_eval.json``
next to the model, ``<policy>_<env>_eval.json`` for a policy; the model's path relative to the working directory
when it lies inside it, :func:`~sb3_irp.common.io.recorded_path`), and with ``--gif out.gif`` renders the first
``--gif-episodes`` episodes (``render_mode="rgb_array"``) into a GIF.

Examples: ``python -m sb3_irp.evaluate -f logs --algo irp_up --env irp-obstacles-v0 -n 50 --gif irp_up.gif``;
``python -m sb3_irp.evaluate --policy lattice --env irp-overtake-v0 -n 30 --seed 20000 -o lattice.json``
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_irp.common.io import atomic_write, recorded_path
from sb3_irp.outcomes import OUTCOMES, episode_outcome
from sb3_irp.policies import POLICIES, ReferencePolicy, make_policy
from sb3_irp.zoo import SCENARIOS, ZOO_ALGOS, ZooError, register
from sb3_irp.zoo.cli import (
    apply_fixed_env_config,
    check_algo,
    check_env,
    merge_env_kwargs,
    one_line_errors,
    set_torch_threads,
    store_dict,
)

POLICY_NAMES = tuple(POLICIES)
#: the rates of :func:`summarize` that get a Wilson interval (``success_rate`` -> ``success_ci``)
RATES = ("success_rate", "collision_rate", "offroad_rate", "timeout_rate", "off_lane_at_goal_rate")


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial rate ``successes / n`` (well-behaved at 0 and 1, unlike the
    normal approximation): ``(p + z^2/2n +- z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)``; NaNs for ``n = 0``."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sb3_irp.evaluate", description=__doc__.splitlines()[0])
    p.add_argument("--model", help="path to a saved model .zip (instead of -f/--algo/--env/--exp-id)")
    p.add_argument("--policy", help="a reference policy instead of a model: " + ", ".join(POLICY_NAMES) + " (needs --env)")
    p.add_argument("-f", "--folder", default="logs", help="rl_zoo3 log folder (default: logs)")
    p.add_argument("--algo", help="zoo algorithm (default: from the model file)")
    p.add_argument("--env", help="scenario id (default: from the model file)")
    p.add_argument("--exp-id", type=int, default=0, help="run id in the log folder (0: latest)")
    p.add_argument("--load-best", action="store_true", help="load best_model.zip of the run (from --eval-freq)")
    p.add_argument("-n", "--episodes", type=int, default=20, help="number of episodes (default: 20)")
    p.add_argument(
        "--seed",
        type=int,
        default=20_000,
        help="episode i is reset with seed+i (default: 20000, the validation episodes; the test episodes start at 10000)",
    )
    p.add_argument("--stochastic", action="store_true", help="sample actions instead of the deterministic policy")
    p.add_argument("--env-kwargs", nargs="+", default=None, help="override env kwargs, rl_zoo3 style key:value")
    p.add_argument("-o", "--output", help="JSON output path (default: <model>_eval.json next to the model)")
    p.add_argument("--gif", help="write a GIF of the first --gif-episodes episodes to this path")
    p.add_argument("--gif-episodes", type=int, default=1, help="episodes in the GIF (default: 1)")
    p.add_argument("--gif-stride", type=int, default=1, help="keep every k-th frame (default: 1)")
    p.add_argument("--device", default="cpu", help="torch device (default: cpu)")
    p.add_argument("--num-threads", type=int, default=1, help="torch threads (default: 1)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def resolve_model(args: argparse.Namespace) -> tuple[str, str, str]:
    """``(model_path, algo, env_id)`` after checking that they belong together."""
    from sb3_irp.zoo.meta import check_model_file, model_identity

    if args.model:
        saved_algo, saved_env = model_identity(args.model)  # raises on a missing / non-model file
        algo, env_id = args.algo or saved_algo, args.env or saved_env
        if algo is None or env_id is None:
            raise ZooError(f"{args.model} does not record its algorithm/scenario: pass --algo and --env")
        check_model_file(args.model, algo, env_id)
        return str(args.model), algo, str(env_id)
    if not args.algo or not args.env:
        raise ZooError("pass --model path.zip, or --algo and --env (with -f/--exp-id) to find the model")
    from huggingface_sb3 import EnvironmentName
    from rl_zoo3.utils import get_model_path

    try:
        with contextlib.redirect_stdout(io.StringIO()):
            _, path, _ = get_model_path(args.exp_id, args.folder, args.algo, EnvironmentName(args.env), args.load_best)
    except (AssertionError, ValueError) as exc:
        raise ZooError(f"no trained model for --algo {args.algo} --env {args.env} in -f {args.folder}: {exc}") from exc
    check_model_file(path, args.algo, args.env)
    return path, args.algo, args.env


def training_env_kwargs(model_path: str) -> dict[str, Any]:
    """The kwargs ``gym.make`` got during training: the run's args.yml/config.yml, else the zip's config."""
    from sb3_irp.enjoy import saved_env_kwargs
    from sb3_irp.zoo.meta import read_run_args, read_run_config, read_zip_meta

    if read_run_args(model_path) is not None or read_run_config(model_path) is not None:
        return saved_env_kwargs(model_path)
    meta = read_zip_meta(model_path) or {}
    return {"config": meta["env_config"]} if isinstance(meta.get("env_config"), dict) else {}


def load_model(cls: type, path: str, vec_env: Any, device: str) -> Any:
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    kwargs: dict[str, Any] = {}
    if issubclass(cls, OffPolicyAlgorithm):
        kwargs["buffer_size"] = 1  # no replay memory needed to act
    try:
        return cls.load(path, env=vec_env, device=device, **kwargs)
    except ValueError as exc:  # SB3's check_for_correct_spaces
        if "spaces do not match" in str(exc) or "space" in str(exc).lower():
            raise ZooError(f"{path} does not fit this env: {exc}") from exc
        raise


def add_policy_arguments(parser: argparse.ArgumentParser, model_help: str) -> None:
    """The arguments of :func:`policy_and_env` and its episodes: ``model``, ``--untrained``, ``--env``,
    ``--config`` (JSON), ``--episodes``, ``--seed`` (the first episode seed)."""
    parser.add_argument("model", nargs="?", help=model_help)
    parser.add_argument("--untrained", action="store_true", help="a freshly initialised IRP policy instead of a model")
    parser.add_argument("--env", default=None, help="gymnasium id (default: the model's, else irp-obstacles-v0)")
    parser.add_argument("--config", type=json.loads, default={}, help="env config overrides (JSON)")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=20_000, help="first episode seed (default: the validation episodes)")


def policy_and_env(
    model_path: str | None, untrained: bool, env_id: str | None, config: dict, seed: int, goal_action: bool = False
) -> tuple[Any, Any, str, dict]:
    """``(model, env, env_id, config)`` for scripts that drive a policy through episodes.

    ``model_path``: a saved model (a zoo model, or an ``IRP`` saved by ``scripts/check_learning.py
    --save``); its scenario and training env config are the defaults, ``env_id`` and ``config``
    (merged over the training config) override them. ``untrained``: a freshly initialised ``IRP``
    policy (seed ``seed``) on ``env_id`` (default ``irp-obstacles-v0``). Exactly one of the two.
    ``goal_action``: refuse (``SystemExit``) an env config with another action than ``"goal"``.
    """
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    import envs  # noqa: F401  (registers the gymnasium ids)
    from sb3_irp import IRP

    if bool(model_path) == bool(untrained):
        raise SystemExit("pass a MODEL.zip or --untrained (not both)")
    env_kwargs: dict[str, Any] = {}
    algo = None
    if model_path:
        from sb3_irp.zoo.meta import model_identity

        algo, saved_env = model_identity(model_path)
        env_id = env_id or saved_env
        env_kwargs = training_env_kwargs(model_path)
    env_id = env_id or "irp-obstacles-v0"
    config = {**env_kwargs.get("config", {}), **config}
    if goal_action and config.get("action", "goal") != "goal":
        raise SystemExit("this needs a goal-action policy (env config action='goal')")
    env = gym.make(env_id, config=config)
    venv = DummyVecEnv([lambda: env])  # the models' env: the same one the episodes run in
    if untrained:
        model = IRP("MlpPolicy", venv, buffer_size=1, seed=seed, compile_targets=False)
    else:
        register(require_envs=False)
        cls = check_algo(algo) if algo else IRP
        model = load_model(cls, model_path, venv, "cpu")
    return model, env, env_id, config


def run_episode(
    model: Any,
    env: Any,
    seed: int,
    deterministic: bool = True,
    frames: list | None = None,
    stride: int = 1,
    trace: bool = False,
    probe: Any = None,
) -> dict[str, Any]:
    """One episode of ``model.predict`` on ``env`` reset with ``seed``: return, length, end flags, outcome.

    ``model`` may be a :class:`~sb3_irp.policies.ReferencePolicy`: it is reset with ``seed`` and acts on each
    step's ``info["world"]`` with the env's ``world_spec`` (``deterministic`` does not apply).

    ``frames`` (a list) collects ``env.render()`` every ``stride`` steps and at the end. ``trace=True``
    also returns ``worlds`` (``info["world"]`` at every decision ``s_t``), ``last_world``, ``observations``
    ``[T, ...]`` (the observation ``o_t`` each action was chosen from), ``last_obs`` (``o_T``), ``actions``
    ``[T, A]`` (as sent to the env) and ``rewards`` ``[T]``, for scripts that replay an episode through the
    world model or a critic.
    ``probe(env)``, if given, is called at every decision and after the last step; its results are
    returned as ``probes`` (``T + 1`` entries), e.g. the true state the env hides behind its noise.
    """
    from sb3_irp.callbacks import episode_metrics

    obs, info = env.reset(seed=seed)
    reference = isinstance(model, ReferencePolicy)
    if reference:
        model.reset(seed)
        spec = env.unwrapped.world_spec
    if frames is not None:
        frames.append(env.render())
    worlds: list[Any] = []
    observations: list[np.ndarray] = []
    probes: list[Any] = []
    actions: list[np.ndarray] = []
    rewards: list[float] = []
    total, length, done = 0.0, 0, False
    terminated = False
    while not done:
        if trace:
            worlds.append(info["world"])
            observations.append(np.array(obs, copy=True))
        if probe is not None:
            probes.append(probe(env))
        if reference:
            action = model.act(info["world"], spec)
        else:
            action, _ = model.predict(obs, deterministic=deterministic)
        obs, reward, terminated, truncated, info = env.step(action)
        if trace:
            actions.append(np.asarray(action, dtype=np.float32))
            rewards.append(float(reward))
        total += float(reward)
        length += 1
        done = bool(terminated or truncated)
        if frames is not None and (length % stride == 0 or done):
            frames.append(env.render())
    values = episode_metrics({**info, "episode": {"r": total, "l": length}})
    # an env that does not report how its episodes end (no ``is_timeout``) has no outcome
    outcome = episode_outcome(info) if "is_timeout" in info else None
    out: dict[str, Any] = {
        "seed": seed,
        "return": total,
        "length": length,
        "terminated": bool(terminated),
        **{key: bool(info.get(key, False)) for key in OUTCOMES[:-1]},
        "off_lane_at_goal": outcome == OUTCOMES[-1],
        "outcome": outcome,
        "avg_reward_per_step": values["avg_reward_per_step"],
    }
    if "filter_rate" in info:  # the env's safety filter: share of the episode's actions it replaced
        out["filter_rate"] = float(info["filter_rate"])
    if trace:
        out.update(
            worlds=worlds,
            last_world=info["world"],
            observations=np.stack(observations),
            last_obs=np.array(obs, copy=True),
            actions=np.stack(actions),
            rewards=np.asarray(rewards),
        )
    if probe is not None:
        out["probes"] = [*probes, probe(env)]
    return out


def summarize(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    def mean(key: str) -> float:
        return float(np.mean([float(e[key]) for e in episodes])) if episodes else float("nan")

    out: dict[str, Any] = {
        "episodes": len(episodes),
        "seeds": [e["seed"] for e in episodes],
        "success_rate": mean("is_success"),
        "collision_rate": mean("is_collision"),
        "offroad_rate": mean("is_offroad"),
        "timeout_rate": mean("is_timeout"),
        "off_lane_at_goal_rate": mean("off_lane_at_goal"),
        "avg_reward_per_step": mean("avg_reward_per_step"),
        "mean_return": mean("return"),
        "mean_length": mean("length"),
    }
    keys = {"success_rate": "is_success", "collision_rate": "is_collision", "offroad_rate": "is_offroad"}
    keys.update(timeout_rate="is_timeout", off_lane_at_goal_rate="off_lane_at_goal")
    if episodes and all("filter_rate" in e for e in episodes):
        out["filter_rate"] = mean("filter_rate")
    for rate in RATES:
        out[rate.replace("_rate", "_ci")] = list(wilson(sum(bool(e[keys[rate]]) for e in episodes), len(episodes)))
    return out


def write_json_atomic(path: str, data: dict[str, Any]) -> None:
    """Write ``data`` as JSON to ``path`` (folders created) through :func:`sb3_irp.common.io.atomic_write`:
    a reader never sees a half-written file and an interrupted run leaves the previous file intact."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(target, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=2, default=str)


def write_gif(path: str, frames: list[np.ndarray], fps: float) -> None:
    import imageio.v3 as iio

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, np.stack(frames), duration=1000.0 / fps, loop=0)


def evaluate(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run the evaluation described by ``argv`` (see ``--help``) and return the summary (also written as JSON)."""
    args = build_parser().parse_args(argv)
    if args.episodes <= 0:
        raise ZooError(f"-n/--episodes must be a positive number of episodes, got {args.episodes}")
    register(require_envs=False)
    if args.num_threads > 0:
        import torch

        torch.set_num_threads(args.num_threads)
    if args.policy is not None:
        if args.policy not in POLICIES:
            raise ZooError(f"unknown --policy {args.policy!r}; expected one of {', '.join(POLICY_NAMES)}")
        if args.model or args.algo:
            raise ZooError("--policy evaluates a reference policy: pass no --model or --algo with it")
        if not args.env:
            raise ZooError("--policy needs --env (a scenario id)")
    if args.env:
        check_env(args.env)
    if args.algo:
        check_algo(args.algo)
    if args.policy is not None:
        model_path, algo, env_id = None, None, args.env
        env_kwargs = store_dict(args.env_kwargs or [], "--env-kwargs")
        label = args.policy
    else:
        model_path, algo, env_id = resolve_model(args)
        cls = check_algo(algo)
        check_env(env_id)
        env_kwargs = merge_env_kwargs(training_env_kwargs(model_path), store_dict(args.env_kwargs or [], "--env-kwargs"))
        if algo in ZOO_ALGOS and env_id in SCENARIOS:
            env_kwargs = apply_fixed_env_config(cls, algo, env_kwargs, "--env-kwargs")
        label = algo
    env_kwargs.pop("render_mode", None)
    make_kwargs = dict(env_kwargs)
    if args.gif:
        make_kwargs["render_mode"] = "rgb_array"
        # headless: without it SDL prints "error: XDG_RUNTIME_DIR is invalid" (frames are fine either way)
        os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.gettempdir())

    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    try:
        env = gym.make(env_id, **make_kwargs)
    except TypeError as exc:
        raise ZooError(f"--env {env_id} rejects env kwargs {sorted(make_kwargs)}: {exc}") from exc
    except ValueError as exc:  # the env's one-line config errors
        raise ZooError(f"--env {env_id}: {exc}") from exc
    if args.policy is not None:
        config = getattr(env.unwrapped, "config", None) or {}
        if config.get("action", "goal") != "goal" or not hasattr(env.unwrapped, "world_spec"):
            raise ZooError(f"--policy {args.policy} drives goal actions: the env needs config action='goal'")
        model: Any = make_policy(args.policy)
    else:
        model = load_model(cls, model_path, DummyVecEnv([lambda: env]), args.device)

    from tqdm.auto import tqdm

    episodes: list[dict[str, Any]] = []
    frames: list[np.ndarray] | None = [] if args.gif else None
    iterator = tqdm(range(args.episodes), desc=f"{label} on {env_id}", unit="ep", disable=args.no_progress)
    for i in iterator:
        record = frames if (frames is not None and i < args.gif_episodes) else None
        episodes.append(run_episode(model, env, args.seed + i, not args.stochastic, record, max(1, args.gif_stride)))
        if not args.no_progress:
            s = summarize(episodes)
            iterator.set_postfix(success=f"{s['success_rate']:.2f}", collision=f"{s['collision_rate']:.2f}")
    env.close()

    summary = {
        "model": None if model_path is None else recorded_path(model_path),
        "algo": algo,
        **({"policy": args.policy, "policy_params": model.describe()} if args.policy is not None else {}),
        "env": env_id,
        "env_kwargs": env_kwargs,
        "deterministic": not args.stochastic,
        **summarize(episodes),
        "per_episode": episodes,
    }
    if args.output:
        output = args.output
    elif model_path is None:
        output = f"{args.policy}_{env_id}_eval.json"
    else:
        output = str(Path(model_path).with_suffix("")) + "_eval.json"
    write_json_atomic(output, summary)
    summary["output"] = output
    if args.gif and frames:
        # one frame per policy step: play at the policy frequency (real time)
        config = getattr(env.unwrapped, "config", None) or {}
        fps = float(config.get("policy_frequency") or (env.metadata or {}).get("render_fps") or 10) / max(1, args.gif_stride)
        write_gif(args.gif, frames, fps)
        summary["gif"] = args.gif

    print(
        f"{label} on {env_id}: {summary['episodes']} episodes (seeds {args.seed}..{args.seed + args.episodes - 1}), "
        f"success {100 * summary['success_rate']:.1f}%, collision {100 * summary['collision_rate']:.1f}%, "
        f"off-road {100 * summary['offroad_rate']:.1f}%, timeout {100 * summary['timeout_rate']:.1f}%, "
        f"goal off the lane {100 * summary['off_lane_at_goal_rate']:.1f}%, "
        f"reward/step {summary['avg_reward_per_step']:.4f}"
        + (f", safety filter {100 * summary['filter_rate']:.1f}% of actions" if "filter_rate" in summary else "")
    )
    print(f"results: {output}")
    if args.gif and frames:
        print(f"gif: {args.gif}")
    return summary


def main(argv: Sequence[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    with one_line_errors("sb3_irp.evaluate"):
        set_torch_threads(["--num-threads"])  # evaluate() sets the requested number itself
        evaluate(argv)


if __name__ == "__main__":
    main()
