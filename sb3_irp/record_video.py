"""``python -m sb3_irp.record_video``: rl_zoo3's ``record_video`` with the zoo algorithms and scenarios registered.

rl_zoo3's flags (``--algo --env -f --exp-id -n -o --load-best ...``), the same additions and checks as
``sb3_irp.enjoy``. rl_zoo3's ``record_video`` is a script (its code sits under ``if __name__ == "__main__"``),
so it is run with ``runpy`` after registering. Writes an mp4 with SB3's ``VecVideoRecorder`` (moviepy).
"""

from __future__ import annotations

import runpy
import sys
from collections.abc import Sequence

from sb3_irp.enjoy import prepare_argv
from sb3_irp.zoo import register
from sb3_irp.zoo.cli import one_line_errors, patched_argv, set_torch_threads, wants_help


def main(argv: Sequence[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    with one_line_errors("sb3_irp.record_video"):
        register(require_envs=False)
        zoo_argv, env_id = argv, None
        if not wants_help(argv):
            zoo_argv, _, env_id = prepare_argv(argv, "sb3_irp.record_video")
        set_torch_threads(argv)
        from sb3_irp.zoo.algos import load_context

        with patched_argv(zoo_argv), load_context(expected_env=env_id, buffer_size=1):
            runpy.run_module("rl_zoo3.record_video", run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()
