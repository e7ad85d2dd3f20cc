"""scripts/plot_curves.py and scripts/best_scores.py on logs produced here, checked against the event files
read independently with tensorboard's EventAccumulator."""

from __future__ import annotations

import contextlib
import importlib.util
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

REPO = Path(__file__).resolve().parent.parent
SCRIPTS = REPO / "scripts"
METRICS = ("avg_reward_per_step", "collision_rate", "success_rate")
RUNS = [("ddpg", "irp-obstacles-v0", 0), ("ddpg", "irp-obstacles-v0", 1), ("ddpg_control", "irp-obstacles-v0", 0),
        ("ddpg", "irp-traffic-v0", 0)]  # fmt: skip


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> Path:
    from sb3_irp import train

    folder = tmp_path_factory.mktemp("reporting") / "logs"
    for algo, env, seed in RUNS:
        train.main(
            ["--algo", algo, "--env", env, "--seed", str(seed), "-f", str(folder), "-n", "300", "--log-interval", "1",
             "--eval-freq", "150", "--eval-episodes", "1", "-params", "learning_starts:250", "batch_size:16",
             "buffer_size:1000"]
        )  # fmt: skip
    return folder


def load_script(name: str):
    spec = importlib.util.spec_from_file_location(name.removesuffix(".py"), SCRIPTS / name)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def script(name: str, *args: str) -> str:
    """Run a script's main() in this process (the scripts' imports cost seconds per subprocess); its stdout."""
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        assert load_script(name).main(list(args)) == 0
    return buffer.getvalue()


def events(run_dir: Path) -> dict[str, list[tuple[int, float]]]:
    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    acc.Reload()
    return {t: [(e.step, e.value) for e in acc.Scalars(t)] for t in acc.Tags()["scalars"]}


def direct_best(run_dir: Path, family: str, min_episodes: int = 0) -> dict[str, float]:
    data = events(run_dir)
    counts = dict(data.get("rollout/metrics_episodes", []))
    best = {}
    for metric in METRICS:
        points = data[f"{family}/{metric}"]
        if family == "rollout" and min_episodes:
            kept = [v for s, v in points if counts.get(s, 0) >= min_episodes]
            points = [(0, v) for v in kept] or points
        values = [v for _, v in points]
        best[metric] = min(values) if metric == "collision_rate" else max(values)
    return best


def fmt(metric: str, value: float) -> str:
    return f"{value:.4f}" if metric == "avg_reward_per_step" else f"{100 * value:.2f}%"


@pytest.mark.parametrize("family", ["rollout", "eval"])
def test_best_scores_equal_the_event_files(logs, tmp_path, family):
    out_json, out_md = tmp_path / "best.json", tmp_path / "best.md"
    script("best_scores.py", str(logs), "--family", family, "--min-episodes", "0", "--json", str(out_json), "-o", str(out_md))
    rows = {(r["env"], r["algo"]): r for r in json.loads(out_json.read_text())["rows"]}
    table = out_md.read_text()
    tb = logs / "tensorboard"
    for env, algo in {(e, a) for a, e, _ in RUNS}:
        row = rows[(env, algo)]
        run_dirs = sorted((tb / env).glob(f"{algo}_[0-9]*"))
        assert row["n"] == len(run_dirs) == sum(1 for a, e, _ in RUNS if (a, e) == (algo, env))
        assert sorted(row["seeds"]) == sorted(s for a, e, s in RUNS if (a, e) == (algo, env))
        assert [Path(p).resolve() for p in row["runs"]] == [d.resolve() for d in run_dirs]
        direct = [direct_best(d, family) for d in run_dirs]
        for metric in METRICS:
            expected = [b[metric] for b in direct]
            assert row["per_seed"][metric] == pytest.approx(expected, abs=1e-12), (env, algo, metric)
            assert row["mean"][metric] == pytest.approx(np.mean(expected), abs=1e-12)
            ci = row["ci"][metric]
            if len(expected) == 1:
                assert ci is None
            else:
                assert ci[0] <= np.mean(expected) + 1e-12 and np.mean(expected) <= ci[1] + 1e-12
                assert min(expected) - 1e-12 <= ci[0] and ci[1] <= max(expected) + 1e-12
        # the Markdown cell shows the same numbers
        line = next(ln for ln in table.splitlines() if f"(`{algo}`)" in ln and f"`{env}`" in ln)
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert cells[2] == str(len(run_dirs))
        for i, metric in enumerate(METRICS):
            ours = cells[3 + 2 * i]
            assert ours.startswith(fmt(metric, np.mean([b[metric] for b in direct])))
            assert ("[" in ours) == (len(run_dirs) > 1)
    # the paper's numbers beside ours, clearly labelled
    assert "Table 1 of the paper" in table
    obstacles_irp_up = next(ln for ln in table.splitlines() if "(`irp_up`)" in ln and "irp-obstacles-v0" in ln)
    assert "0.2297" in obstacles_irp_up and "5.68%" in obstacles_irp_up and "93.86%" in obstacles_irp_up
    assert "| 0 |" in obstacles_irp_up  # no run of ours: n=0


def test_best_scores_window_filter(logs, tmp_path):
    out_json = tmp_path / "best.json"
    script("best_scores.py", str(logs), "--min-episodes", "2", "--json", str(out_json), "--envs", "irp-obstacles-v0")
    rows = {r["algo"]: r for r in json.loads(out_json.read_text())["rows"] if r["n"]}
    assert set(rows) == {"ddpg", "ddpg_control"}
    run_dirs = sorted((logs / "tensorboard" / "irp-obstacles-v0").glob("ddpg_[0-9]*"))
    for metric in METRICS:
        assert rows["ddpg"]["per_seed"][metric] == pytest.approx([direct_best(d, "rollout", 2)[metric] for d in run_dirs])
    # the default (a full window of 100 episodes) is never reached by these short runs: marked fallback
    stdout = script("best_scores.py", str(logs), "--envs", "irp-obstacles-v0")
    assert "*" in stdout and "window never filled" in stdout


@pytest.mark.parametrize("family", ["rollout", "eval"])
def test_plot_curves(logs, tmp_path, family):
    import matplotlib.image as mpimg

    out = tmp_path / f"curves_{family}.png"
    stdout = script("plot_curves.py", str(logs), "-o", str(out), "--family", family, "--smooth", "0.3", "--band", "minmax")
    assert f"({len(RUNS)} runs)" in stdout
    image = mpimg.imread(out)
    # two scenario rows, three metric columns: taller than a single row would be, and not blank
    assert image.shape[0] > 500 and image.shape[1] > 900 and image.std() > 0.01


def test_plot_curves_of_any_logged_tags(logs, tmp_path, capsys):
    """``--tags``: one column per scalar; runs without the tag are left out, an unknown tag is an error."""
    import matplotlib.image as mpimg

    out = tmp_path / "losses.png"
    stdout = script("plot_curves.py", str(logs), "-o", str(out), "--tags", "train/critic_loss", "--envs", "irp-obstacles-v0")
    assert "(3 runs)" in stdout  # the three scenario-1 runs
    image = mpimg.imread(out)
    assert image.shape[1] < 900 and image.std() > 0.01  # one column, not blank
    assert load_script("plot_curves.py").main([str(logs), "-o", str(out), "--tags", "train/no_such_tag"]) == 2
    assert "no train/no_such_tag curves under" in capsys.readouterr().err


def test_reporting_errors_on_empty_folder(tmp_path, capsys):
    assert load_script("plot_curves.py").main([str(tmp_path)]) == 2
    assert "no rollout/* curves under" in capsys.readouterr().err
    # as a command: exit status 2, one line
    proc = subprocess.run([sys.executable, str(SCRIPTS / "best_scores.py"), str(tmp_path)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"best_scores.py: error: no TensorBoard runs under {tmp_path}"


def test_labelled_log_folders_are_their_own_rows(logs, tmp_path):
    """``LABEL=PATH`` sets apart the runs under PATH (e.g. one algorithm with other hyperparameters)."""
    from sb3_irp.zoo.tblogs import parse_root

    ddpg_runs = sorted((logs / "tensorboard" / "irp-obstacles-v0").glob("ddpg_[0-9]*"))
    assert len(ddpg_runs) == 2
    out_json = tmp_path / "best.json"
    # the labelled root comes first, so its run is not counted again under the plain root
    script("best_scores.py", f"variant={ddpg_runs[1]}", str(logs), "--min-episodes", "0", "--json", str(out_json))
    rows = {(r["env"], r["algo"]): r for r in json.loads(out_json.read_text())["rows"] if r["n"]}
    variant, plain = rows[("irp-obstacles-v0", "variant")], rows[("irp-obstacles-v0", "ddpg")]
    assert [Path(p).resolve() for p in variant["runs"]] == [ddpg_runs[1].resolve()]
    assert [Path(p).resolve() for p in plain["runs"]] == [ddpg_runs[0].resolve()]
    assert variant["per_seed"]["success_rate"] == pytest.approx([direct_best(ddpg_runs[1], "rollout")["success_rate"]])
    out = tmp_path / "curves.png"
    stdout = script("plot_curves.py", f"variant={ddpg_runs[1]}", str(logs), "-o", str(out), "--envs", "irp-obstacles-v0")
    assert out.stat().st_size > 0 and str(out) in stdout
    # an existing folder whose name has a "=" stays a plain path; an empty label or path is an error
    odd = tmp_path / "a=b"
    odd.mkdir()
    assert parse_root(str(odd)) == (None, odd)
    for bad in ("=logs", "label="):
        with pytest.raises(ValueError, match="LABEL=PATH"):
            parse_root(bad)


def test_best_scores_groups_runs_by_seed():
    """Two runs of seed 0 (e.g. a run and its resume) are one seed, their mean, with a warning; n counts seeds."""
    from sb3_irp.zoo.tblogs import Run

    module = load_script("best_scores.py")

    def run(name: str, seed: int, success: float) -> Run:
        steps = np.array([100, 200])
        scalars = {f"rollout/{m}": (steps, np.array([0.0, success])) for m in METRICS}
        scalars["rollout/metrics_episodes"] = (steps, np.array([100.0, 100.0]))
        return Run(Path(name), "ddpg", "irp-obstacles-v0", seed=seed, window=100, scalars=scalars)

    runs = [run("a", 0, 0.2), run("b", 0, 0.4), run("c", 1, 0.9)]
    with pytest.warns(UserWarning, match=r"2 runs of seed 0 \(a, b\) count as one seed"):
        rows = module.compute(runs, "rollout", None, reps=200, size=0.95)
    row = next(r for r in rows if r["algo"] == "ddpg" and r["env"] == "irp-obstacles-v0")
    assert row["n"] == 2 and row["seeds"] == [0, 1] and row["duplicate_seeds"] == ["0"]
    assert row["per_seed"]["success_rate"] == pytest.approx([0.3, 0.9])


def test_best_scores_interval_is_the_same_on_every_run_and_follows_its_seed():
    """rliable resamples with NumPy's global RNG: bootstrap_ci seeds it, so the interval depends on ``seed``
    alone, not on whatever the global state was before the call, and leaves that state as it found it."""
    best = load_script("best_scores.py")
    values = [0.1, 0.4, 0.2, 0.9]
    runs = []
    for draw in (1, 2):
        np.random.seed(draw)
        runs.append(best.bootstrap_ci(values, 300, 0.95))
        assert np.random.rand() == np.random.RandomState(draw).rand()
    assert runs[0] == runs[1] and runs[0] != best.bootstrap_ci(values, 300, 0.95, seed=1)
