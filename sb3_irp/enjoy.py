"""``python -m sb3_irp.enjoy``: rl_zoo3's ``enjoy`` with the zoo algorithms and scenarios registered.

rl_zoo3's flags (``--algo --env -f --exp-id -n --no-render --load-best ...``). Added before calling
``rl_zoo3.enjoy.enjoy()``: defaults ``--algo irp_up --env irp-obstacles-v0 -f logs`` (rl_zoo3 would look in
``rl-trained-agents`` and try the Hugging Face hub), a check that the model belongs to ``--algo``/``--env``,
``buffer_size=1`` on load (rl_zoo3 only shrinks the buffer of the algorithms it knows), ``--env-kwargs`` merged
into the run's saved ones with the algorithm's fixed settings, and one torch thread unless ``--num-threads``.
"""

from __future__ import annotations

import contextlib
import io
import sys
from collections.abc import Callable, Sequence
from typing import Any

from sb3_irp.zoo import SCENARIOS, ZOO_ALGOS, ZooError, register
from sb3_irp.zoo.cli import (
    apply_fixed_env_config,
    check_algo,
    check_env,
    dict_flag,
    has_flag,
    merge_env_kwargs,
    one_line_errors,
    parse_known,
    patched_argv,
    pre_parser,
    set_torch_threads,
    store_dict,
    wants_help,
)

_FLAGS = {
    "--algo": {"default": "irp_up"},
    "--env": {"default": "irp-obstacles-v0"},
    "-f --folder": {"default": None},
    "--exp-id": {"default": 0, "type": int},
    "--load-best": {"action": "store_true"},
    "--load-checkpoint": {"type": int, "default": None},
    "--load-last-checkpoint": {"action": "store_true"},
    "--env-kwargs": {"nargs": "+", "default": None},
}


def saved_env_kwargs(model_path: str) -> dict[str, Any]:
    """The env kwargs a run was trained with (rl_zoo3's ``args.yml``, else ``config.yml``)."""
    from sb3_irp.zoo.meta import read_run_args, read_run_config

    args = read_run_args(model_path) or {}
    if args.get("env_kwargs") is not None:
        return dict(args["env_kwargs"])
    config = read_run_config(model_path) or {}
    return dict(config.get("env_kwargs") or {})


def prepare_argv(argv: Sequence[str], prog: str) -> tuple[list[str], str, str]:
    """Checks and the argv handed to rl_zoo3; returns ``(argv, model_path, env_id)``."""
    argv = list(argv)
    args = parse_known(pre_parser(_FLAGS), argv)
    extra: list[str] = []
    if not has_flag(argv, "--algo"):
        extra += ["--algo", args.algo]
    if not has_flag(argv, "--env"):
        extra += ["--env", args.env]
    cls = check_algo(args.algo)
    check_env(args.env)
    folder = args.folder
    if folder is None:
        folder = "logs" if args.algo in ZOO_ALGOS else "rl-trained-agents"
        if args.algo in ZOO_ALGOS:
            extra += ["-f", folder]
    from huggingface_sb3 import EnvironmentName
    from rl_zoo3.utils import get_model_path

    try:
        with contextlib.redirect_stdout(io.StringIO()):
            _, model_path, _ = get_model_path(
                args.exp_id,
                folder,
                args.algo,
                EnvironmentName(args.env),
                args.load_best,
                args.load_checkpoint,
                args.load_last_checkpoint,
            )
    except (AssertionError, ValueError) as exc:
        if "rl-trained-agents" in folder and args.algo not in ZOO_ALGOS:
            return argv + extra, "", args.env  # rl_zoo3 downloads its own pretrained agents
        raise ZooError(f"no trained model for --algo {args.algo} --env {args.env} in -f {folder}: {exc}") from exc
    from sb3_irp.zoo.meta import check_model_file

    check_model_file(model_path, args.algo, args.env)
    if args.env_kwargs is not None and args.algo in ZOO_ALGOS and args.env in SCENARIOS:
        merged = merge_env_kwargs(saved_env_kwargs(model_path), store_dict(args.env_kwargs, "--env-kwargs"))
        extra += dict_flag("--env-kwargs", apply_fixed_env_config(cls, args.algo, merged, "--env-kwargs"))
    return argv + extra, model_path, args.env


def run_with_saved_model(argv: Sequence[str] | None, prog: str, runner: Callable[[], None]) -> None:
    """Register, check and complete rl_zoo3's argv, then run ``runner`` (rl_zoo3's own command) on it.

    Shared by ``enjoy`` and ``record_video``: one-line errors, one torch thread, and the model loaded
    with ``buffer_size=1`` for the expected scenario.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    with one_line_errors(prog):
        register(require_envs=False)
        zoo_argv, env_id = argv, None
        if not wants_help(argv):
            zoo_argv, _, env_id = prepare_argv(argv, prog)
        set_torch_threads(argv)
        from sb3_irp.zoo.algos import load_context

        with patched_argv(zoo_argv), load_context(expected_env=env_id, buffer_size=1):
            runner()


def main(argv: Sequence[str] | None = None) -> None:
    def enjoy() -> None:
        import rl_zoo3.enjoy

        rl_zoo3.enjoy.enjoy()

    run_with_saved_model(argv, "sb3_irp.enjoy", enjoy)


if __name__ == "__main__":
    main()
