"""Tiny-budget smoke runs of the three seed 004 algorithms, the CLI and the results table."""
import json

import numpy as np
import pytest
import torch

from missions.course import load_course
from policy.cli import main
from policy.ppo import compute_gae
from policy.track11 import a2c, dqn_task, ppo_discrete
from policy.track11.common import load_policy, save_checkpoint
from policy.track11.compare import ITEMS, markdown
from policy.track11.evaluate import run_tests

MODULES = {"ppo": ppo_discrete, "a2c": a2c, "dqn": dqn_task}


@pytest.mark.parametrize("algo", ["ppo", "a2c", "dqn"])
def test_tiny_training_run_saves_a_policy_that_flies_the_protocol(algo, tmp_path):
    mod = MODULES[algo]
    extra = {"num_steps": 32} if algo == "ppo" else {}
    args = mod.Args(reward="rcm", state="mttm", total_timesteps=128, num_envs=2,
                    eval_every_steps=64, out_dir=str(tmp_path), **extra)
    net, keeper, folder, steps, wall = mod.train(args)
    assert steps >= 64 and keeper.best is not None and keeper.best_state is not None
    assert (folder / "progress.csv").exists()
    ckpt = tmp_path / "w.pt"
    save_checkpoint(ckpt, algo, args, args, keeper.best_state, {"global_step": steps})
    pol = load_policy(ckpt)
    assert pol.algo == algo and pol.config.state.method == "mttm"
    assert pol.config.reward.method == "rcm"
    obs = np.zeros((3, 2, 24, 32), np.uint8)
    acts = pol.act(obs)
    assert acts.shape == (3,) and acts.dtype.kind == "i" and acts.max() < 9
    res = run_tests(pol.act, load_course("track11-test"), pol.config)
    assert res["collision"] + res["untraversed"] + res["circuit"] == 11
    assert 0 <= res["traversal"] <= 121


def test_a2c_loss_is_the_paper_gradients():
    logp = torch.tensor([-1.0, -2.0], requires_grad=True)
    value = torch.tensor([0.5, 1.0], requires_grad=True)
    adv, ret = torch.tensor([2.0, -1.0]), torch.tensor([1.5, 0.0])
    loss, parts = a2c.a2c_loss(logp, torch.zeros(2), value, adv, ret, 0.5, 0.0)
    loss.backward()
    assert logp.grad.tolist() == pytest.approx([-1.0, 0.5])  # -A / B (eq. 11)
    assert value.grad.tolist() == pytest.approx([-0.5, 0.5])  # vf (V - R) (eq. 12)
    # lambda = 1: advantages are the n-step returns minus the values
    r = torch.tensor([[1.0], [1.0]])
    v = torch.tensor([[0.0], [0.0]])
    a, ret = compute_gae(r, v, torch.zeros(2, 1), torch.tensor([10.0]), torch.zeros(1),
                         0.5, 1.0)
    assert ret[:, 0].tolist() == pytest.approx([1 + 0.5 * (1 + 0.5 * 10), 1 + 0.5 * 10])


def test_cli_train_and_eval_end_to_end(tmp_path, capsys):
    save, out, ev = tmp_path / "p.pt", tmp_path / "t.json", tmp_path / "e.json"
    code = main(["train", "track11", "--algo", "ppo", "--reward", "crm", "--state", "mstm",
                 "--total-timesteps", "64", "--num-envs", "2", "--num-steps", "32",
                 "--update-epochs", "1", "--out-dir", str(tmp_path), "--save", str(save),
                 "--json", str(out)])
    assert code == 0 and save.exists()
    data = json.loads(out.read_text())
    assert data["algo"] == "ppo" and set(data) >= {"train", "test", "training"}
    assert main(["eval", "track11", "--checkpoint", str(save), "--track", "test",
                 "--json", str(ev)]) == 0
    res = json.loads(ev.read_text())["test"]
    assert res == data["test"]  # deterministic policy, same protocol
    text = markdown({("ppo", "crm", "mstm", "none"): data})
    for item in ITEMS:
        assert item in text
    assert "PPO (paper T9)" in text and "track11-test" in text and "track11-train" in text
    assert main(["train", "track11", "--algo", "ppo", "--reward", "nope"]) == 2
    assert main(["eval", "track11", "--checkpoint", str(tmp_path / "missing.pt")]) == 2
    assert "no such checkpoint" in capsys.readouterr().err


def test_approach_tests_start_in_front_of_each_gate_and_count_like_the_protocol():
    from policy.track11.env import EnvConfig, Track11Env
    from policy.track11.evaluate import APPROACH_TEST_M, approach_poses
    course = load_course("track11-train")
    geom = Track11Env(course, EnvConfig(), 1, mode="test").geom
    first, pos = approach_poses(geom)
    assert len(first) == 22 and sorted(set(first.tolist())) == list(range(11))
    rel = pos - geom.center[first]
    s = np.einsum("ij,ij->i", rel, geom.normal[first])
    assert np.allclose(np.linalg.norm(rel, axis=1), APPROACH_TEST_M) and (s < 0).all()
    assert np.allclose(np.degrees(np.arccos(-s / APPROACH_TEST_M)), 45.0)
    forward = lambda o: np.zeros(len(o), int)  # noqa: E731  (action 0: forward)
    res = run_tests(forward, course, EnvConfig(), approach=True)
    assert res["tests"] == 22 and res["traversal_total"] == 22 * 11
    assert res["collision"] + res["untraversed"] + res["circuit"] == 22
    assert [t["first_gate"] for t in res["per_test"]] == first.tolist()


def test_keeper_adds_the_approach_tests_when_trained_with_approach_starts(tmp_path):
    args = ppo_discrete.Args(reward="crm", state="mttm", total_timesteps=64, num_envs=2,
                             num_steps=32, eval_every_steps=32, out_dir=str(tmp_path),
                             spawn_approach_deg=45.0)
    _, keeper, folder, _, _ = ppo_discrete.train(args)
    assert "approach_traversal" in keeper.best
    assert all("approach_traversal" in r for r in keeper.rows)
    assert "approach_traversal" in (folder / "progress.csv").read_text()


def test_state_rank_drawing_and_early_approach_travel_with_the_checkpoint(tmp_path, capsys):
    save = tmp_path / "h.pt"
    code = main(["train", "track11", "--algo", "ppo", "--reward", "crm", "--state", "mttm",
                 "--state-rank", "height", "--state-draw", "quad", "--spawn-approach-deg", "45",
                 "--spawn-approach-early", "true", "--total-timesteps", "64", "--num-envs",
                 "2", "--num-steps", "32", "--update-epochs", "1", "--eval-every-steps", "32",
                 "--out-dir", str(tmp_path), "--save", str(save)])
    assert code == 0
    cfg = load_policy(save).config
    assert (cfg.state.method, cfg.state.rank, cfg.state.draw) == ("mttm", "height", "quad")
    assert cfg.spawn_approach_early and cfg.spawn_approach_deg == 45.0
    assert any(p.name.startswith("ppo_crm_mttm_height_quad__") for p in tmp_path.iterdir())
    assert main(["train", "track11", "--algo", "ppo", "--state-rank", "width",
                 "--total-timesteps", "64"]) == 2
    assert "rank" in capsys.readouterr().err


def test_random_loop_training_selects_on_the_course_and_its_three_loops(tmp_path):
    from policy.track11.augment import JitteredCourseEnv
    from policy.track11.common import make_env, training_courses
    args = ppo_discrete.Args(reward="crm", state="mttm", total_timesteps=64, num_envs=2,
                             num_steps=32, update_epochs=1, eval_every_steps=32,
                             out_dir=str(tmp_path), augment="loops")
    names = [c.name for c in training_courses(args)]
    assert names == ["track11-train"] + [f"track11-train-loop{1000 + k}" for k in (1, 2, 3)]
    env = make_env(args, 2)
    assert isinstance(env, JitteredCourseEnv) and env.variant == "loops"
    _, keeper, folder, steps, _ = ppo_discrete.train(args)
    # the periodic tests fly the course and the three loops; the test track is not among them
    assert steps >= 64 and [c.name for c in keeper.courses] == names
    assert keeper.best["traversal"] <= 4 * 121
    assert "_loops_" in folder.name


def test_committed_random_loop_weights_reproduce_their_report():
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    report = json.loads((root / "policy/weights/track11/ppo_crm_mttm_height_early_loops_seed1.json")
                        .read_text())
    pol = load_policy(root / report["checkpoint"])
    assert pol.meta["task"]["augment"] == "loops"
    for track, course in (("train", "track11-train"), ("test", "track11-test")):
        res = run_tests(lambda o: pol.act(o, True), load_course(course), pol.config)
        assert res["per_test"] == report[track]["per_test"]
        assert res["traversal"] == report[track]["traversal"]
