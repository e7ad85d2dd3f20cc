"""``python -m sb3_irp.train``: rl_zoo3's ``train`` with the five zoo algorithms and four scenarios registered.

Takes rl_zoo3's own flags (``--algo --env -n --seed -tb -f --eval-freq -params --trained-agent
--save-replay-buffer -P ...``); see ``python -m sb3_irp.train -h`` and ``docs/usage.md``. What this wrapper adds
before handing over to ``rl_zoo3.train.train()``:

* ``--algo irp_up`` / ``--env irp-obstacles-v0`` when not given;
* ``--conf-file <repo>/zoo_configs/<algo>.yml`` for our algorithms when no ``-conf`` is given (any cwd);
* ``--env-kwargs``: the YAML's ``env_kwargs`` merged with the user's (the nested ``config`` key by key) and
  the algorithm's fixed env settings (``action``, ``uncertainty``), passed explicitly so that the training and
  the ``--eval-freq`` envs get the same config (rl_zoo3 gives the eval env ``{}`` when env_kwargs come only
  from the YAML), and recorded in the run's ``args.yml``;
* ``-tb <log-folder>/tensorboard`` when no ``-tb`` is given (the paper's curves are TensorBoard scalars);
* ``torch.set_num_threads(1)`` unless ``--num-threads`` is given;
* checks (unknown algo/env, hyperparameters the algorithm does not take or bad values of them, ``-n`` not
  positive, a ``--trained-agent`` of another algorithm or scenario, truncated or foreign) that end in a one-line
  error and exit status 2; errors while rl_zoo3 sets the run up (env config, the model's constructor) too, and
  the run folder created for it is removed (:mod:`sb3_irp.zoo.experiment`);
* a warning when ``-n`` is at most ``learning_starts`` (no gradient update would happen).

Ctrl-C stops training and saves the model (rl_zoo3 catches ``KeyboardInterrupt`` around ``learn``); the model and
the replay buffer are written to temporary files renamed when complete. A resume with a saved replay buffer counts
``learning_starts`` against the restored transitions (``docs/usage.md``, "Resuming").
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from sb3_irp.zoo import SCENARIOS, ZOO_ALGOS, ZooError, config_path, register
from sb3_irp.zoo.cli import (
    apply_fixed_env_config,
    check_algo,
    check_env,
    check_hyperparam_values,
    check_hyperparams,
    check_n_timesteps,
    dict_flag,
    has_flag,
    load_yaml_section,
    merge_env_kwargs,
    one_line_errors,
    parse_known,
    patched_argv,
    pre_parser,
    set_torch_threads,
    store_dict,
    wants_help,
)

DEFAULT_ALGO = "irp_up"
DEFAULT_ENV = "irp-obstacles-v0"

_FLAGS = {
    "--algo": {"default": DEFAULT_ALGO},
    "--env": {"default": DEFAULT_ENV},
    "-f --log-folder": {"default": "logs"},
    "-tb --tensorboard-log": {"default": None},
    "-i --trained-agent": {"default": ""},
    "-conf --conf-file": {"default": None},
    "-params --hyperparams": {"nargs": "+", "default": None},
    "--env-kwargs": {"nargs": "+", "default": None},
    "--eval-env-kwargs": {"nargs": "+", "default": None},
    "--gym-packages": {"nargs": "+", "default": []},
    "-n --n-timesteps": {"type": int, "default": None},
}


def prepare_argv(argv: Sequence[str]) -> list[str]:
    """The argv handed to rl_zoo3 (after the checks; raises :class:`ZooError`)."""
    argv = list(argv)
    if wants_help(argv):
        return argv
    args = parse_known(pre_parser(_FLAGS), argv)
    for module in args.gym_packages:  # as rl_zoo3 does, so that their envs pass the check below
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise ZooError(f"--gym-packages: cannot import {module}: {exc}") from exc
    extra: list[str] = []
    if not has_flag(argv, "--algo"):
        extra += ["--algo", args.algo]
    if not has_flag(argv, "--env"):
        extra += ["--env", args.env]
    cls = check_algo(args.algo)
    check_env(args.env)
    ours = args.algo in ZOO_ALGOS

    conf = args.conf_file
    if conf is None and ours:
        conf = str(config_path(args.algo))
        extra += ["--conf-file", conf]
    section = load_yaml_section(conf, args.env, args.algo) if conf is not None else None
    params = store_dict(args.hyperparams, "-params") if args.hyperparams else {}
    if section is not None:
        check_hyperparams(cls, args.algo, section, f"{conf} [{args.env}]")
    check_hyperparams(cls, args.algo, params, "-params")
    hyperparams = {**(section or {}), **params}
    if ours:
        check_hyperparam_values(section or {}, f"{conf} [{args.env}]")
        check_hyperparam_values(hyperparams, "-params")

    yaml_env_kwargs = hyperparams.get("env_kwargs") or {}
    if not isinstance(yaml_env_kwargs, dict):
        raise ZooError(f"env_kwargs must be a mapping, got {yaml_env_kwargs!r}")
    enforce = ours and args.env in SCENARIOS
    env_kwargs = merge_env_kwargs(yaml_env_kwargs, store_dict(args.env_kwargs or [], "--env-kwargs"))
    if enforce:
        env_kwargs = apply_fixed_env_config(cls, args.algo, env_kwargs, "--env-kwargs")
    if env_kwargs:
        extra += dict_flag("--env-kwargs", env_kwargs)
    if args.eval_env_kwargs:
        eval_kwargs = merge_env_kwargs(yaml_env_kwargs, store_dict(args.eval_env_kwargs, "--eval-env-kwargs"))
        if enforce:
            eval_kwargs = apply_fixed_env_config(cls, args.algo, eval_kwargs, "--eval-env-kwargs")
        extra += dict_flag("--eval-env-kwargs", eval_kwargs)

    if args.tensorboard_log is None:
        extra += ["-tb", str(Path(args.log_folder) / "tensorboard")]

    if args.trained_agent:
        if not args.trained_agent.endswith(".zip") or not os.path.isfile(args.trained_agent):
            raise ZooError(f"--trained-agent must be an existing .zip file, got {args.trained_agent!r}")
        from sb3_irp.zoo.meta import check_model_file

        check_model_file(args.trained_agent, args.algo, args.env)
    resumes_buffer = bool(args.trained_agent) and os.path.isfile(
        os.path.join(os.path.dirname(args.trained_agent), "replay_buffer.pkl")
    )
    warning = check_n_timesteps(args.n_timesteps, hyperparams.get("learning_starts", 100))
    if warning is not None and not resumes_buffer:  # a restored buffer counts against learning_starts
        print(f"sb3_irp.train: warning: {warning}", file=sys.stderr)
    return argv + extra


def main(argv: Sequence[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    with one_line_errors("sb3_irp.train"):
        register(require_envs=False)
        zoo_argv = prepare_argv(argv)
        set_torch_threads(argv)
        import rl_zoo3.train

        with patched_argv(zoo_argv):
            rl_zoo3.train.train()


if __name__ == "__main__":
    main()
