"""``status``: the grid of done / running / missing / failed cells per method x scenario, and the hours left.

A cell is *running* when its progress file was refreshed within :data:`~sb3_irp.campaign.runner.PROGRESS_STALE_S`
seconds, *failed* when its last run failed (``seed<k>.failed.json`` with the current hash) and it is not done;
corrupt and stale result files count as *missing*. The hours left are the estimated durations
(:func:`~sb3_irp.campaign.runner.estimate_s`) of the cells not done, summed (cell-hours, one core each).
"""

from __future__ import annotations

import time
from typing import Any

from sb3_irp.campaign.cells import DONE, cell_state, expand_cells, failed_path, progress_path, read_json
from sb3_irp.campaign.runner import PROGRESS_STALE_S, durations_by_method, estimate_s
from sb3_irp.campaign.spec import Campaign

STATES = ("done", "running", "missing", "failed")


def campaign_status(campaign: Campaign) -> dict[str, Any]:
    """``grid[method][env][state]`` = number of cells, ``cells[id]`` = state, ``hours_left`` (None: no
    measurement yet), ``unknown`` (cells without an estimate), ``notes`` (corrupt / stale files)."""
    cells = expand_cells(campaign)
    now = time.time()
    grid: dict[str, dict[str, dict[str, int]]] = {m.name: {e: dict.fromkeys(STATES, 0) for e in campaign.scenarios}
                                                  for m in campaign.methods}  # fmt: skip
    states: dict[str, str] = {}
    notes: list[str] = []
    results = []
    for cell in cells:
        s = cell_state(campaign.output, cell)
        if s.state == DONE:
            state = "done"
            results.append(s.result)
        else:
            if s.detail:
                notes.append(f"{s.state}: {s.detail}")
            progress = read_json(progress_path(campaign.output, cell))
            failed = read_json(failed_path(campaign.output, cell))
            if progress is not None and now - float(progress.get("time", 0)) < PROGRESS_STALE_S:
                state = "running"
            elif failed is not None and failed.get("hash") == cell.hash:
                state = "failed"
                notes.append(f"failed: {cell.id}: {failed.get('error', '')}")
            else:
                state = "missing"
        states[cell.id] = state
        grid[cell.method][cell.env][state] += 1
    kinds = {m.name: ("train" if m.trained else "policy") for m in campaign.methods}
    durations = durations_by_method(results)
    left, unknown = 0.0, 0
    for cell in cells:
        if states[cell.id] == "done":
            continue
        est = estimate_s(cell, durations, kinds)
        if est is None:
            unknown += 1
        else:
            left += est
    measured = [d for ds in durations.values() for d in ds]
    return {"grid": grid, "cells": states, "total": len(cells), "hours_left": left / 3600 if measured else None,
            "unknown": unknown, "notes": notes, "durations": durations}  # fmt: skip


def format_status(campaign: Campaign, status: dict[str, Any]) -> str:
    """The grid as text: one row per method, one column per scenario, ``done/running/missing/failed`` counts."""
    envs = list(campaign.scenarios)
    head = ["method"] + [f"S{i + 1} {e}" for i, e in enumerate(envs)]
    rows = [head]
    for method, by_env in status["grid"].items():
        rows.append([method] + ["/".join(str(by_env[e][s]) for s in STATES) for e in envs])
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = [f"{campaign.path}: {status['total']} cells -> {campaign.output}"]
    lines.append("cells per method x scenario: " + "/".join(STATES))
    lines += ["  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in rows]
    counts = {s: sum(1 for v in status["cells"].values() if v == s) for s in STATES}
    lines.append("total: " + ", ".join(f"{counts[s]} {s}" for s in STATES))
    for method, ds in status["durations"].items():
        lines.append(f"measured: {method} {sum(ds) / len(ds) / 3600:.3f} h per cell ({len(ds)} cells)")
    if status["hours_left"] is None:
        lines.append("estimated hours left: unknown (no cell finished yet)")
    else:
        extra = f" (+ {status['unknown']} cells of a kind not measured yet)" if status["unknown"] else ""
        lines.append(f"estimated hours left: {status['hours_left']:.2f} cell-hours{extra}")
    lines += status["notes"]
    return "\n".join(lines)
