"""PPO (policy/ppo.py): the advantage estimator and the loss on hand-checked cases, reward
scaling, and a tiny-budget training run through the command line, its checkpoint and its
evaluation."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from policy.checkpoint import load_checkpoint
from policy.cli import main
from policy.ppo import Args, RewardScaler, compute_gae, ppo_loss, train


def test_gae_by_hand():
    # one env, three steps, no episode end: V = [1, 2, 3], next V = 4
    r = torch.tensor([[1.0], [0.0], [2.0]])
    v = torch.tensor([[1.0], [2.0], [3.0]])
    d = torch.zeros(3, 1)
    g, lam = 0.9, 0.5
    adv, ret = compute_gae(r, v, d, torch.tensor([4.0]), torch.tensor([0.0]), g, lam)
    d2 = 2.0 + g * 4.0 - 3.0
    d1 = 0.0 + g * 3.0 - 2.0
    d0 = 1.0 + g * 2.0 - 1.0
    a2, a1 = d2, d1 + g * lam * d2
    a0 = d0 + g * lam * a1
    np.testing.assert_allclose(adv[:, 0].numpy(), [a0, a1, a2], rtol=1e-6)
    np.testing.assert_allclose(ret.numpy(), (adv + v).numpy())


def test_gae_with_lambda_one_is_the_discounted_return():
    rng = np.random.default_rng(0)
    r = torch.tensor(rng.normal(size=(6, 2)), dtype=torch.float32)
    v = torch.zeros(6, 2)
    adv, ret = compute_gae(r, v, torch.zeros(6, 2), torch.zeros(2), torch.zeros(2), 0.95, 1.0)
    expected = np.zeros((6, 2))
    acc = np.zeros(2)
    for t in reversed(range(6)):
        acc = r[t].numpy() + 0.95 * acc
        expected[t] = acc
    np.testing.assert_allclose(ret.numpy(), expected, rtol=1e-5, atol=1e-6)


def test_gae_does_not_bootstrap_across_an_episode_end():
    r = torch.tensor([[1.0], [1.0]])
    v = torch.tensor([[10.0], [10.0]])
    dones = torch.tensor([[0.0], [1.0]])  # observation 1 starts a new episode
    adv, _ = compute_gae(r, v, dones, torch.tensor([10.0]), torch.tensor([0.0]), 0.99, 0.95)
    assert adv[0, 0].item() == pytest.approx(1.0 - 10.0)  # no gamma * V(obs 1)
    assert adv[1, 0].item() == pytest.approx(1.0 + 0.99 * 10.0 - 10.0)


def _loss(new_lp, old_lp, adv, **kw):
    new_lp = torch.tensor(new_lp, requires_grad=True)
    v = torch.zeros(len(adv))
    loss, stats = ppo_loss(new_lp, torch.tensor(old_lp), torch.tensor(adv), v, v,
                           torch.zeros(len(adv)), torch.zeros(len(adv)), 0.2, 0.5, 0.0, **kw)
    loss.backward()
    return loss, stats, new_lp.grad


def test_ppo_loss_at_the_old_policy():
    loss, stats, grad = _loss([-1.0, -2.0, -0.5], [-1.0, -2.0, -0.5], [1.0, -2.0, 0.5])
    assert stats["approx_kl"] == pytest.approx(0.0, abs=1e-7)
    assert stats["clipfrac"] == 0.0
    assert stats["pg_loss"] == pytest.approx(0.0, abs=1e-6)  # normalized advantages
    assert torch.all(grad.sign() == -torch.tensor([1.0, -1.0, 0.5]).sign())


def test_ppo_loss_clips_the_ratio():
    # ratio e^0.4 = 1.49 > 1.2: with A > 0 the clipped term is smaller: no gradient
    _, stats, grad = _loss([0.4], [0.0], [1.0], norm_adv=False)
    assert grad.item() == 0.0 and stats["clipfrac"] == 1.0
    assert stats["pg_loss"] == pytest.approx(-1.2)
    # with A < 0 the unclipped term is the larger loss: it keeps its gradient
    _, stats, grad = _loss([0.4], [0.0], [-1.0], norm_adv=False)
    assert grad.item() == pytest.approx(np.exp(0.4)) and stats["pg_loss"] == pytest.approx(np.exp(0.4))
    assert stats["approx_kl"] == pytest.approx(np.exp(0.4) - 1 - 0.4, rel=1e-5)


def test_value_loss_and_its_clipped_form():
    new_v = torch.tensor([1.0, 3.0])
    old_v = torch.tensor([0.0, 3.0])
    ret = torch.tensor([2.0, 2.0])
    z = torch.zeros(2)
    _, s = ppo_loss(z, z, z, new_v, old_v, ret, z, 0.2, 0.5, 0.0, norm_adv=False)
    assert s["v_loss"] == pytest.approx(0.5 * (1.0 + 1.0) / 2)
    _, s = ppo_loss(z, z, z, new_v, old_v, ret, z, 0.2, 0.5, 0.0, clip_vloss=True,
                    norm_adv=False)
    # first sample clipped to 0.2: (0.2 - 2)^2 = 3.24 > 1: the larger one counts
    assert s["v_loss"] == pytest.approx(0.5 * (3.24 + 1.0) / 2)


def test_reward_scaler_gives_returns_of_unit_scale():
    rng = np.random.default_rng(0)
    scaler = RewardScaler(64, 0.99)
    ret, out = np.zeros(64), []
    for _ in range(3000):
        r = scaler(rng.normal(5.0, 3.0, 64), np.zeros(64, bool))
        ret = 0.99 * ret + r
        out.append(ret.copy())
    late = np.array(out[1000:])
    assert 0.5 < late.std() < 2.0  # divided by the return's standard deviation


def test_tiny_training_run_writes_a_loadable_checkpoint_and_evaluates(tmp_path, capsys):
    args = Args(course="circle8", total_timesteps=3 * 16 * 16, time_budget_s=0.0,
                num_envs=16, num_steps=16, num_minibatches=2, update_epochs=2, hidden=16,
                eval_envs=4, eval_interval_s=0.0, max_episode_s=2.0,
                out_dir=str(tmp_path), run_name="smoke")
    seen = []
    result = train(args, on_progress=seen.append)
    assert result.global_step == 3 * 16 * 16 and len(seen) == 3
    run = tmp_path / "smoke"
    rows = (run / "progress.csv").read_text().splitlines()
    assert len(rows) == 4 and rows[0].startswith("update,global_step")
    assert (run / "learning_curve.png").stat().st_size > 10_000
    pol = load_checkpoint(result.best_checkpoint)
    meta = pol.meta
    assert meta["course"]["name"] == "circle8" and len(meta["course"]["gates"]) == 8
    assert meta["course"]["sha256"] and meta["obs_spec"]["dim"] == 43
    assert meta["action_spec"]["mode"] == "rates" and meta["params"]["airframe"] == "racer5"
    assert "commit" in meta["git"] and meta["args"]["seed"] == 1
    obs = np.zeros((2, 43), np.float32)
    assert pol.act(obs).shape == (2, 4)
    # the same run twice gives the same weights (seeded)
    again = train(Args(**{**args.__dict__, "run_name": "again"}))
    w1 = load_checkpoint(result.last_checkpoint).agent.state_dict()
    w2 = load_checkpoint(again.last_checkpoint).agent.state_dict()
    assert all(torch.equal(w1[k], w2[k]) for k in w1)
    # evaluate through the command line
    out_json = tmp_path / "eval.json"
    assert main(["eval", "ppo", "--course", "s5", "--checkpoint", str(result.best_checkpoint),
                 "--episodes", "6", "--json", str(out_json)]) == 0
    res = json.loads(out_json.read_text())
    assert res["episodes"] == 6 and res["course"] == "s5" and res["trained_on"] == "circle8"
    for key in ("completion_rate", "mean_gates_passed", "mean_race_time_s"):
        assert key in res
    assert "completion" in capsys.readouterr().out


def test_command_line_errors_are_one_line(tmp_path, capsys):
    assert main(["train", "ppo", "--course", str(tmp_path / "missing.yaml")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "missing.yaml" in err
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    assert main(["eval", "ppo", "--course", "circle8", "--checkpoint", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "bad.pt" in err
    assert main(["eval", "ppo", "--course", "circle8", "--episodes", "0"]) == 2
    assert main(["fly"]) == 2
