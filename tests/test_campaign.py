"""The campaign runner: cells, hashes, one-line errors, a tiny campaign on a local pool and on Ray (identical results),
resume after an interruption, corrupt and stale result files, --max-hours, Ctrl-C; and the table script."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml

from sb3_irp.campaign import expand_cells, load_campaign
from sb3_irp.campaign.__main__ import main
from sb3_irp.campaign.cells import CURVE_COLUMNS, curve_csv, curve_of, curve_path, read_curve_csv, result_path
from sb3_irp.campaign.runner import estimate_s, git_commit

REPO = Path(__file__).resolve().parent.parent
HAVE_RAY = importlib.util.find_spec("ray") is not None
ENV = "irp-obstacles-v0"
# a few hundred steps, 50 gradient steps on batches of 16 with [16, 16] nets, 2 evaluation episodes
TINY = {"learning_starts": 150, "batch_size": 16, "buffer_size": 1000, "policy_kwargs": "dict(net_arch=[16, 16])"}


# the seed-0 ddpg models are kept (one per scenario)
KEEP = {"methods": ["ddpg"], "seed": 0, "folder": "models"}


def kept_models_ok(root: Path) -> None:
    """``root/models`` holds exactly the seed-0 ddpg model, complete, and its result file points to it."""
    from sb3_irp.campaign.worker import saved_num_timesteps

    assert sorted(p.name for p in (root / "models").iterdir()) == [f"ddpg-{ENV}.zip"]
    assert saved_num_timesteps(root / "models" / f"ddpg-{ENV}.zip") == 200
    for path in sorted((root / "out" / "cells").glob("*/*/seed*.json")):
        data = json.loads(path.read_text())
        keeps = data["cell"]["method"] == "ddpg" and data["cell"]["seed"] == 0
        assert ("model" in data) == keeps, path
        if keeps:
            assert (path.parent / data["model"]).resolve() == (root / "models" / f"ddpg-{ENV}.zip").resolve()
        # committed files name no folder of the machine that ran the cell
        assert str(root) not in path.read_text(), path
        assert not os.path.isabs(data["evaluation"]["model"]), path
    with zipfile.ZipFile(root / "models" / f"ddpg-{ENV}.zip") as kept:
        assert str(root).encode() not in kept.read("data")
        assert json.loads(kept.read("data"))["tensorboard_log"] is None


def write_campaign(path: Path, output: str, **changes) -> Path:
    data = {
        "output": output,
        "methods": {"ddpg_control": {"algo": "ddpg_control", "params": TINY}, "ddpg": {"algo": "ddpg", "params": TINY}},
        "scenarios": [ENV],
        "seeds": [0, 1],
        "budget": {"n_timesteps": 200},
        "evaluation": {"episodes": 2, "seed": 20000},
    }
    data.update(changes)
    path.write_text(yaml.safe_dump(data))
    return path


def metrics_of(out: Path) -> dict[str, tuple]:
    """What must be identical between runs: every cell's evaluation (paths aside) and learning curve."""
    found = {}
    for path in sorted((out / "cells").glob("*/*/seed*.json")):
        data = json.loads(path.read_text())
        ev = {k: v for k, v in data["evaluation"].items() if k not in ("model", "output")}
        curve = read_curve_csv(curve_of(path))
        found[str(path.relative_to(out))] = (data["hash"], json.dumps(ev, sort_keys=True), json.dumps(curve))
    return found


@pytest.fixture(scope="module")
def local_run(tmp_path_factory) -> tuple[Path, Path]:
    """The tiny campaign (2 methods x 1 scenario x 2 seeds) run uninterrupted on a local pool of 2 workers."""
    root = tmp_path_factory.mktemp("campaign")
    yml = write_campaign(root / "tiny.yml", "out", models=KEEP)
    assert main(["run", str(yml), "--workers", "2"]) == 0
    return yml, root / "out"


# ------------------------------------------------------------------------------------------------ cells
def test_cells_seed_major_and_hashes(tmp_path):
    methods = {"ddpg": {"algo": "ddpg"}, "rp": {"algo": "rp", "params": ["horizon:2.0"]}, "zero": {"policy": "zero"}}
    campaign = load_campaign(write_campaign(tmp_path / "c.yml", "out", methods=methods, seeds=[3, 1, 2],
                                            scenarios=[ENV, "irp-traffic-v0"]))  # fmt: skip
    cells = expand_cells(campaign)
    # seed-major in the file's seed order; every method of a seed before the next seed; a policy once per scenario
    assert [c.seed for c in cells] == [3] * 6 + [1] * 4 + [2] * 4
    assert [(c.env, c.method) for c in cells[:6]] == [(e, m) for e in (ENV, "irp-traffic-v0") for m in ("ddpg", "rp", "zero")]
    assert len({c.hash for c in cells}) == len(cells)
    rp = next(c for c in cells if c.method == "rp")
    assert rp.definition["params"] == {"horizon": 2.0} and rp.definition["hyperparams"]["horizon"] == 2.0
    from sb3_irp.zoo import config_path

    yaml_gamma = yaml.safe_load(config_path("rp").read_text())[ENV]["gamma"]
    assert rp.definition["hyperparams"]["gamma"] == yaml_gamma  # the zoo YAML's defaults are part of the definition
    again = expand_cells(load_campaign(tmp_path / "c.yml"))
    assert [c.hash for c in again] == [c.hash for c in cells]
    other = write_campaign(tmp_path / "d.yml", "out", methods=methods, seeds=[3, 1, 2], scenarios=[ENV, "irp-traffic-v0"],
                           evaluation={"episodes": 3})  # fmt: skip
    changed = expand_cells(load_campaign(other))
    assert not {c.hash for c in changed} & {c.hash for c in cells}
    assert changed[0].definition["evaluation"] == {"episodes": 3, "seed": 10000}  # the test protocol's first seed


def test_a_changed_env_default_makes_every_cell_of_the_scenario_stale(tmp_path, monkeypatch):
    """The scenario's default env config is part of every cell's definition, trained or reference: a changed
    benchmark key (here the reward's lateral weight) gives new hashes for that scenario and only for it."""
    import envs.scenarios

    methods = {"rp": {"algo": "rp"}, "lattice": {"policy": "lattice"}}
    path = write_campaign(tmp_path / "c.yml", "out", methods=methods, seeds=[0], scenarios=[ENV, "irp-traffic-v0"])
    before = {c.id: c.hash for c in expand_cells(load_campaign(path))}
    assert all(c.definition["env_defaults"]["reward"]["d"] == -0.1 for c in expand_cells(load_campaign(path)))
    original = envs.scenarios.ObstaclesEnv.default_config.__func__

    def changed(cls):
        config = original(cls)
        config["reward"] = {**config["reward"], "d": -0.05}
        return config

    monkeypatch.setattr(envs.scenarios.ObstaclesEnv, "default_config", classmethod(changed))
    after = {c.id: c.hash for c in expand_cells(load_campaign(path))}
    assert after.keys() == before.keys()
    stale = {i for i in before if before[i] != after[i]}
    assert stale == {i for i in before if ENV in i} and len(stale) == 2


def test_estimates_by_method_then_kind():
    from sb3_irp.campaign.cells import Cell

    cell = Cell("rp", ENV, 0, {"kind": "train"})
    kinds = {"rp": "train", "ddpg": "train", "zero": "policy"}
    assert estimate_s(cell, {}, kinds) is None
    assert estimate_s(cell, {"zero": [5.0]}, kinds) is None  # another kind does not count
    assert estimate_s(cell, {"ddpg": [10.0, 20.0], "zero": [1.0]}, kinds) == 15.0
    assert estimate_s(cell, {"ddpg": [10.0], "rp": [100.0, 200.0]}, kinds) == 150.0


BAD = [
    ({"methodz": {}}, "methodz: unknown key"),
    ({"methods": {"x": {"algo": "sac"}}}, "methods.x.algo: unknown algo 'sac'"),
    ({"methods": {"x": {"algo": "ddpg", "params": {"horizon": 2.0}}}}, "methods.x.params"),
    ({"methods": {"x": {"algo": "ddpg", "colour": 1}}}, "methods.x.colour: unknown key"),
    ({"methods": {"x": {"policy": "genius"}}}, "methods.x.policy: unknown policy 'genius'"),
    ({"methods": {"x": {"algo": "ddpg", "params": {"batch_size": -5}}}}, "methods.x.params"),
    ({"scenarios": ["irp-traffic-v9"]}, "scenarios[0]"),
    ({"seeds": [0, -1]}, "seeds[1]: must be at least 0"),
    ({"seeds": [0, 0]}, "seeds: a seed is listed twice"),
    ({"seeds": "0-4"}, "seeds: must be a non-empty list"),
    ({"budget": {"n_timesteps": 0}}, "budget.n_timesteps: must be at least 1"),
    ({"budget": {"n_timesteps": 2.5}}, "budget.n_timesteps: must be an integer"),
    ({"evaluation": {"episodes": 0}}, "evaluation.episodes: must be at least 1"),
    ({"models": {"methods": ["sac"], "seed": 0, "folder": "m"}}, "models.methods[0]: 'sac' is not a trained method"),
    ({"models": {"methods": ["ddpg"], "seed": 7, "folder": "m"}}, "models.seed: 7 is not one of the campaign's seeds"),
    ({"models": {"methods": ["ddpg"], "seed": 0}}, "models.folder: missing"),
    ({"models": {"methods": ["ddpg"], "seed": 0, "folder": "m", "every": 1}}, "models.every: unknown key"),
]


def test_commit_is_dirty_for_changed_code_not_for_changed_results(tmp_path):
    def git(*args) -> str:
        return subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True, text=True).stdout

    git("init", "-q")
    (tmp_path / "code.py").write_text("x = 1\n")
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "runs.tsv").write_text("a\n")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init")
    head = git("rev-parse", "HEAD").strip()
    assert git_commit(tmp_path) == head
    (tmp_path / "results" / "runs.tsv").write_text("a\nb\n")  # a run appended a row: same code
    assert git_commit(tmp_path) == head
    git("checkout", "--", "results")
    (tmp_path / "code.py").write_text("x = 2\n")
    assert git_commit(tmp_path) == head + "-dirty"
    assert git_commit(tmp_path / "results") == head + "-dirty"  # the whole checkout counts, from any folder in it


def test_each_cell_records_the_commit_checked_out_when_it_started(tmp_path, monkeypatch):
    """A commit made while a campaign runs is the code of the cells started after it (each imports the checkout
    afresh), so it is what their result files must name."""
    import sb3_irp.campaign.runner as runner

    calls = iter(f"commit{i}" for i in range(100))
    monkeypatch.setattr(runner, "git_commit", lambda root=None: next(calls))
    yml = write_campaign(tmp_path / "c.yml", "out", methods={"zero": {"policy": "zero"}},
                         scenarios=[ENV, "irp-traffic-v0"])  # fmt: skip
    assert main(["run", str(yml), "--workers", "1"]) == 0
    commits = [json.loads(p.read_text())["commit"] for p in sorted((tmp_path / "out" / "cells").rglob("seed*.json"))]
    assert sorted(commits) == ["commit0", "commit1"]


@pytest.mark.parametrize("change, expected", BAD, ids=[b[1].split(":")[0] for b in BAD])
def test_bad_campaign_files_one_line_errors(tmp_path, capsys, change, expected):
    yml = write_campaign(tmp_path / "bad.yml", "out", **change)
    with pytest.raises(SystemExit) as exc:
        main(["status", str(yml)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("sb3_irp.campaign: error: ") and expected in err[0], err


def test_missing_file_and_missing_key(tmp_path, capsys):
    for argv, expected in ((["status", str(tmp_path / "nope.yml")], "campaign file not found"),
                           (["run", str(tmp_path / "m.yml")], "budget: missing")):  # fmt: skip
        data = yaml.safe_load(write_campaign(tmp_path / "m.yml", "out").read_text())
        del data["budget"]
        (tmp_path / "m.yml").write_text(yaml.safe_dump(data))
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2 and expected in capsys.readouterr().err


def test_max_hours_zero_starts_nothing(tmp_path, capsys):
    yml = write_campaign(tmp_path / "c.yml", "out")
    assert main(["run", str(yml), "--max-hours", "0"]) == 0
    assert not list((tmp_path / "out").rglob("seed*.json"))
    assert "4 cell(s) not started" in capsys.readouterr().out


# ------------------------------------------------------------------------------------------------ runs
def test_local_run_writes_complete_cells(local_run):
    yml, out = local_run
    campaign = load_campaign(yml)
    cells = expand_cells(campaign)
    for cell in cells:
        data = json.loads(result_path(out, cell).read_text())
        assert data["hash"] == cell.hash and data["cell"] == cell.definition
        assert data["commit"] != "" and data["duration_s"] > data["train_s"] > 0
        assert data["evaluation"]["episodes"] == 2 and data["evaluation"]["seeds"] == [20000, 20001]
        assert "curve" not in data  # the curve is in the CSV alone
        csv_path = result_path(out, cell).with_name(f"seed{cell.seed}.curve.csv")
        csv = csv_path.read_text().splitlines()
        assert csv[0] == "env_steps,avg_reward_per_step,collision_rate,success_rate,metrics_episodes"
        curve = read_curve_csv(csv_path)
        assert curve["env_steps"] and max(curve["env_steps"]) <= 200 and len(csv) == 1 + len(curve["env_steps"])
        assert all(0.0 <= v <= 1.0 for v in curve["success_rate"]) and curve["metrics_episodes"][-1] >= 1
    assert not list(out.rglob("*.tmp-*"))
    assert (out / ".gitignore").read_text().count("scratch/") == 1
    kept_models_ok(out.parent)
    # a re-run finds everything done and starts nothing
    report_lines = subprocess_free_rerun(yml)
    assert "0 to run" in report_lines


def subprocess_free_rerun(yml: Path) -> str:
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["run", str(yml), "--workers", "2"]) == 0
    return buf.getvalue()


def test_status_and_changed_definition(local_run, tmp_path, capsys):
    yml, out = local_run
    assert main(["status", str(yml)]) == 0
    text = capsys.readouterr().out
    assert "ddpg_control  0/0/2/0" not in text and "total: 4 done, 0 running, 0 missing, 0 failed" in text
    assert "measured: ddpg" in text and "estimated hours left: 0.00" in text
    # the same output folder, ddpg's batch size changed: its two cells are stale (run again), ddpg_control's are done
    methods = {
        "ddpg_control": {"algo": "ddpg_control", "params": TINY},
        "ddpg": {"algo": "ddpg", "params": {**TINY, "batch_size": 8}},
    }
    changed = write_campaign(yml.parent / "changed.yml", "out", methods=methods)
    assert main(["status", str(changed)]) == 0
    text = capsys.readouterr().out
    assert "ddpg_control  2/0/0/0" in text and "ddpg          0/0/2/0" in text and text.count("stale: ") == 2
    assert main(["run", str(changed), "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert text.count("would run ddpg/") == 2 and "would run ddpg_control" not in text


def test_a_result_without_its_curve_is_corrupt(local_run, tmp_path):
    from sb3_irp.campaign.cells import CORRUPT, DONE, cell_state

    yml, out = local_run
    cells = expand_cells(load_campaign(yml))
    copy = tmp_path / "out"
    shutil.copytree(out / "cells", copy / "cells")
    assert [cell_state(copy, c).state for c in cells] == [DONE] * len(cells)
    curve_path(copy, cells[2]).unlink()
    state = cell_state(copy, cells[2])
    assert state.state == CORRUPT and "has no learning curve beside it" in state.detail
    assert [cell_state(copy, c).state for c in cells[:2] + cells[3:]] == [DONE] * (len(cells) - 1)


def test_resume_corrupt_and_ray_equal_uninterrupted(local_run, tmp_path, capsys):
    """An interrupted campaign (one cell finished, one result file corrupt, two never run) resumed on a local Ray
    instance (on the local pool without ray) gives exactly the uninterrupted local run's results."""
    yml, out = local_run
    again = write_campaign(tmp_path / "again.yml", "out", models=KEEP)
    cells = expand_cells(load_campaign(again))
    kept, corrupt = cells[1], cells[0]  # ddpg_control and ddpg at seed 0: the kept model is re-made by the resume
    result_path(tmp_path / "out", kept).parent.mkdir(parents=True)
    shutil.copy(result_path(out, kept), result_path(tmp_path / "out", kept))
    shutil.copy(curve_path(out, kept), curve_path(tmp_path / "out", kept))
    result_path(tmp_path / "out", corrupt).parent.mkdir(parents=True, exist_ok=True)
    result_path(tmp_path / "out", corrupt).write_text(result_path(out, corrupt).read_text()[:100])  # truncated
    before = result_path(tmp_path / "out", kept).stat().st_mtime_ns
    flags = ["--ray", "local"] if HAVE_RAY else []
    assert main(["run", str(again), "--workers", "2", *flags]) == 0
    text = capsys.readouterr().out
    assert "3 to run" in text and f"corrupt: {result_path(tmp_path / 'out', corrupt)}" in text
    assert result_path(tmp_path / "out", kept).stat().st_mtime_ns == before  # a done cell is not run again
    assert metrics_of(tmp_path / "out") == metrics_of(out)
    kept_models_ok(tmp_path)  # the re-run seed-0 ddpg cell's model came back from its (Ray) worker
    if not HAVE_RAY:
        pytest.skip("ray not installed: resumed on the local pool only (pip install -e '.[cluster]')")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_ctrl_c_stops_cleanly(tmp_path, sig):
    """Ctrl-C, and SIGTERM (``kill``, a batch system's stop) alike, stop the running cell and write nothing."""
    yml = write_campaign(tmp_path / "c.yml", "out", budget={"n_timesteps": 100000})
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    # a terminal's Ctrl-C: SIGINT at its default disposition in the child (a shell's background job, such as a CI
    # script run with `&`, starts its children with SIGINT ignored, and Python then installs no KeyboardInterrupt)
    proc = subprocess.Popen([sys.executable, "-m", "sb3_irp.campaign", "run", str(yml), "--workers", "1"], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if "start " in line:
            break
    time.sleep(8.0)  # the worker is importing or training
    proc.send_signal(sig)
    rest, _ = proc.communicate(timeout=60)
    text = "".join(lines) + rest
    assert proc.returncode == 130, text
    assert "interrupted: 0/4 cells done (0 in this run); 1 running cell(s) stopped" in text
    assert not list((tmp_path / "out").rglob("seed*.json")) and not list((tmp_path / "out").rglob("*.tmp-*"))


# ------------------------------------------------------------------------------------------------ table
def _synthetic(out: Path) -> None:
    """Cells of 5 methods + a reference policy on 2 scenarios x 3 seeds; irp_up better than irp on every seed; rp
    misses seed 2 of scenario 2."""
    envs, seeds = [ENV, "irp-traffic-v0"], [0, 1, 2]
    methods = {"ddpg_control": {"algo": "ddpg_control"}, "ddpg": {"algo": "ddpg"}, "rp": {"algo": "rp"},
               "irp": {"algo": "irp"}, "irp_up": {"algo": "irp_up"}, "zero": {"policy": "zero"}}  # fmt: skip
    cells = []
    rank = {m: i for i, m in enumerate(methods)}
    for seed in seeds:
        for env in envs:
            for method, spec in methods.items():
                if "policy" in spec and seed > 0:
                    continue
                cells.append({"method": method, "env": env, "seed": seed, "hash": "x"})
                if method == "rp" and env == "irp-traffic-v0" and seed == 2:
                    continue
                success = 0.1 * rank[method] + 0.02 * seed
                steps = list(range(0, 1000, 100))
                data = {
                    "hash": "x",
                    "cell": {"method": method, "env": env, "seed": seed, "kind": "policy" if "policy" in spec else "train"},
                    "evaluation": {
                        "success_rate": success,
                        "collision_rate": 1 - success,
                        "avg_reward_per_step": success / 4,
                        "timeout_rate": 0.01 * seed,
                        "offroad_rate": 0.0,
                        "off_lane_at_goal_rate": 0.0,
                    },
                }
                trained = "policy" not in spec
                curve = {"env_steps": steps if trained else [],
                         "avg_reward_per_step": [success / 4 * s / 900 for s in steps] if trained else [],
                         "collision_rate": [1 - success * s / 900 for s in steps] if trained else [],
                         "success_rate": [success * s / 900 for s in steps] if trained else [],
                         "metrics_episodes": [float(s // 50) for s in steps] if trained else []}  # fmt: skip
                path = out / "cells" / method / env / f"seed{seed}.json"
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(json.dumps(data))
                path.with_name(f"seed{seed}.curve.csv").write_text(curve_csv(curve))
    info = {"methods": methods, "scenarios": envs, "seeds": seeds, "cells": cells}
    (out / "grids").mkdir()
    (out / "grids" / "synthetic.json").write_text(json.dumps(info))
    (out / "cells" / "irp" / ENV / "seed9.json").write_text("{not json")


def test_curve_csv_round_trips_exactly_and_names_a_bad_file(tmp_path):
    curve = {"env_steps": [63, 143, 30000], "avg_reward_per_step": [0.1974542737007141, -1e-17, float("nan")],
             "collision_rate": [0.0, 1 / 3, 0.5], "success_rate": [1.0, 2 / 3, 0.25],
             "metrics_episodes": [1.0, 2.0, 400.0]}  # fmt: skip
    path = tmp_path / "seed0.curve.csv"
    path.write_text(curve_csv(curve))
    back = read_curve_csv(path)
    assert list(back) == list(CURVE_COLUMNS) and back["env_steps"] == [63, 143, 30000]
    assert back["collision_rate"] == curve["collision_rate"] and back["success_rate"] == curve["success_rate"]
    assert back["avg_reward_per_step"][:2] == curve["avg_reward_per_step"][:2] and np.isnan(back["avg_reward_per_step"][2])
    assert read_curve_csv(tmp_path / "missing.csv") == {c: [] for c in CURVE_COLUMNS}
    path.write_text(curve_csv(curve).replace("\n143,", "\n143,0.5,"))
    with pytest.raises(ValueError, match=r"seed0.curve.csv:3: 6 values, expected 5"):
        read_curve_csv(path)


def test_campaign_table_on_synthetic_cells(tmp_path):
    spec = importlib.util.spec_from_file_location("campaign_table", REPO / "scripts" / "campaign_table.py")
    table = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(table)
    _synthetic(tmp_path)
    assert table.main([str(tmp_path), "--reps", "200"]) == 0
    full = (tmp_path / "table1.md").read_text()
    glance, text = full.split("\n## Scenario 1", 1)
    # at a glance: seed means of success (collision), the seeds done; rp has 2 of 3 seeds on scenario 2
    assert "| Baseline 2 (`ddpg`) | 12.0 (88.0) · 3 | 12.0 (88.0) · 3 |" in glance
    assert "| RP (`rp`) | 22.0 (78.0) · 3 | 21.0 (79.0) · 2 |" in glance and "| `zero` | 50.0 (50.0) · 1 |" in glance
    # how the other episodes end: time-out 0.01 * seed -> 1.0 % over seeds 0-2, 0.5 % over rp's seeds 0-1
    failures = full.split("## How the other episodes end", 1)[1].split("\n## ", 1)[0]
    assert "| Baseline 2 (`ddpg`) | 1.0 (0.0, 0.0) · 3 | 1.0 (0.0, 0.0) · 3 | 1.0 (0.0, 0.0) |" in failures
    assert "| RP (`rp`) | 1.0 (0.0, 0.0) · 3 | 0.5 (0.0, 0.0) · 2 | 0.8 (0.0, 0.0) |" in failures
    rows = {line.split(" | ")[0].lstrip("| "): line for line in text.splitlines() if line.startswith("| ")}
    # Baseline 2 on scenario 1: success 0.10, 0.12, 0.14 over seeds -> mean 12.0 %, IQM 12.0 %, the paper's 70.95 %
    lines = [line for line in text.splitlines() if line.startswith("| Baseline 2 (`ddpg`)")]
    assert lines[0].split(" | ")[1] == "3/3" and lines[0].split(" | ")[2].startswith("12.0 [") and " 71.0 " in lines[0]
    rp_lines = [line for line in text.splitlines() if line.startswith("| RP (`rp`)")]
    assert rp_lines[1].split(" | ")[1] == "2/3 (missing)"
    assert "`zero` | 1/1 | 50.0 | 50.0 |" in text  # a reference policy: one run, no interval, no paper number
    # irp_up beats irp on every seed and scenario: P = 1 with a degenerate interval; collision (lower) as well
    poi = rows["IRP+UP vs IRP"].split(" | ")
    assert poi[1:4] == ["2", "3 / 3", "1.00 [1.00, 1.00]"] and poi[4].startswith("1.00")
    assert "| RP vs Baseline 2 | 2 | 2 / 3 |" in text  # on the seeds rp has in both scenarios
    assert "not a cell result" in text
    for name in ("fig5.png", "profile.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    assert np.isfinite(table.interval(np.array([[0.1], [0.2], [0.3]]), "iqm", 100)[1])
    # the figure's curves come from the CSVs beside the result files; a CSV that does not parse is named
    results, notes = table.load_cells(tmp_path)
    ddpg = next(r for r in results if r["cell"]["method"] == "ddpg" and r["cell"]["env"] == ENV and r["cell"]["seed"] == 1)
    assert ddpg["curve"]["env_steps"] == list(range(0, 1000, 100)) and ddpg["curve"]["success_rate"][-1] == pytest.approx(0.12)
    (tmp_path / "cells" / "ddpg" / ENV / "seed1.curve.csv").write_text("steps,success\n1,2\n")
    results, notes = table.load_cells(tmp_path)
    assert any("seed1.curve.csv: header is not" in n for n in notes)
    assert next(r for r in results if r["cell"]["method"] == "ddpg" and r["cell"]["seed"] == 1)["curve"] == {}


def test_campaign_table_writes_the_readme_table_between_its_markers_and_refuses_a_readme_without_them(tmp_path):
    spec = importlib.util.spec_from_file_location("campaign_table", REPO / "scripts" / "campaign_table.py")
    table = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(table)
    _synthetic(tmp_path)
    (tmp_path / "cells" / "zero" / "irp-traffic-v0" / "seed0.json").unlink()  # zero now lacks scenario 2
    readme = tmp_path / "README.md"
    readme.write_text("# R\n\nprose before\n<!-- table1:start -->\n| old | table |\n<!-- table1:end -->\nprose after\n")
    assert table.main([str(tmp_path), "--reps", "50", "--readme", str(readme)]) == 0
    text = readme.read_text()
    assert text.startswith("# R\n\nprose before\n<!-- table1:start -->\n| method | scenario 1 | scenario 2 | mean of 2 |")
    assert text.endswith("\n<!-- table1:end -->\nprose after\n") and "| old | table |" not in text
    block = text.split("<!-- table1:start -->\n", 1)[1].split("\n<!-- table1:end -->", 1)[0]
    glance = (tmp_path / "table1.md").read_text().split("## At a glance\n\n", 1)[1].split("\n\n", 2)[1]
    assert block == glance  # the README's table is the table's
    rows = {line.split(" | ")[0].lstrip("| "): line for line in block.splitlines()}
    # success 0.1 * rank + 0.02 * seed: ddpg 12.0 % on both scenarios; rp 22.0 and 21.0 (two seeds) -> 21.5
    assert rows["Baseline 2 (`ddpg`)"].endswith("| 12.0 (88.0) · 3 | 12.0 (88.0) · 3 | 12.0 (88.0) |")
    assert rows["RP (`rp`)"].endswith("| 21.5 (78.5) |") and rows["`zero`"].endswith("| missing | missing |")
    for bad in ("no markers\n", "<!-- table1:end -->\n<!-- table1:start -->\n"):
        readme.write_text(bad)
        (tmp_path / "table1.md").unlink(missing_ok=True)
        assert table.main([str(tmp_path), "--reps", "50", "--readme", str(readme)]) == 2
        assert readme.read_text() == bad and not (tmp_path / "table1.md").exists()


def test_campaign_table_is_the_same_on_every_run_and_leaves_the_global_rng_alone(tmp_path):
    """rliable resamples with NumPy's global RNG whatever ``random_state`` it is given: the table must seed it
    itself, so that two runs on the same cells write the same intervals, and must restore it after."""
    spec = importlib.util.spec_from_file_location("campaign_table", REPO / "scripts" / "campaign_table.py")
    table = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(table)
    _synthetic(tmp_path)
    texts = []
    for draw in (1, 2):
        np.random.seed(draw)  # a different global state before each run
        text = table.build_table(tmp_path, *table.load_cells(tmp_path), 200)
        texts.append(text)
    assert texts[0] == texts[1]
    values = np.array([[0.1, 0.5], [0.2, 0.9], [0.6, 0.3], [0.4, 0.8]])
    np.random.seed(7)
    first = table.interval(values, "mean", 300)
    after = np.random.get_state()[1].copy()
    np.random.seed(7)
    expected_after = np.random.get_state()[1].copy()
    np.random.rand(5)
    assert table.interval(values, "mean", 300) == first and np.array_equal(after, expected_after)
    x, y = values[:3], values[1:] * 0.9
    assert table.probability_of_improvement(x, y, 300) == table.probability_of_improvement(x, y, 300)
    assert table.interval(values, "mean", 300, seed=1) != first  # the seed does pick the resamples


def test_campaign_figures_draw_every_method_of_the_paper_campaign_in_its_own_style():
    """13 rows (9 trained, 4 reference) are more than matplotlib's 10-colour cycle: no two may share a
    (colour, line style), the paper's five keep their curve colours, and an ``<algo>_paper`` row is its
    algorithm's colour dashed."""
    spec = importlib.util.spec_from_file_location("campaign_table", REPO / "scripts" / "campaign_table.py")
    table = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(table)
    from sb3_irp.zoo.plot_curves import COLORS

    methods = [m.name for m in load_campaign(REPO / "campaigns" / "paper.yml").methods]
    styles = table.method_styles(methods)
    assert len(methods) == 13 and len(set(styles.values())) == len(methods)
    assert all(styles[algo] == (color, "-") for algo, color in COLORS.items())
    assert styles["irp_up_paper"] == (COLORS["irp_up"], "--") and styles["ddpg_paper"] == (COLORS["ddpg"], "--")


def test_reference_campaign_cells_are_the_paper_campaigns_reference_cells():
    """campaigns/reference.yml runs the reference rows of campaigns/paper.yml into the same folder: its cells
    must have the same ids and hashes as paper.yml's reference cells, or paper.yml would run them again."""
    root = Path(__file__).resolve().parents[1] / "campaigns"
    paper, reference = load_campaign(root / "paper.yml"), load_campaign(root / "reference.yml")
    assert paper.output == reference.output
    policies = {m.name for m in paper.methods if not m.trained}
    paper_cells = {c.id: c.hash for c in expand_cells(paper) if c.method in policies}
    reference_cells = {c.id: c.hash for c in expand_cells(reference)}
    assert len(reference_cells) == 16 and reference_cells == paper_cells


def test_campaigns_sharing_an_output_keep_their_grids_and_the_table_expects_the_union(tmp_path):
    """Two campaign files into one folder (a reference-only file and a full one, as ``reference.yml`` and
    ``paper.yml``): each writes its own grid file, rewriting one does not drop the other, and the table's
    expected cells are the union (a cell in both counts once)."""
    from sb3_irp.campaign.runner import write_campaign_info

    spec = importlib.util.spec_from_file_location("campaign_table", REPO / "scripts" / "campaign_table.py")
    table = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(table)
    methods = {"ddpg": {"algo": "ddpg"}, "lattice": {"policy": "lattice"}}
    full = load_campaign(write_campaign(tmp_path / "full.yml", "out", methods=methods, seeds=[0, 1]))
    ref = load_campaign(write_campaign(tmp_path / "ref.yml", "out", methods={"lattice": {"policy": "lattice"}},
                                       scenarios=[ENV, "irp-traffic-v0"]))  # fmt: skip
    write_campaign_info(full, expand_cells(full))
    write_campaign_info(ref, expand_cells(ref))
    out = tmp_path / "out"
    assert sorted(p.name for p in (out / "grids").glob("*.json")) == ["full.json", "ref.json"]
    methods_seen, envs, expected = table.expected_grid(out, [])
    assert methods_seen == ["ddpg", "lattice"] and envs == [ENV, "irp-traffic-v0"]
    assert expected == {("ddpg", ENV): 2, ("lattice", ENV): 1, ("lattice", "irp-traffic-v0"): 1}
    write_campaign_info(full, expand_cells(full))  # a later run of the full campaign keeps the reference grid
    assert table.expected_grid(out, [])[2] == expected
