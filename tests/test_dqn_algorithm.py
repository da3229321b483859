"""policy/dqn.py: the targets, the exploration schedules, the dueling head, the replay memory
and a tiny-budget training run on the neighbourhood (seed 003)."""
import math

import numpy as np
import pytest
import torch

from policy import dqn


def test_td_target_hand_computed():
    r = torch.tensor([1.0, -1.0, 100.0])
    next_q = torch.tensor([[0.0, 2.0, 1.0], [5.0, -3.0, 4.0], [7.0, 8.0, 9.0]])
    term = torch.tensor([0.0, 0.0, 1.0])
    y = dqn.td_target(r, next_q, term, gamma=0.5)
    # 1 + 0.5 * 2, -1 + 0.5 * 5, terminal: the reward alone
    assert y.tolist() == pytest.approx([2.0, 1.5, 100.0])


def test_double_dqn_target_selects_with_online_evaluates_with_target():
    r = torch.tensor([0.0, 2.0])
    online = torch.tensor([[1.0, 3.0, 2.0], [9.0, 0.0, 0.0]])  # argmax 1, 0
    target = torch.tensor([[10.0, -4.0, 6.0], [1.0, 20.0, 3.0]])
    y = dqn.double_dqn_target(r, online, target, torch.tensor([0.0, 0.0]), gamma=0.9)
    assert y.tolist() == pytest.approx([0.9 * -4.0, 2.0 + 0.9 * 1.0])
    # plain DQN would take the target's own max: larger, the overestimation double DQN removes
    y_dqn = dqn.td_target(r, target, torch.tensor([0.0, 0.0]), gamma=0.9)
    assert y_dqn.tolist() == pytest.approx([9.0, 2.0 + 18.0])
    assert (y <= y_dqn).all()


def test_double_dqn_target_does_not_bootstrap_terminal():
    y = dqn.double_dqn_target(torch.tensor([-100.0]), torch.tensor([[1.0, 2.0]]),
                              torch.tensor([[50.0, 60.0]]), torch.tensor([1.0]), 0.99)
    assert y.item() == pytest.approx(-100.0)


def test_epsilon_schedules():
    lin = [dqn.epsilon_at(s, 1.0, 0.1, 50_000) for s in (0, 25_000, 50_000, 90_000)]
    assert lin == pytest.approx([1.0, 0.55, 0.1, 0.1])
    log = [dqn.epsilon_at(s, 1.0, 0.1, 50_000, "log") for s in (0, 25_000, 50_000)]
    assert log[0] == pytest.approx(1.0) and log[2] == pytest.approx(0.1)
    assert log[1] == pytest.approx(1.0 - 0.9 * math.log(5.5) / math.log(10.0))
    assert log[1] < lin[1]  # leaves the random phase sooner
    with pytest.raises(ValueError):
        dqn.epsilon_at(0, 1.0, 0.1, 10, "cosine")


def test_dueling_head_advantages_have_zero_mean():
    torch.manual_seed(0)
    head = dqn.QHead(8, 5, dueling=True)
    h = torch.randn(4, 8)
    q = head(h)
    v = head.value(h)
    assert torch.allclose(q.mean(dim=1, keepdim=True), v, atol=1e-6)
    assert dqn.QHead(8, 5).value is None


def test_replay_buffer_dict_observations_wrap_around():
    spec = {"img": ((1, 2, 3), np.uint8), "s": ((2,), np.float32)}
    rb = dqn.ReplayBuffer(5, spec)
    for k in range(4):  # 8 transitions in batches of 2: the oldest 3 are overwritten
        obs = {"img": np.full((2, 1, 2, 3), k, np.uint8), "s": np.full((2, 2), k, np.float32)}
        nxt = {"img": obs["img"] + 1, "s": obs["s"] + 1}
        rb.add(obs, [k, k], [float(k)] * 2, nxt, [k == 3] * 2)
    assert len(rb) == 5 and rb.pos == 3
    b = rb.sample(64, np.random.default_rng(0))
    assert b["obs"]["img"].dtype == torch.uint8 and b["obs"]["img"].shape == (64, 1, 2, 3)
    kept = set(b["actions"].tolist())
    assert kept <= {1, 2, 3} and 3 in kept
    assert torch.equal(b["next_obs"]["s"][:, 0], b["obs"]["s"][:, 0] + 1)
    assert torch.equal(b["terminated"], (b["actions"] == 3).float())


def test_replay_buffer_plain_arrays():
    rb = dqn.ReplayBuffer(3, ((2,), np.float32))
    rb.add(np.ones((1, 2)), [1], [0.5], np.zeros((1, 2)), [False])
    b = rb.sample(2, np.random.default_rng(1))
    assert b["obs"].shape == (2, 2) and b["rewards"].tolist() == [0.5, 0.5]


def test_training_smoke_writes_checkpoint_log_and_curve(tmp_path):
    from policy.neighborhood.agent import load_checkpoint
    from policy.neighborhood.train import evaluate_env, train_scenario
    args = dqn.Args(seed=3, total_steps=240, learning_starts=80, train_frequency=4,
                    buffer_size=500, batch_size=8, target_update_every=40,
                    eps_decay_steps=200, eval_every=120)
    ckpt, res = train_scenario(1, args, num_envs=4, run_dir=tmp_path, eval_episodes=2)
    assert [s for s, _ in res.evaluations] == [120, 240, 240]  # every 120 steps and the end
    assert res.best_step == max(res.evaluations, key=lambda e: (e[1], e[0]))[0]
    assert res.global_step == 240 and res.episodes == len(res.episode_log)
    assert (tmp_path / "episodes.csv").read_text().startswith("global_step,episode,return")
    assert (tmp_path / "learning_curve.png").stat().st_size > 1000
    net, cfg, rec = load_checkpoint(ckpt)
    assert rec["scenario"] == 1 and rec["train"]["global_step"] == 240
    r = evaluate_env(net, cfg, 1, episodes=3, num_envs=2)
    assert r["episodes"] == 3
    assert r["successes"] + r["crashes"] + r["fence_exits"] + r["timeouts"] == 3
    assert sorted(e["seed"] for e in r["episode_list"]) == [10_000_000, 10_000_001, 10_000_002]


def test_training_is_seeded(tmp_path):
    from policy.neighborhood.train import train_scenario
    args = dqn.Args(seed=5, total_steps=60, learning_starts=20, train_frequency=2,
                    buffer_size=100, batch_size=4, target_update_every=20)
    logs = []
    for k in range(2):
        _, res = train_scenario(0, args, num_envs=2, run_dir=tmp_path / str(k))
        logs.append([(e["global_step"], e["return"]) for e in res.episode_log])
    assert logs[0] == logs[1] and logs[0]


def test_reselection_keeps_the_finalist_with_the_best_second_score():
    """The periodic scores pick ``reselect_top`` finalists; the second, larger evaluation
    decides among them, and the network returned is that finalist's, not the last one."""
    from policy.neighborhood.agent import JointNet
    from policy.neighborhood.env import NeighborhoodEnv, config_for_airframe
    from policy.neighborhood.train import scenario_course
    cfg = config_for_airframe("camquad")
    env = NeighborhoodEnv(scenario_course(0), 2, cfg)
    args = dqn.Args(seed=2, total_steps=200, learning_starts=20, train_frequency=2,
                    buffer_size=200, batch_size=4, target_update_every=20, eval_every=40,
                    reselect_top=2)
    periodic = iter([5.0, 9.0, 1.0, 8.0, 2.0, 0.0])  # steps 40, 80, 120, 160, 200, end
    snapshots = {}
    steps = iter([40, 80, 120, 160, 200, 200])

    def evaluate(net):
        step = next(steps)
        snapshots.setdefault(step, {k: v.clone() for k, v in net.state_dict().items()})
        return next(periodic)

    def reselect(net):  # step 80 scored 9 first, step 160 scored 8: the second run reverses it
        for step in (80, 160):
            if all(torch.equal(v, snapshots[step][k]) for k, v in net.state_dict().items()):
                return {80: 3.0, 160: 7.0}[step]
        raise AssertionError("reselect got a network that was not a finalist")

    res = dqn.train(env, lambda e: JointNet(cfg.img_h, cfg.img_w), args,
                    evaluate=evaluate, reselect=reselect)
    assert sorted(res.reselections) == [(80, 9.0, 3.0), (160, 8.0, 7.0)]
    assert res.best_step == 160
    kept = res.q_network.state_dict()
    assert all(torch.equal(v, snapshots[160][k]) for k, v in kept.items())
    assert not all(torch.equal(v, snapshots[200][k]) for k, v in kept.items())
