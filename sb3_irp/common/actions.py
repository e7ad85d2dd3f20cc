"""The action a transition stores: the one the env executed.

An env may change the action it is given before executing it (``envs/safety.py``: the safety filter
replaces a goal whose plan the world model predicts to collide); it then reports the executed action in
``info["executed_action"]`` (in the action space, which for the goal and control actions is the
normalized ``[-1, 1]`` box SB3's buffer holds). Storing the policy's action instead would pair it
with the reward and next state of another action.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def executed_actions(buffer_action: np.ndarray, infos: list[dict[str, Any]]) -> np.ndarray:
    """``buffer_action [n_envs, A]`` with the rows of envs that report ``info["executed_action"]`` replaced
    by it (a copy when any row changes; the input is never modified)."""
    rows = [i for i, info in enumerate(infos) if info is not None and "executed_action" in info]
    if not rows:
        return buffer_action
    out = np.array(buffer_action, copy=True)
    for i in rows:
        out[i] = np.asarray(infos[i]["executed_action"], dtype=out.dtype).reshape(out.shape[1:])
    return out
