"""``python -m sb3_irp.record_video``: rl_zoo3's ``record_video`` with the zoo algorithms and scenarios registered.

rl_zoo3's flags (``--algo --env -f --exp-id -n -o --load-best ...``), the same additions and checks as
``sb3_irp.enjoy``. rl_zoo3's ``record_video`` is a script (its code sits under ``if __name__ == "__main__"``),
so it is run with ``runpy`` after registering. Writes an mp4 with SB3's ``VecVideoRecorder`` (moviepy).
"""

from __future__ import annotations

import runpy
from collections.abc import Sequence

from sb3_irp.enjoy import run_with_saved_model


def main(argv: Sequence[str] | None = None) -> None:
    run_with_saved_model(
        argv,
        "sb3_irp.record_video",
        lambda: runpy.run_module("rl_zoo3.record_video", run_name="__main__", alter_sys=True),
    )


if __name__ == "__main__":
    main()
