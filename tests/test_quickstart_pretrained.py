"""The quickstart's pretrained demo: evaluate a shipped model and GIF the first episode it succeeds in."""

from __future__ import annotations

import json

import pytest

gym = pytest.importorskip("gymnasium")
pytest.importorskip("envs")


def test_missing_pretrained_model_is_skipped(tmp_path, capsys):
    from sb3_irp.zoo.quickstart import show_pretrained

    assert show_pretrained(tmp_path / "none.zip", tmp_path / "out") is None
    assert "No pretrained model" in capsys.readouterr().out
    assert not (tmp_path / "out").exists()


def test_pretrained_demo_gifs_the_first_success_else_the_first_episode(tmp_path):
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_irp.zoo import register
    from sb3_irp.zoo.cli import check_algo
    from sb3_irp.zoo.quickstart import show_pretrained

    register(require_envs=False)
    env = gym.make("irp-obstacles-v0")
    model = check_algo("irp")(
        "MlpPolicy", DummyVecEnv([lambda: env]), buffer_size=1, seed=0, compile_targets=False,
        policy_kwargs=dict(net_arch=[16, 16]),
    )  # fmt: skip
    path = tmp_path / "model.zip"
    model.save(path)
    out = show_pretrained(path, tmp_path / "demo", tries=3)
    assert out is not None and (tmp_path / "demo" / "pretrained.gif").stat().st_size > 0
    episodes = json.loads((tmp_path / "demo" / "pretrained_eval.json").read_text())["per_episode"]
    assert [e["seed"] for e in episodes] == [20000, 20001, 20002]
    expected = next((e for e in episodes if e["is_success"]), episodes[0])
    shown = json.loads((tmp_path / "demo" / "pretrained_gif_episode.json").read_text())["per_episode"][0]
    assert shown["seed"] == expected["seed"] and shown["outcome"] == expected["outcome"] == out["gif_outcome"]


def test_the_repository_ships_a_pretrained_model_the_demo_finds():
    from sb3_irp.zoo.meta import model_identity
    from sb3_irp.zoo.quickstart import PRETRAINED

    shipped = [m for m in PRETRAINED if m.is_file()]
    assert shipped, f"none of {[str(m) for m in PRETRAINED]} exists"
    algo, env = model_identity(shipped[0])
    assert shipped[0].name == f"{algo}-{env}.zip"  # the file name says what the model is
