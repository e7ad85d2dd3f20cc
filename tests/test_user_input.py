"""What a user meets: bad input (one-line errors, exit status 2, no empty run folder), crash-safe saving,
compact replay buffers, resuming with a buffer, subprocess envs, and the gymnasium ids after ``import sb3_irp``."""

from __future__ import annotations

import json
import math
import os
import pickle
import signal
import subprocess
import sys
import textwrap
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import DDPG
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.save_util import save_to_pkl
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_irp import IRP, WorldReplayBuffer
from sb3_irp.common import InputError, atomic_write
from sb3_irp.common.envs import FakeWorldEnv
from sb3_irp.common.saving import read_replay_buffer, save_replay_buffer
from sb3_irp.world.layout import WorldSpec

th.set_num_threads(1)
REPO = Path(__file__).resolve().parent.parent
ENV = "irp-obstacles-v0"
SPEC = WorldSpec(max_others=3, prediction_steps=10)  # horizon at most 1.0 s (dt 0.1 s)
SMALL = dict(buffer_size=200, batch_size=16, learning_starts=50, policy_kwargs=dict(net_arch=[16]), compile_targets=False)


def fake_venv() -> DummyVecEnv:
    return DummyVecEnv([lambda: FakeWorldEnv(SPEC, max_steps=9)])


def small_irp(**kwargs) -> IRP:
    return IRP("MlpPolicy", fake_venv(), **{**SMALL, "horizon": 0.5, "seed": 0, **kwargs})


def rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


# --------------------------------------------------------------------------------------------- files
@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    """A saved IRP model, a plain DDPG model, a truncated zip, a foreign zip, buffers (IRP, plain, truncated)."""
    root = tmp_path_factory.mktemp("files")
    model = small_irp()
    model.learn(60)  # fills the buffer with 60 transitions (and a few updates)
    out = {"irp": root / "irp.zip", "irp_buffer": root / "irp_buffer.pkl"}
    model.save(out["irp"])
    model.save_replay_buffer(out["irp_buffer"])
    ddpg = DDPG("MlpPolicy", fake_venv(), buffer_size=100, learning_starts=10, policy_kwargs=dict(net_arch=[8]), seed=0)
    ddpg.learn(20)
    out["ddpg"] = root / "ddpg.zip"
    ddpg.save(out["ddpg"])
    out["ddpg_buffer"] = root / "ddpg_buffer.pkl"
    save_to_pkl(out["ddpg_buffer"], ddpg.replay_buffer)  # stock SB3 format
    data = out["irp"].read_bytes()
    out["truncated"] = root / "truncated.zip"
    out["truncated"].write_bytes(data[: len(data) // 2])
    out["foreign"] = root / "foreign.zip"
    with zipfile.ZipFile(out["foreign"], "w") as z:
        z.writestr("notes.txt", "not a model")
    buf = out["irp_buffer"].read_bytes()
    out["truncated_buffer"] = root / "truncated_buffer.pkl"
    out["truncated_buffer"].write_bytes(buf[: int(len(buf) * 0.9)])  # the 875-of-971-MB case
    return out


# --------------------------------------------------------------------------------------------- API cases
def _api_cases():
    def make(**kw):
        return lambda files: small_irp(**kw)

    def load(key):
        return lambda files: IRP.load(files[key])

    def load_buffer(key):
        return lambda files: IRP.load(files["irp"], env=fake_venv()).load_replay_buffer(files[key])

    return [
        ("batch_size=-5", make(batch_size=-5), "batch_size"),
        ("batch_size=0", make(batch_size=0), "batch_size"),
        ("learning_rate='fast'", make(learning_rate="fast"), "learning_rate"),
        ("learning_rate=nan", make(learning_rate=math.nan), "learning_rate"),
        ("buffer_size=0", make(buffer_size=0), "buffer_size"),
        ("buffer_size<batch_size", lambda f: small_irp(buffer_size=8, batch_size=16).learn(1), "buffer_size=8 is smaller"),
        ("horizon='3'", make(horizon="3"), "horizon"),
        ("horizon=None", make(horizon=None), "horizon"),
        ("horizon=nan", make(horizon=math.nan), "horizon"),
        ("horizon=-1", make(horizon=-1.0), "horizon"),
        ("horizon beyond the env", make(horizon=5.0), "horizon=5.0"),
        ("tau=2", make(tau=2.0), "tau"),
        ("gamma=1.5", make(gamma=1.5), "gamma"),
        ("learning_starts=-1", make(learning_starts=-1), "learning_starts"),
        ("prediction='foo'", make(prediction="foo"), "prediction"),
        ("replan_period=0", make(replan_period=0.0), "replan_period"),
        ("IRP.load of a DDPG zip", load("ddpg"), "ddpg.zip is a model of another algorithm, not an IRP model"),
        ("IRP.load of a truncated zip", load("truncated"), "truncated.zip is truncated or not a saved"),
        ("IRP.load of a foreign zip", load("foreign"), "foreign.zip is truncated or not a saved Stable-Baselines3 model"),
        ("IRP.load of a missing file", lambda files: IRP.load(files["irp"].with_name("nope.zip")), "nope.zip"),
        ("plain DDPG buffer", load_buffer("ddpg_buffer"), "ddpg_buffer.pkl holds a ReplayBuffer"),
        ("truncated buffer", load_buffer("truncated_buffer"), "truncated_buffer.pkl is truncated"),
        ("buffer of a zip", load_buffer("irp"), "irp.zip is truncated or not a replay buffer file"),
    ]


@pytest.mark.parametrize("case", _api_cases(), ids=lambda c: c[0])
def test_api_bad_input_is_a_one_line_error(files, case):
    name, call, expected = case
    with pytest.raises(ValueError) as exc:
        call(files)
    message = str(exc.value)
    # the checks that need the env's WorldSpec are IRP's own ValueErrors (targets.py, _check_config)
    assert isinstance(exc.value, InputError) or name in ("horizon beyond the env", "prediction='foo'")
    assert len(message.splitlines()) == 1, message
    assert expected in message


def test_ddpg_buffer_into_ddpg_and_nan_policy(files):
    """A plain SB3 buffer pickle still loads into the baselines; a NaN policy is named, not the action."""
    from sb3_irp.zoo.algos import register_algorithms

    ddpg_cls = register_algorithms()["ddpg"]
    model = ddpg_cls(
        "MlpPolicy", fake_venv(), buffer_size=100, batch_size=16, learning_starts=0, policy_kwargs=dict(net_arch=[8])
    )
    model.load_replay_buffer(files["ddpg_buffer"])
    assert model.replay_buffer.size() == 20
    with th.no_grad():
        for p in model.actor.parameters():
            p.fill_(float("nan"))
    from sb3_irp.common import PolicyDivergedError

    with pytest.raises(PolicyDivergedError, match="the policy produced NaN .* lower the learning rate"):
        model.learn(5)


def test_env_names_the_policy_for_a_nan_action():
    import gymnasium as gym

    env = gym.make(ENV)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="policy produced NaN .* lower the learning rate"):
        env.step(np.full(4, np.nan))


# --------------------------------------------------------------------------------------------- CLI cases
CLI_CASES = [
    ("-n 0", ["--algo", "ddpg", "-n", "0"], "-n/--n-timesteps must be a positive number", 2),
    ("-n -5", ["--algo", "ddpg", "-n", "-5"], "got -5", 2),
    ("batch_size:-5", ["--algo", "ddpg", "-params", "batch_size:-5"], "batch_size must be an integer >= 1, got -5", 2),
    ("learning_rate:'fast'", ["--algo", "rp", "-params", "learning_rate:'fast'"], "learning_rate", 2),
    ("buffer_size:0", ["--algo", "ddpg", "-params", "buffer_size:0"], "buffer_size must be an integer >= 1, got 0", 2),
    ("buffer<batch", ["--algo", "rp", "-params", "buffer_size:8", "batch_size:16"], "buffer_size=8 is smaller", 2),
    ("horizon:'3'", ["--algo", "irp", "-params", "horizon:'3'"], "horizon must be a finite positive number", 2),
    ("horizon:None", ["--algo", "irp", "-params", "horizon:None"], "horizon", 2),
    ("horizon:nan", ["--algo", "irp", "-params", "horizon:float('nan')"], "horizon", 2),
    ("horizon:5.0", ["--algo", "irp", "-params", "horizon:5.0"], "horizon=5.0 s", 2),
    ("gamma:1.5", ["--algo", "ddpg", "-params", "gamma:1.5"], "gamma must be a number in [0, 1], got 1.5", 2),
    ("bad config key", ["--algo", "ddpg", "--env-kwargs", "config:{'foo': 1}"], "unknown config key 'foo'", 2),
    ("bad config value", ["--algo", "ddpg", "--env-kwargs", "config:{'duration': 'x'}"], "config key 'duration'", 2),
    ("bad env kwarg", ["--algo", "ddpg", "--env-kwargs", "bogus:1"], "'bogus'", 2),
    ("truncated -i", ["--algo", "irp", "-i", "{truncated}"], "truncated.zip is truncated or not a saved", 2),
    ("foreign -i", ["--algo", "irp", "-i", "{foreign}"], "foreign.zip is truncated or not a saved Stable-Baselines3 model", 2),
]


@pytest.fixture(scope="module")
def resumable(files, tmp_path_factory) -> dict[str, Path]:
    """An irp model of the real scenario beside a truncated buffer, and one beside a plain DDPG buffer."""
    import gymnasium as gym

    from sb3_irp.zoo.algos import register_algorithms

    cls = register_algorithms()["irp"]
    env = DummyVecEnv([lambda: gym.make(ENV, config={"action": "goal", "uncertainty": False})])
    model = cls("MlpPolicy", env, **{**SMALL, "learning_starts": 100})
    model.learn(30)
    out = {}
    for name in ("truncated_buf", "ddpg_buf"):
        folder = tmp_path_factory.mktemp(name)
        model.save(folder / ENV)
        if name == "truncated_buf":
            model.save_replay_buffer(folder / "replay_buffer.pkl")
            data = (folder / "replay_buffer.pkl").read_bytes()
            (folder / "replay_buffer.pkl").write_bytes(data[: int(0.9 * len(data))])
        else:
            (folder / "replay_buffer.pkl").write_bytes(files["ddpg_buffer"].read_bytes())
        out[name] = folder / f"{ENV}.zip"
    return out


@pytest.mark.parametrize("case", CLI_CASES, ids=lambda c: c[0])
def test_cli_bad_input_is_one_line_exit_2_and_no_run_folder(files, tmp_path, capsys, case):
    from sb3_irp import train

    _, argv, expected, code = case
    argv = [str(files[a[1:-1]]) if a.startswith("{") and a[1:-1] in files else a for a in argv]
    logs = tmp_path / "logs"
    with pytest.raises(SystemExit) as exc:
        train.main(["--env", ENV, "-f", str(logs), "--eval-freq", "-1", *argv])
    assert exc.value.code == code
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if "error:" in line]
    assert "Traceback" not in err and len(errors) == 1, err
    assert errors[0].startswith("sb3_irp.train: error: ") and expected in errors[0], errors[0]
    runs = [p for p in logs.glob("*/*") if p.is_dir()] if logs.exists() else []
    assert runs == [], runs


@pytest.mark.parametrize(
    "name, expected", [("truncated_buf", "replay_buffer.pkl is truncated"), ("ddpg_buf", "needs a WorldReplayBuffer")]
)
def test_cli_bad_buffer_on_resume(resumable, tmp_path, capsys, name, expected):
    from sb3_irp import train

    logs = tmp_path / "logs"
    with pytest.raises(SystemExit) as exc:
        train.main(["--algo", "irp", "--env", ENV, "-f", str(logs), "-i", str(resumable[name]), "-n", "10",
                    "--eval-freq", "-1", "-params", "compile_targets:False"])  # fmt: skip
    assert exc.value.code == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert len(errors) == 1 and expected in errors[0], errors
    assert not (logs / "irp" / f"{ENV}_1").exists()


def test_n_below_learning_starts_warns(tmp_path, capsys):
    import yaml

    from sb3_irp.train import prepare_argv
    from sb3_irp.zoo import config_path

    starts = yaml.safe_load(config_path("ddpg").read_text())[ENV]["learning_starts"]
    prepare_argv(["--algo", "ddpg", "--env", ENV, "-n", str(starts // 2), "-f", str(tmp_path)])
    err = capsys.readouterr().err
    assert f"warning: -n {starts // 2} is not above learning_starts={starts}" in err and "no gradient update" in err
    prepare_argv(["--algo", "ddpg", "--env", ENV, "-n", str(starts + 1000), "-f", str(tmp_path)])
    assert "warning" not in capsys.readouterr().err


# --------------------------------------------------------------------------------------------- saving
def test_atomic_write_keeps_the_old_file_on_error(tmp_path):
    path = tmp_path / "out.json"
    path.write_text("old")
    with pytest.raises(KeyboardInterrupt), atomic_write(path, "w") as f:
        f.write("half of the new")
        raise KeyboardInterrupt
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]  # no temporary file left
    with atomic_write(path, "w") as f:
        f.write("new")
    assert path.read_text() == "new"


def test_recorded_path_is_relative_inside_the_root_and_as_given_outside(tmp_path, monkeypatch):
    from sb3_irp.common.io import recorded_path

    root = tmp_path / "repo"
    (root / "logs").mkdir(parents=True)
    monkeypatch.chdir(root)
    assert recorded_path(root / "logs" / "m.zip") == "logs/m.zip"  # absolute, inside the working directory
    assert recorded_path("logs/./m.zip") == "logs/m.zip"
    assert recorded_path(str(tmp_path / "other" / "m.zip")) == str(tmp_path / "other" / "m.zip")
    assert recorded_path("../other/m.zip") == "../other/m.zip"  # outside: kept
    assert recorded_path(tmp_path / "repo2" / "m.zip") == str(tmp_path / "repo2" / "m.zip")  # a prefix is not inside
    assert recorded_path(tmp_path / "x" / "m.zip", root=tmp_path) == "x/m.zip"


def test_double_sigint_during_a_save_leaves_the_previous_file(tmp_path):
    """Two Ctrl-C while a replay buffer is being pickled: the old file survives whole, no temporary file stays."""
    target = tmp_path / "replay_buffer.pkl"
    target.write_bytes(pickle.dumps("previous buffer"))
    child = textwrap.dedent(
        f"""
        import sys, time
        from sb3_irp.common.io import save_pickle

        class Slow:
            def __reduce__(self):
                print("saving", flush=True)
                for _ in range(200):
                    time.sleep(0.05)
                return (str, ("new",))

        save_pickle({str(target)!r}, [b"x" * 1_000_000, Slow()])
        """
    )
    env = {**os.environ, "PYTHONPATH": str(REPO), "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-c", child],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        assert proc.stdout.readline().strip() == "saving"
        proc.send_signal(signal.SIGINT)
        time.sleep(0.2)
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode != 0
    assert pickle.loads(target.read_bytes()) == "previous buffer"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["replay_buffer.pkl"]


def test_buffer_file_holds_only_the_filled_part_and_loads_lazily(tmp_path):
    """Capacity 40000 x (K=8 others over 31 steps): ~290 MB of arrays; 50 transitions saved and loaded."""
    spec = WorldSpec(max_others=8, prediction_steps=30)
    obs_space = spaces.Box(-np.inf, np.inf, (spec.obs_dim,), np.float32)
    act_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
    buffer = WorldReplayBuffer(40_000, obs_space, act_space, device="cpu", max_others=8, prediction_steps=30)
    rng = np.random.default_rng(0)
    worlds = []
    for _ in range(50):
        world = {
            "ego": rng.normal(size=(1, 9)).astype(np.float32),
            "others": rng.normal(size=(1, 8, 31, 7)).astype(np.float32),
            "mask": np.ones((1, 8), np.float32),
            "road": rng.normal(size=(1, 6)).astype(np.float32),
        }
        worlds.append(world)
        obs = rng.normal(size=(1, spec.obs_dim)).astype(np.float32)
        buffer.add(obs, obs + 1, rng.uniform(-1, 1, (1, 4)), np.array([0.5]), np.array([0.0]), [{}], world=world)
    full_bytes = 40_000 * buffer.bytes_per_transition()["total"]
    path = tmp_path / "replay_buffer.pkl"
    save_replay_buffer(buffer, path)
    assert path.stat().st_size < 100 * buffer.bytes_per_transition()["total"]  # 50 rows (+ overhead), not 40000
    before = rss_bytes()
    loaded = read_replay_buffer(path)
    grown = rss_bytes() - before
    assert full_bytes > 250e6 and grown < 30e6, (full_bytes, grown)
    assert isinstance(loaded, WorldReplayBuffer) and loaded.size() == 50 and loaded.buffer_size == 40_000
    assert loaded.world_others.shape == (40_000, 1, 8, 31, 7)
    np.testing.assert_array_equal(loaded.world_others[:50, 0], np.stack([w["others"][0] for w in worlds]))
    np.testing.assert_array_equal(loaded.observations[:50], buffer.observations[:50])
    assert not loaded.world_others[50:].any()
    samples = loaded.sample(8)
    assert samples.others.shape == (8, 8, 31, 7)


def test_full_buffer_round_trip(tmp_path):
    obs_space = spaces.Box(-1, 1, (3,), np.float32)
    act_space = spaces.Box(-1, 1, (2,), np.float32)
    buffer = ReplayBuffer(10, obs_space, act_space, device="cpu")
    for i in range(13):  # wraps around: full, pos 3
        buffer.add(np.full((1, 3), i), np.full((1, 3), i + 1), np.zeros((1, 2)), np.array([i]), np.array([0.0]), [{}])
    save_replay_buffer(buffer, tmp_path / "b.pkl")
    loaded = read_replay_buffer(tmp_path / "b.pkl")
    assert loaded.full and loaded.pos == 3
    np.testing.assert_array_equal(loaded.rewards, buffer.rewards)


# --------------------------------------------------------------------------------------------- resume, subproc
def _n_updates(path: Path) -> int:
    with zipfile.ZipFile(path) as z:
        return int(json.loads(z.read("data"))["_n_updates"])


def test_resume_with_buffer_updates_from_the_first_steps(tmp_path, capsys):
    """learning_starts counts the restored transitions: 500 - 300 restored = 200 random steps, then updates."""
    from sb3_irp import train

    logs = tmp_path / "logs"
    common = ["--algo", "rp", "--env", ENV, "-f", str(logs), "--eval-freq", "-1", "--log-interval", "-2"]
    train.main([*common, "-n", "300", "--save-replay-buffer", "-params", "learning_starts:250", "batch_size:16",
                "buffer_size:1000", "compile_targets:False"])  # fmt: skip
    first = logs / "rp" / f"{ENV}_1"
    per_transition = read_replay_buffer(first / "replay_buffer.pkl").bytes_per_transition()["total"]
    assert (first / "replay_buffer.pkl").stat().st_size < 400 * per_transition  # 300 transitions, not the 1000 capacity
    capsys.readouterr()
    # learning_starts 500 > 300 restored transitions: 200 random steps remain, -n 240 reaches updates
    train.main([*common, "-n", "240", "-i", str(first / f"{ENV}.zip"), "-params", "learning_starts:500",
                "batch_size:16", "buffer_size:1000", "compile_targets:False"])  # fmt: skip
    out = capsys.readouterr().out
    assert "Restored replay buffer: 300 transitions; learning_starts 500 -> 200" in out
    resumed = logs / "rp" / f"{ENV}_2" / f"{ENV}.zip"
    assert _n_updates(resumed) - _n_updates(first / f"{ENV}.zip") == 40  # steps 201..240 of the resume


def test_subproc_vec_env(tmp_path):
    from sb3_irp import train

    logs = tmp_path / "logs"
    train.main(["--algo", "ddpg", "--env", ENV, "-f", str(logs), "-n", "120", "--vec-env", "subproc", "--eval-freq",
                "-1", "--log-interval", "1", "-params", "n_envs:2", "learning_starts:60", "batch_size:16",
                "buffer_size:1000"])  # fmt: skip
    run = logs / "ddpg" / f"{ENV}_1"
    assert (run / f"{ENV}.zip").is_file() and (run / "1.monitor.csv").is_file()
    info = json.loads(next((logs / "tensorboard").rglob("sb3_irp_run.json")).read_text())
    assert Path(info["run_dir"]) == run.resolve()


def test_import_sb3_irp_registers_the_ids():
    code = "import gymnasium, sb3_irp; [gymnasium.make(i) for i in sb3_irp.ENV_IDS]; print(sorted(sb3_irp.ENV_IDS))"
    proc = subprocess.run([sys.executable, "-c", code], env={**os.environ, "PYTHONPATH": str(REPO)},
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "irp-traffic-v0" in proc.stdout and "irp-overtake-v0" in proc.stdout


@pytest.mark.parametrize("key", ["truncated", "foreign"])
def test_evaluate_names_a_truncated_or_foreign_model(files, capsys, key):
    from sb3_irp import evaluate

    with pytest.raises(SystemExit) as exc:
        evaluate.main(["--model", str(files[key]), "--algo", "irp", "--env", ENV, "-n", "1"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if "error:" in line]
    assert "Traceback" not in err and len(errors) == 1 and f"{key}.zip is truncated or not a saved" in errors[0], err
