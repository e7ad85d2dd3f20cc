"""The rl-zoo commands end to end: train the five algorithms briefly, enjoy / evaluate / record_video / resume,
the fairness of zoo_configs, Ctrl-C saving, and the one-line errors on bad input."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from sb3_irp.zoo import SCENARIOS, ZOO_ALGOS, config_dir

ENV = "irp-obstacles-v0"
REPO = Path(__file__).resolve().parent.parent
# a few hundred steps; 40 gradient steps on small batches; one dump per episode; one evaluation
TINY = ["-n", "250", "--log-interval", "1", "--eval-freq", "200", "--eval-episodes", "1"]
TINY_PARAMS = ["-params", "learning_starts:210", "batch_size:16", "buffer_size:1000"]


def run_train(log_folder: Path, algo: str, seed: int = 0, extra: list[str] | None = None) -> None:
    from sb3_irp import train

    # torch.compile of IRP's targets costs ~10-20 s per process and pays off only over long runs
    params = TINY_PARAMS + (["compile_targets:False"] if algo in ("rp", "irp", "irp_up") else [])
    train.main(["--algo", algo, "--env", ENV, "--seed", str(seed), "-f", str(log_folder), *TINY, *params, *(extra or [])])


def run_dir(log_folder: Path, algo: str, n: int = 1) -> Path:
    return log_folder / algo / f"{ENV}_{n}"


@pytest.fixture(scope="session")
def trained(tmp_path_factory) -> Path:
    """One tiny run of each algorithm, shared by the tests below."""
    logs = tmp_path_factory.mktemp("zoo") / "logs"
    for algo in ZOO_ALGOS:
        run_train(logs, algo)
    return logs


def error_of(capsys, main, argv: list[str]) -> str:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) >= 1 and "Traceback" not in "\n".join(err)
    return err[-1]


# --------------------------------------------------------------------------------------------- configs
def test_zoo_configs_fair_and_complete():
    """Every method has a section per scenario, and all share every common value but what the paper varies."""
    loaded = {algo: yaml.safe_load((config_dir() / f"{algo}.yml").read_text()) for algo in ZOO_ALGOS}
    varied = {"env_kwargs"}  # action type and uncertainty flag, checked below
    irp_only = {"horizon", "clip_bootstrap", "counterfactual_actions", "bootstrap_candidates", "guide_candidates",
                "guide_target", "guide_sampler", "bootstrap_floor"}  # fmt: skip
    reference = loaded["irp_up"][SCENARIOS[0]]
    assert reference["policy_kwargs"] == "dict(net_arch=[128, 128], n_critics=2)" and reference["gamma"] == 0.98
    assert reference["noise_type"] == "ornstein-uhlenbeck" and reference["noise_tau"] == 1.0
    for algo, sections in loaded.items():
        assert set(sections) == set(SCENARIOS), algo
        for env, hp in sections.items():
            shared = {k: v for k, v in hp.items() if k not in varied | irp_only}
            assert shared == {k: v for k, v in reference.items() if k not in varied | irp_only}, (algo, env)
            for key in irp_only:
                assert (key in hp) == (algo in ("rp", "irp", "irp_up")), (algo, env, key)
                if key in hp:  # the three reward-prediction methods share every option of their own
                    assert hp[key] == loaded["rp"][env][key], (algo, env, key)
            if "clip_bootstrap" in hp:
                assert hp["clip_bootstrap"] is True and hp["horizon"] == reference["horizon"], (algo, env)
                # the two target extensions are off by default (validation, second slice)
                assert (hp["counterfactual_actions"], hp["bootstrap_candidates"]) == (0, 0), (algo, env)
                # the search-guided actor is on, scored by held goals (sixth and seventh slices)
                assert (hp["guide_candidates"], hp["guide_target"]) == (4, "held"), (algo, env)
                # the bootstrap's floor among the predicted participants (ninth slice)
                assert hp["bootstrap_floor"] == "follow", (algo, env)
            config = hp["env_kwargs"]["config"]
            assert config == {
                "policy_frequency": 5,  # every method decides at the same rate, with 3-s predictions
                "prediction_steps": 15,
                "action": "control" if algo == "ddpg_control" else "goal",
                "uncertainty": algo == "irp_up",
                # IRP+UP's inflation (validation, fourth slice): UP-only keys, the others keep the env's
                **({"k_sigma": 0.5, "static_speed": 0.5} if algo == "irp_up" else {}),
                # the action-time safety filter of every goal-action method (eleventh slice); goals only
                **({} if algo == "ddpg_control" else {"safety_filter": True}),
            }, (algo, env)


def test_algorithm_settings():
    from rl_zoo3.utils import ALGOS
    from stable_baselines3 import DDPG

    from sb3_irp import IRP
    from sb3_irp.zoo import register

    register()
    assert issubclass(ALGOS["ddpg_control"], DDPG) and not issubclass(ALGOS["ddpg_control"], IRP)
    assert issubclass(ALGOS["ddpg"], DDPG) and not issubclass(ALGOS["ddpg"], IRP)
    assert ALGOS["rp"].fixed_kwargs == {"prediction": "rp", "uncertainty": False}
    assert ALGOS["irp"].fixed_kwargs == {"prediction": "irp", "uncertainty": False}
    assert ALGOS["irp_up"].fixed_kwargs == {"prediction": "irp", "uncertainty": True}
    # the baselines are SB3's DDPG: the subclasses do not touch learning
    for name in ("ddpg_control", "ddpg"):
        assert "train" not in vars(ALGOS[name]) and "_setup_model" not in vars(ALGOS[name])


def test_noise_tau_builds_correlated_noise():
    """``noise_tau`` (ours) gives SB3's OU noise with theta = 1/tau at the env's dt and stationary std
    ``noise_std``; rl_zoo3's plain ``ornstein-uhlenbeck`` (no noise_tau) keeps SB3's defaults."""
    import gymnasium as gym
    from rl_zoo3.exp_manager import ExperimentManager
    from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_irp.zoo import ZooError, register

    register()
    venv = DummyVecEnv([lambda: gym.make(ENV)])
    manager = ExperimentManager.__new__(ExperimentManager)  # only the noise hook is exercised
    hp = {"noise_type": "ornstein-uhlenbeck", "noise_std": 0.3, "noise_tau": 1.0, "learning_rate": 1e-3}
    out = manager._preprocess_action_noise(hp, {}, venv)
    noise = out["action_noise"]
    assert set(out) == {"action_noise", "learning_rate"} and isinstance(noise, OrnsteinUhlenbeckActionNoise)
    dt = venv.get_attr("world_spec")[0].dt
    assert noise._theta == pytest.approx(1.0) and noise._dt == pytest.approx(dt)
    a = dt / 1.0  # stationary variance sigma^2 dt / (1 - (1 - a)^2)
    assert np.allclose(noise._sigma**2 * dt / (1 - (1 - a) ** 2), 0.3**2)
    plain = manager._preprocess_action_noise({"noise_type": "ornstein-uhlenbeck", "noise_std": 0.3}, {}, venv)
    assert plain["action_noise"]._theta == pytest.approx(0.15) and plain["action_noise"]._dt == pytest.approx(1e-2)
    iid = manager._preprocess_action_noise({"noise_type": "normal", "noise_std": 0.2, "noise_tau": None}, {}, venv)
    assert isinstance(iid["action_noise"], NormalActionNoise) and "noise_tau" not in iid
    with pytest.raises(ZooError, match="noise_type"):
        manager._preprocess_action_noise({"noise_type": "normal", "noise_std": 0.3, "noise_tau": 1.0}, {}, venv)
    with pytest.raises(ZooError, match="correlation time"):
        manager._preprocess_action_noise({"noise_type": "ornstein-uhlenbeck", "noise_std": 0.3, "noise_tau": 0.01}, {}, venv)


# --------------------------------------------------------------------------------------------- training
@pytest.mark.parametrize("algo", ZOO_ALGOS)
def test_train_each_algorithm(trained, algo):
    run = run_dir(trained, algo)
    model = run / f"{ENV}.zip"
    assert model.is_file()
    args = yaml.load((run / ENV / "args.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert args["algo"] == algo and args["env"] == ENV
    assert args["env_kwargs"]["config"]["action"] == ("control" if algo == "ddpg_control" else "goal")
    assert args["env_kwargs"]["config"]["uncertainty"] == (algo == "irp_up")
    assert args["conf_file"] == str(config_dir() / f"{algo}.yml")

    from sb3_irp.zoo.meta import read_zip_meta

    meta = read_zip_meta(model)
    assert meta["algo"] == algo and meta["env"] == ENV
    assert meta["env_config"]["action"] == args["env_kwargs"]["config"]["action"]

    from rl_zoo3.utils import ALGOS

    loaded = ALGOS[algo].load(model, buffer_size=1)
    if algo in ("rp", "irp", "irp_up"):
        assert loaded.prediction == ("rp" if algo == "rp" else "irp")
        assert loaded.uncertainty == (algo == "irp_up")
    # TensorBoard: one run folder named after the algorithm, with the paper's metrics
    tb = trained / "tensorboard" / ENV / f"{algo}_1"
    info = json.loads((tb / "sb3_irp_run.json").read_text())
    assert info["algo"] == algo and info["env"] == ENV and info["seed"] == 0
    from sb3_irp.zoo.tblogs import read_scalars

    tags = set(read_scalars(tb))
    for family in ("rollout", "eval"):
        for metric in ("avg_reward_per_step", "collision_rate", "success_rate"):
            assert f"{family}/{metric}" in tags, (algo, family, metric, sorted(tags))


def test_enjoy_loads_the_models(trained, capsys):
    from sb3_irp import enjoy

    for algo in ("ddpg_control", "irp_up"):
        enjoy.main(["--algo", algo, "--env", ENV, "-f", str(trained), "--no-render", "-n", "60"])
        out = capsys.readouterr().out
        assert f"{ENV}.zip" in out


def test_evaluate_writes_json_and_gif(trained, tmp_path, monkeypatch):
    from sb3_irp.evaluate import evaluate

    monkeypatch.chdir(trained.parent)  # the model lies inside the working directory: recorded relative to it
    gif = tmp_path / "agent.gif"
    out = tmp_path / "eval.json"
    summary = evaluate(
        ["-f", str(trained), "--algo", "irp_up", "--env", ENV, "-n", "2", "--seed", "7", "-o", str(out), "--gif", str(gif),
         "--gif-stride", "3", "--no-progress"]
    )  # fmt: skip
    data = json.loads(out.read_text())
    assert data["episodes"] == 2 and data["seeds"] == [7, 8] and data["algo"] == "irp_up"
    assert not os.path.isabs(data["model"]) and (trained.parent / data["model"]).resolve().is_file()
    for key in ("success_rate", "collision_rate", "offroad_rate", "timeout_rate", "avg_reward_per_step"):
        assert key in data and np.isfinite(data[key])
    assert data["env_kwargs"]["config"]["uncertainty"] is True
    assert summary["collision_rate"] == np.mean([e["is_collision"] for e in data["per_episode"]])
    # every episode has one outcome, counted the way envs.episode_outcome counts it
    from sb3_irp.outcomes import OUTCOMES

    outcomes = [e["outcome"] for e in data["per_episode"]]
    assert all(o in OUTCOMES for o in outcomes)
    assert [o == "is_collision" for o in outcomes] == [e["is_collision"] for e in data["per_episode"]]
    assert data["off_lane_at_goal_rate"] == np.mean([o == "off_lane_at_goal" for o in outcomes])
    import imageio.v3 as iio

    frames = iio.imread(gif)
    assert frames.ndim == 4 and frames.shape[0] >= 2 and frames.std() > 0
    # --model path (identity read from the zip) gives the same seeded episodes
    again = evaluate(["--model", str(run_dir(trained, "irp_up") / f"{ENV}.zip"), "-n", "2", "--seed", "7", "-o",
                      str(tmp_path / "again.json"), "--no-progress"])  # fmt: skip
    assert [e["return"] for e in again["per_episode"]] == [e["return"] for e in data["per_episode"]]


def test_record_video(trained, tmp_path):
    pytest.importorskip("moviepy", reason="rl_zoo3's record_video writes mp4 with moviepy (SB3's VecVideoRecorder)")
    from sb3_irp import record_video

    record_video.main(["--algo", "ddpg", "--env", ENV, "-f", str(trained), "-n", "20", "-o", str(tmp_path)])
    assert list(tmp_path.glob("*.mp4"))


def test_trained_agent_resumes(trained, capsys):
    from rl_zoo3.utils import ALGOS

    source = run_dir(trained, "rp") / f"{ENV}.zip"
    # learning_starts above the budget: no gradient step, so the resumed weights must be the loaded ones
    run_train(trained, "rp", extra=["-i", str(source), "-params", "learning_starts:10000", "buffer_size:1000"])
    assert "Loading pretrained agent" in capsys.readouterr().out
    resumed = run_dir(trained, "rp", 2) / f"{ENV}.zip"
    a = ALGOS["rp"].load(source, buffer_size=1).policy.state_dict()
    b = ALGOS["rp"].load(resumed, buffer_size=1).policy.state_dict()
    assert all(np.array_equal(a[k].numpy(), b[k].numpy()) for k in a)


# --------------------------------------------------------------------------------------------- bad input
def test_bad_input_errors(trained, tmp_path, capsys):
    from sb3_irp import enjoy, evaluate, train

    assert "unknown --algo 'sac2'" in error_of(capsys, train.main, ["--algo", "sac2", "--env", ENV])
    assert "unknown --env 'irp-obstacle-v0'; did you mean irp-obstacles-v0" in error_of(
        capsys, train.main, ["--algo", "irp", "--env", "irp-obstacle-v0"]
    )
    assert "does not take hyperparameter(s) foo" in error_of(capsys, train.main, ["--algo", "ddpg", "-params", "foo:1"])
    bad_conf = tmp_path / "bad.yml"
    bad_conf.write_text(f"{ENV}:\n  n_timesteps: 100\n  policy: MlpPolicy\n  horizon: 3.0\n")
    msg = error_of(capsys, train.main, ["--algo", "ddpg", "--env", ENV, "-conf", str(bad_conf)])
    assert "ddpg (DDPGGoal) does not take hyperparameter(s) horizon" in msg and "bad.yml" in msg
    assert "fixes prediction='rp'" in error_of(capsys, train.main, ["--algo", "rp", "-params", "prediction:'irp'"])
    assert "runs with env config action='control'" in error_of(
        capsys, train.main, ["--algo", "ddpg_control", "--env-kwargs", "config:{'action':'goal'}"]
    )
    irp_up_model = str(run_dir(trained, "irp_up") / f"{ENV}.zip")
    assert "was trained with --algo irp_up, not --algo irp" in error_of(
        capsys, train.main, ["--algo", "irp", "--env", ENV, "-i", irp_up_model]
    )
    assert f"was trained on --env {ENV}, not --env irp-traffic-v0" in error_of(
        capsys, train.main, ["--algo", "irp_up", "--env", "irp-traffic-v0", "-i", irp_up_model]
    )
    assert "was trained with --algo irp_up, not --algo ddpg" in error_of(
        capsys, evaluate.main, ["--model", irp_up_model, "--algo", "ddpg"]
    )
    assert "not --env irp-overtake-v0" in error_of(
        capsys, evaluate.main, ["--model", irp_up_model, "--env", "irp-overtake-v0"]
    )
    assert "no trained model for --algo irp --env irp-traffic-v0" in error_of(
        capsys, enjoy.main, ["--algo", "irp", "--env", "irp-traffic-v0", "-f", str(trained)]
    )
    # a model file copied into another algorithm's run folder is refused by load itself
    fake = trained / "irp" / f"{ENV}_9"
    fake.mkdir(parents=True)
    (fake / f"{ENV}.zip").write_bytes(Path(irp_up_model).read_bytes())
    assert "was trained with --algo irp_up, not --algo irp" in error_of(
        capsys, enjoy.main, ["--algo", "irp", "--env", ENV, "-f", str(trained), "--exp-id", "9", "--no-render"]
    )
    # no model written by the refused commands
    assert not (trained / "irp" / "irp-traffic-v0_1").exists()


def test_bad_input_is_one_line_in_a_shell(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "sb3_irp.train", "--algo", "nope"], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2
    assert proc.stderr.strip() == (
        "sb3_irp.train: error: unknown --algo 'nope'; ours: ddpg_control, ddpg, rp, irp, irp_up "
        "(rl_zoo3's: a2c, ars, crossq, dqn, ppo, ppo_lstm, qrdqn, sac, td3, tqc, trpo)"
    )


def test_ctrl_c_saves_the_model(tmp_path):
    """SIGINT during learn: rl_zoo3 catches KeyboardInterrupt and saves; also shows the default conf works from any cwd."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "sb3_irp.train", "--algo", "ddpg", "--env", ENV, "-n", "1000000", "--seed", "0",
           "--eval-freq", "-1", "-params", "learning_starts:50", "batch_size:16"]  # fmt: skip
    # a shell's background job inherits SIGINT ignored, and Python then installs no KeyboardInterrupt
    # handler: give the child the default disposition so the test means the same in any shell
    proc = subprocess.Popen(
        cmd,
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    lines = []
    try:
        deadline = time.time() + 120
        while time.time() < deadline:
            line = proc.stdout.readline()
            lines.append(line)
            if line.startswith("Log path:") or not line:
                break
        assert any(line.startswith("Log path:") for line in lines), "".join(lines)
        time.sleep(3.0)  # inside model.learn now
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    output = "".join(lines) + out
    assert proc.returncode == 0, output
    assert "Saving to logs/ddpg/irp-obstacles-v0_1" in output
    model = tmp_path / "logs" / "ddpg" / f"{ENV}_1" / f"{ENV}.zip"
    assert model.is_file()
    from sb3_irp.zoo.meta import read_zip_meta

    assert read_zip_meta(model)["algo"] == "ddpg"
    assert (tmp_path / "logs" / "tensorboard" / ENV / "ddpg_1").is_dir()
