"""scripts/validation_table.py on synthetic study folders: means over seeds, t intervals, curves."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def load_script():
    spec = importlib.util.spec_from_file_location("validation_table", ROOT / "scripts" / "validation_table.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def write_cell(study: Path, label: str, env: str, seed: int, success: float, seconds: float, freq: int) -> None:
    out = study / label / env
    out.mkdir(parents=True, exist_ok=True)
    rates = dict(success_rate=success, collision_rate=1 - success, offroad_rate=0.0, timeout_rate=0.0)
    (out / f"seed{seed}.json").write_text(
        json.dumps({**rates, "off_lane_at_goal_rate": 0.0, "avg_reward_per_step": success / 2, "episodes": 30})
    )
    cmd = f"python -m sb3_irp.train --algo rp --env {env} --env-kwargs config:dict(policy_frequency={freq})"
    with (study / "runs.tsv").open("a") as f:
        f.write(f"2026-01-01T00:00:00Z\tabc1234\t{label}\t{env}\t{seed}\t30000\t{seconds}\t{cmd}\n")
    steps = np.arange(0, 3001, 1000)
    curve = "env_steps,driving_hours,avg_reward_per_step,collision_rate,success_rate\n" + "".join(
        f"{s},{s / freq / 3600:.4f},0.1,0.5,{success * s / 3000:.4f}\n" for s in steps
    )
    (out / f"seed{seed}_curve.csv").write_text(curve)


def test_means_intervals_and_outputs(tmp_path):
    vt = load_script()
    study = tmp_path / "study"
    for seed, success in zip((100, 101, 102), (0.5, 0.7, 0.9), strict=True):
        write_cell(study, "rp5", "irp-obstacles-v0", seed, success, 600.0, 5)
    write_cell(study, "rp10", "irp-obstacles-v0", 100, 0.2, 1200.0, 10)
    assert vt.main([str(study), "--figure", "only5", "rp5"]) == 0
    assert vt.plot_curves(study, tmp_path / "one.png", ["rp10"]) == ["rp10"]
    assert vt.plot_curves(study, tmp_path / "none.png", ["nope"]) == [] and not (tmp_path / "none.png").exists()
    assert (study / "only5.png").stat().st_size > 0
    table = {r["label"]: r for r in vt.rows(vt.load_cells(study), vt.read_runs(study))}
    r5 = table["rp5"]
    assert r5["seeds"] == 3 and r5["success_rate"] == pytest.approx(0.7)
    assert r5["policy_frequency"] == 5 and r5["n_timesteps"] == 30000 and r5["train_minutes"] == pytest.approx(10.0)
    half = 4.303 * 0.2 / math.sqrt(3)  # t(0.975, 2) * sample std / sqrt(n)
    assert r5["success_t95"] == pytest.approx((0.7 - half, min(1.0, 0.7 + half)), abs=1e-3)
    assert all(math.isnan(x) for x in table["rp10"]["success_t95"])  # one seed: no interval
    md = (study / "table.md").read_text()
    assert "| rp5 | irp-obstacles-v0 | 5 | 30000 | 3 | 70.0 [" in md and "50.0, 70.0, 90.0" in md
    assert (study / "curves.png").stat().st_size > 0
    assert (study / "table.csv").read_text().splitlines()[0].startswith("label,env,policy_frequency")


def test_policy_frequency_comes_from_the_evaluated_env_config(tmp_path):
    """A run trained at the zoo's 5 Hz without a ``policy_frequency=`` in its command: the frequency (hence
    the curves' driving hours) is the one its evaluation JSON records; without a JSON, the command's."""
    table = load_script()
    study = tmp_path / "period"
    write_cell(study, "zoo", "irp-traffic-v0", 100, 0.5, 600.0, 10)
    result = study / "zoo" / "irp-traffic-v0" / "seed100.json"
    data = json.loads(result.read_text())
    result.write_text(json.dumps({**data, "env_kwargs": {"config": {"policy_frequency": 5}}}))
    assert table.read_runs(study)[("zoo", "irp-traffic-v0", 100)]["policy_frequency"] == 5
    result.unlink()
    assert table.read_runs(study)[("zoo", "irp-traffic-v0", 100)]["policy_frequency"] == 10
    assert table.policy_frequency(result, "python -m sb3_irp.train --algo rp") == 10


def test_an_evaluation_only_label_takes_the_budget_of_the_run_that_trained_its_model(tmp_path):
    """A model re-evaluated under another label (not in ``runs.tsv``): the table gives it the budget of the
    ``runs.tsv`` row whose ``-f`` folder holds the model (not a checkpoint row's, not another label's whose name
    is a prefix), the frequency of its own evaluation JSON, and no training minutes."""
    vt = load_script()
    study = tmp_path / "period"
    for label, freq in (("rp5", 5), ("irp5", 10)):
        write_cell(study, label, "irp-traffic-v0", 100, 0.5, 600.0, freq)
    with (study / "runs.tsv").open("a") as f:
        f.write("2026-01-01T00:00:00Z\tabc1234\trp5@10000\tirp-traffic-v0\t100\t10000\tnan\t"
                "python -m sb3_irp.evaluate --model logs/rp5/rp/x/rl_model_10000_steps.zip\n")  # fmt: skip
    lines = (study / "runs.tsv").read_text().splitlines()
    lines = [line.replace("--algo rp ", "--algo rp -f logs/rp5 ") if "\trp5\t" in line else line for line in lines]
    lines = [line.replace("--algo rp ", "--algo rp -f logs/irp5 ") if "\tirp5\t" in line else line for line in lines]
    lines = [line.replace("\t30000\t", "\t20000\t") if "\tirp5\t" in line else line for line in lines]
    (study / "runs.tsv").write_text("\n".join(lines) + "\n")
    out = study / "rp5_alone" / "irp-traffic-v0"
    out.mkdir(parents=True)
    data = json.loads((study / "rp5" / "irp-traffic-v0" / "seed100.json").read_text())
    data.update(model="logs/rp5/rp/irp-traffic-v0_1/irp-traffic-v0.zip", env_kwargs={"config": {"policy_frequency": 5}})
    (out / "seed100.json").write_text(json.dumps(data))
    table = {r["label"]: r for r in vt.rows(vt.load_cells(study), vt.read_runs(study))}
    alone = table["rp5_alone"]
    assert alone["n_timesteps"] == 30000 and alone["policy_frequency"] == 5 and math.isnan(alone["train_minutes"])
    data["model"] = "logs/irp5/rp/irp-traffic-v0_1/irp-traffic-v0.zip"
    (out / "seed100.json").write_text(json.dumps(data))
    assert vt.rows(vt.load_cells(study), vt.read_runs(study))[-1]["n_timesteps"] == 20000
    data["model"] = "elsewhere/model.zip"
    (out / "seed100.json").write_text(json.dumps(data))
    alone = {r["label"]: r for r in vt.rows(vt.load_cells(study), vt.read_runs(study))}["rp5_alone"]
    assert alone["n_timesteps"] is None and alone["policy_frequency"] is None


def test_paired_gains_on_common_seeds(tmp_path, capsys):
    """``--pair A B``: per scenario, the mean over the seeds both labels have of ``A - B`` with the paired t
    interval (not the difference of two unpaired means); a label with no common seed in a scenario gives no
    row; an unknown label is a one-line error."""
    vt = load_script()
    study = tmp_path / "study"
    for seed, a, b in ((100, 0.6, 0.5), (101, 0.9, 0.5), (102, 0.3, 0.2)):
        write_cell(study, "new", "irp-traffic-v0", seed, a, 600.0, 5)
        write_cell(study, "old", "irp-traffic-v0", seed, b, 600.0, 5)
    write_cell(study, "old", "irp-traffic-v0", 103, 0.0, 600.0, 5)  # not in "new": left out of the pairing
    write_cell(study, "new", "irp-overtake-v0", 100, 0.5, 600.0, 5)  # no "old" here: no row
    (gain,) = vt.paired_gains(vt.load_cells(study), "new", "old")
    assert gain["env"] == "irp-traffic-v0" and gain["seeds"] == [100, 101, 102]
    diffs = [0.1, 0.4, 0.1]
    half = 4.303 * float(np.std(diffs, ddof=1)) / math.sqrt(3)
    assert gain["success_rate"]["per_seed"] == pytest.approx(diffs)
    assert gain["success_rate"]["mean"] == pytest.approx(0.2)
    assert gain["success_rate"]["t95"] == pytest.approx((0.2 - half, 0.2 + half), abs=1e-3)
    assert gain["collision_rate"]["mean"] == pytest.approx(-0.2)  # the synthetic collision rate is 1 - success
    assert vt.main([str(study), "--pair", "new", "old"]) == 0
    out = capsys.readouterr().out
    assert "| irp-traffic-v0 | 100, 101, 102 | +20.0 [" in out and "+10.0 / +40.0 / +10.0" in out
    assert vt.main([str(study), "--pair", "new", "nope"]) == 2
    assert "unknown labels ['nope']" in capsys.readouterr().err


def test_missing_folder_is_a_one_line_error(tmp_path, capsys):
    vt = load_script()
    assert vt.main([str(tmp_path / "nope")]) == 2
    assert "no such folder" in capsys.readouterr().err
    study = tmp_path / "study"
    write_cell(study, "rp5", "irp-obstacles-v0", 100, 0.5, 600.0, 5)
    assert vt.main([str(study), "--figure", "f", "rp5", "typo"]) == 2
    assert "unknown: ['typo']" in capsys.readouterr().err and not (study / "f.png").exists()


def load_checkpoints_script():
    path = ROOT / "scripts" / "validation_checkpoints.py"
    spec = importlib.util.spec_from_file_location("validation_checkpoints", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_checkpoints_are_evaluated_once_into_their_own_label(tmp_path, capsys):
    """scripts/validation_checkpoints.py: the checkpoints below a run's budget (not the final one) are
    evaluated on the validation episodes into ``<label>@<n>``, with a runs.tsv row of budget ``n``; a second
    call evaluates nothing; a run without checkpoints is reported; the table lists the checkpoint label."""
    vc, vt = load_checkpoints_script(), load_script()
    study, logs = tmp_path / "study", tmp_path / "logs"
    for seed, success in ((100, 0.5), (101, 0.7)):
        write_cell(study, "irpup", "irp-traffic-v0", seed, success, 1500.0, 5)
    run = tmp_path / "run100"
    run.mkdir()
    for n in (30000, 60000, 15000):
        (run / f"rl_model_{n}_steps.zip").write_bytes(b"")
    (logs / "irpup").mkdir(parents=True)
    (logs / "irpup" / "irp-traffic-v0_seed100.log").write_text(f"noise\nLog path: {run}\n")
    calls = []

    def fake_evaluate(argv):
        calls.append(argv)
        out = Path(argv[argv.index("-o") + 1])
        out.parent.mkdir(parents=True, exist_ok=True)
        rates = dict(success_rate=0.25, collision_rate=0.0, offroad_rate=0.0, timeout_rate=0.75, off_lane_at_goal_rate=0)
        out.write_text(json.dumps({**rates, "avg_reward_per_step": 0.1, "episodes": 30}))

    written = vc.evaluate_checkpoints(study, "irpup", logs, 30, evaluate=fake_evaluate)
    # write_cell's budget is 30000: only the 15000-step checkpoint lies below it
    assert [p.relative_to(study).as_posix() for p in written] == ["irpup@15000/irp-traffic-v0/seed100.json"]
    assert calls[0][:2] == ["--model", str(run / "rl_model_15000_steps.zip")] and "20000" in calls[0]
    assert "seed 101: no checkpoints" in capsys.readouterr().err
    assert vc.evaluate_checkpoints(study, "irpup", logs, 30, evaluate=fake_evaluate) == [] and len(calls) == 1
    table = {r["label"]: r for r in vt.rows(vt.load_cells(study), vt.read_runs(study))}
    row = table["irpup@15000"]
    assert row["n_timesteps"] == 15000 and row["seeds"] == 1 and math.isnan(row["train_minutes"])
    assert "| irpup@15000 | irp-traffic-v0 | 5 | 15000 | 1 | 25.0 |" in vt.markdown(list(table.values()))
    assert table["irpup"]["n_timesteps"] == 30000 and table["irpup"]["seeds"] == 2
    assert vc.main([str(tmp_path / "none"), "irpup", "--logs", str(logs)]) == 2


def test_a_label_has_one_colour_in_every_panel(tmp_path, monkeypatch):
    """The figure's colour is the label's, not the line's position in a panel: ``b`` is the first line of
    the traffic panel and the second of the obstacles panel, and has the same colour in both."""
    vt = load_script()
    study = tmp_path / "study"
    write_cell(study, "a", "irp-obstacles-v0", 100, 0.5, 600.0, 5)
    write_cell(study, "b", "irp-obstacles-v0", 100, 0.6, 600.0, 5)
    write_cell(study, "b", "irp-traffic-v0", 100, 0.7, 600.0, 5)
    figures = []
    monkeypatch.setattr(vt, "save_figure", lambda fig, path: figures.append(fig))
    assert vt.plot_curves(study, tmp_path / "c.png") == ["a", "b"]
    colour = {}
    for ax in figures[0].axes:
        for line in ax.get_lines():
            label = line.get_label().split(" ")[0]
            colour.setdefault(label, set()).add(tuple(line.get_color()))
    assert colour.keys() == {"a", "b"} and all(len(c) == 1 for c in colour.values())
    assert colour["a"] != colour["b"]
    many = vt.label_colors([f"l{i}" for i in range(15)])
    assert len(set(many.values())) == 15 and many == vt.label_colors([f"l{i}" for i in reversed(range(15))])


def test_budget_curves_join_a_label_with_its_checkpoints(tmp_path):
    """``--budget``: a label's final runs and its ``<label>@<n>`` checkpoint evaluations become success against
    the budget each ``runs.tsv`` row records, mean over seeds per scenario; other labels stay out."""
    vt = load_script()
    study = tmp_path / "period"
    for seed, final, early in ((100, 0.9, 0.5), (101, 0.7, 0.3)):
        write_cell(study, "irp", "irp-traffic-v0", seed, final, 600.0, 5)
        write_cell(study, "irp@10000", "irp-traffic-v0", seed, early, float("nan"), 5)
    write_cell(study, "irp", "irp-obstacles-v0", 100, 1.0, 600.0, 5)
    write_cell(study, "rp", "irp-traffic-v0", 100, 0.1, 600.0, 5)
    tsv = study / "runs.tsv"  # write_cell records 30000 steps: the checkpoint rows get their own budget
    tsv.write_text("\n".join(
        line.replace("\t30000\t", "\t10000\t") if "\tirp@10000\t" in line else line for line in tsv.read_text().splitlines()
    ) + "\n")  # fmt: skip
    curves = vt.budget_curves(vt.load_cells(study), vt.read_runs(study), ["irp"])
    assert set(curves) == {("irp", "irp-traffic-v0"), ("irp", "irp-obstacles-v0")}
    assert curves[("irp", "irp-traffic-v0")] == {10000: {100: 0.5, 101: 0.3}, 30000: {100: 0.9, 101: 0.7}}
    md = vt.budget_markdown(curves)
    # traffic: 40 % at 1e4 (no obstacles result there: no mean over scenarios), 80 % at 3e4, mean (100 + 80) / 2
    assert "| irp | 1e+04 | - | 40.0 (2) | - |" in md and "| irp | 3e+04 | 100.0 (1) | 80.0 (2) | 90.0 |" in md
    assert md.index("irp-obstacles-v0") < md.index("irp-traffic-v0")  # the scenarios in the paper's order
    assert vt.main([str(study), "--budget", "steps", "irp"]) == 0 and (study / "steps.png").stat().st_size > 0
    assert vt.main([str(study), "--budget", "bad", "nope"]) == 2
