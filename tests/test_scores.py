"""Episode scores from rollout storage: hand-computed GAE across rollouts, every score kind, and a
brute-force per-env reference on random rollouts. Returns are produced by rsl-rl's own
``PPO.compute_returns`` on a stand-in for the algorithm object."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch
from rsl_rl.algorithms.ppo import PPO

from vwarp.learn.scores import SCORE_KINDS, EpisodeScoreAccumulator, step_errors


class _Critic:
    def __init__(self, last_values):
        self.last_values = last_values

    def __call__(self, obs):
        return self.last_values

    def get_hidden_state(self):
        return None

    def reset(self, hidden_state=None):
        pass


def rsl_storage(rewards, values, dones, last_values, gamma, lam):
    """Fill a storage-like object as rsl-rl would and run rsl-rl's PPO.compute_returns on it.

    Args: (T, N) arrays; last_values (N,). Returns the storage with (T, N, 1) tensors.
    """
    T, N = np.shape(rewards)
    f = lambda x: torch.as_tensor(np.asarray(x, np.float32)).reshape(T, N, 1)
    st = SimpleNamespace(
        num_transitions_per_env=T,
        rewards=f(rewards),
        values=f(values),
        dones=torch.as_tensor(np.asarray(dones)).reshape(T, N, 1).byte(),
        returns=torch.zeros(T, N, 1),
        advantages=torch.zeros(T, N, 1),
    )
    algo = SimpleNamespace(
        storage=st,
        critic=_Critic(torch.as_tensor(np.asarray(last_values, np.float32)).reshape(N, 1)),
        gamma=gamma,
        lam=lam,
        normalize_advantage_per_mini_batch=False,
    )
    PPO.compute_returns(algo, obs=None)
    return st


def feed(acc, st):
    return acc.accumulate(st.rewards, st.values, st.returns, st.dones)


# Hand-computed example, gamma = 0.5, lambda = 0.5 (gamma * lambda = 0.25), T = 3, N = 2.
#
# env 0, rollout 1: r = [1, 2, 0], V = [0, 1, 2], d = [0, 1, 0], V(s_3) = 4
#   A2 = 0 + 0.5*4 - 2 = 0;  A1 = 2 - 1 = 1 (terminal);  A0 = (1 + 0.5*1 - 0) + 0.25*1 = 1.75
#   episode a = steps 0-1: mean |A| = (1.75 + 1) / 2 = 1.375; step 2 opens episode b
# env 0, rollout 2: r = [3, -1, 1], V = [4, 2, 0], d = [0, 0, 1]
#   A2 = 1 - 0 = 1;  A1 = (-1 + 0 - 2) + 0.25*1 = -2.75;  A0 = (3 + 1 - 4) + 0.25*(-2.75) = -0.6875
#   episode b = 4 steps: (0 + 0.6875 + 2.75 + 1) / 4 = 1.109375
# env 1, rollout 1: r = [2, 1, 1], V = [0, 0, 0], d = [1, 1, 0], V(s_3) = 2
#   A0 = 2, A1 = 1 (both terminal), A2 = 1 + 0.5*2 - 0 = 2 -> episodes of score 2 and 1, carry 2
# env 1, rollout 2: r = [0, 0, 0], V = [1, 1, 1], d = 0, V(s_3) = 1
#   A2 = 0.5 - 1 = -0.5;  A1 = -0.5 + 0.25*(-0.5) = -0.625;  A0 = -0.5 + 0.25*(-0.625) = -0.65625
# env 1, rollout 3: r = [4, 0, 0], V = [1, 0, 0], d = [1, 0, 0] -> A0 = 3
#   episode = 5 steps: (2 + 0.5 + 0.625 + 0.65625 + 3) / 5 = 1.35625
GAMMA, LAM = 0.5, 0.5
R1 = dict(rewards=[[1, 2], [2, 1], [0, 1]], values=[[0, 0], [1, 0], [2, 0]], dones=[[0, 1], [1, 1], [0, 0]], last_values=[4, 2])
R2 = dict(rewards=[[3, 0], [-1, 0], [1, 0]], values=[[4, 1], [2, 1], [0, 1]], dones=[[0, 0], [0, 0], [1, 0]], last_values=[7, 1])
R3 = dict(rewards=[[0, 4], [0, 0], [0, 0]], values=[[0, 1], [0, 0], [0, 0]], dones=[[0, 1], [0, 0], [0, 0]], last_values=[0, 0])


def _hand_storages():
    return [rsl_storage(gamma=GAMMA, lam=LAM, **r) for r in (R1, R2, R3)]


def test_rsl_returns_match_hand_gae():
    s1, s2, s3 = _hand_storages()
    np.testing.assert_allclose((s1.returns - s1.values)[..., 0].numpy(), [[1.75, 2], [1, 1], [0, 2]])
    np.testing.assert_allclose((s2.returns - s2.values)[..., 0].numpy(), [[-0.6875, -0.65625], [-2.75, -0.625], [1, -0.5]])
    np.testing.assert_allclose((s3.returns - s3.values)[0, 1, 0].item(), 3.0)


@pytest.mark.parametrize(
    "kind, expected",
    [
        # per rollout: list of (env_id, score)
        ("gae", [[(1, 2.0), (0, 1.375), (1, 1.0)], [(0, 1.109375)], [(1, 1.35625)]]),
        # |G - V|, G = lambda-1 return: env0 r1 G = [2, 2, 2] -> [2, 1, 0]; r2 G = [2.75, -0.5, 1] -> [1.25, 2.5, 1]
        #   env1 r1 G = [2, 1, 2] -> [2, 1, 2]; r2 G = [0.125, 0.25, 0.5] -> [0.875, 0.75, 0.5]; r3 G0 = 4 -> 3
        ("value_l1", [[(1, 2.0), (0, 1.5), (1, 1.0)], [(0, 4.75 / 4)], [(1, (2 + 0.875 + 0.75 + 0.5 + 3) / 5)]]),
        # |r - V|: env0 r1 [1, 1, 2], r2 [1, 3, 1]; env1 r1 [2, 1, 1], r2 [1, 1, 1], r3 [3]
        ("original", [[(1, 2.0), (0, 1.0), (1, 1.0)], [(0, 7 / 4)], [(1, 7 / 5)]]),
    ],
)
def test_hand_computed_scores_across_rollouts(kind, expected):
    acc = EpisodeScoreAccumulator(2, "cpu", kind=kind, gamma=GAMMA)
    for st, exp in zip(_hand_storages(), expected):
        env_ids, scores = feed(acc, st)
        assert env_ids.dtype == torch.int64 and scores.dtype == torch.float32
        assert env_ids.tolist() == [e for e, _ in exp]
        np.testing.assert_allclose(scores.numpy(), [s for _, s in exp], rtol=1e-6)
    assert acc.partial_len.tolist() == [3, 2]


def test_bookkeeping_attributes():
    acc = EpisodeScoreAccumulator(2, "cpu")
    s1, s2, s3 = _hand_storages()
    feed(acc, s1)
    assert acc.last_steps.tolist() == [0, 1, 1] and acc.last_lengths.tolist() == [1, 2, 1]
    assert acc.partial_len.tolist() == [1, 1]
    feed(acc, s2)
    assert acc.last_steps.tolist() == [2] and acc.last_lengths.tolist() == [4]
    assert acc.partial_len.tolist() == [0, 4]
    np.testing.assert_allclose(acc.partial_sum.tolist(), [0.0, 2 + 0.5 + 0.625 + 0.65625])
    # checkpoint the unfinished episodes and resume
    state = acc.state_dict()
    acc2 = EpisodeScoreAccumulator(2, "cpu")
    acc2.load_state_dict(state)
    a, b = feed(acc, s3), feed(acc2, s3)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    acc2.reset(torch.tensor([1]))
    assert acc2.partial_len.tolist() == [3, 0]
    # rsl-rl computes returns (and vwarp its scores) under inference mode; a reset after it must still work
    with torch.inference_mode():
        feed(acc2, s1)
    acc2.reset(torch.tensor([0]))
    acc2.reset()
    assert acc2.partial_len.tolist() == [0, 0] and acc2.partial_sum.tolist() == [0.0, 0.0]


def _brute_force(kind, rollouts, gamma):
    """Per env, per step Python loops: list of (rollout, step, env, score, length)."""
    out = []
    N = rollouts[0].rewards.shape[1]
    run_sum, run_len = [0.0] * N, [0] * N
    for k, st in enumerate(rollouts):
        r = st.rewards[..., 0].double().numpy()
        v = st.values[..., 0].double().numpy()
        R = st.returns[..., 0].double().numpy()
        d = st.dones[..., 0].numpy() != 0
        T = r.shape[0]
        for n in range(N):
            G = np.zeros(T)
            for t in reversed(range(T)):
                G[t] = R[t, n] if t == T - 1 else r[t, n] + gamma * (0.0 if d[t, n] else 1.0) * G[t + 1]
            for t in range(T):
                e = {"gae": abs(R[t, n] - v[t, n]), "value_l1": abs(G[t] - v[t, n]), "original": abs(r[t, n] - v[t, n])}[kind]
                run_sum[n] += e
                run_len[n] += 1
                if d[t, n]:
                    out.append((k, t, n, run_sum[n] / run_len[n], run_len[n]))
                    run_sum[n], run_len[n] = 0.0, 0
    return sorted(out, key=lambda x: (x[0], x[1], x[2]))  # by rollout, step, env


@pytest.mark.parametrize("kind", SCORE_KINDS)
def test_random_rollouts_against_brute_force(kind, rng):
    T, N, gamma, lam = 9, 6, 0.9, 0.8
    rollouts = []
    for _ in range(5):
        rewards = rng.normal(size=(T, N))
        values = rng.normal(size=(T, N))
        dones = rng.random((T, N)) < 0.2
        dones[:, 0] = False  # env 0: one episode over all rollouts (never ends)
        rollouts.append(rsl_storage(rewards, values, dones, rng.normal(size=N), gamma, lam))
    rollouts[-1].dones[-1, 0, 0] = 1  # ...until the very last step: 45 steps long
    ref = _brute_force(kind, rollouts, gamma)
    acc = EpisodeScoreAccumulator(N, "cpu", kind=kind, gamma=gamma)
    got = []
    for k, st in enumerate(rollouts):
        env_ids, scores = feed(acc, st)
        got += [(k, t, n, s, ln) for t, n, s, ln in zip(acc.last_steps.tolist(), env_ids.tolist(), scores.tolist(), acc.last_lengths.tolist())]
    assert [g[:3] for g in got] == [r[:3] for r in ref]
    assert [g[4] for g in got] == [r[4] for r in ref]
    np.testing.assert_allclose([g[3] for g in got], [r[3] for r in ref], rtol=1e-5)
    assert [(k, t, ln) for k, t, n, s, ln in ref if n == 0] == [(4, T - 1, 5 * T)]  # the long episode was scored


def test_value_l1_equals_gae_when_lambda_is_one(rng):
    T, N = 8, 4
    st = rsl_storage(rng.normal(size=(T, N)), rng.normal(size=(T, N)), rng.random((T, N)) < 0.3, rng.normal(size=N), 0.95, 1.0)
    a = step_errors("gae", st.rewards, st.values, st.returns, st.dones, gamma=0.95)
    b = step_errors("value_l1", st.rewards, st.values, st.returns, st.dones, gamma=0.95)
    torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    st2 = rsl_storage(st.rewards[..., 0].numpy(), st.values[..., 0].numpy(), st.dones[..., 0].numpy(), rng.normal(size=N), 0.95, 0.5)
    c = step_errors("value_l1", st2.rewards, st2.values, st2.returns, st2.dones, gamma=0.95)
    assert not torch.allclose(step_errors("gae", st2.rewards, st2.values, st2.returns, st2.dones), c)


def test_ignores_normalised_advantages_and_accepts_2d():
    s1 = _hand_storages()[0]
    s1.advantages = (s1.advantages - s1.advantages.mean()) / s1.advantages.std()  # as PPO does later
    acc = EpisodeScoreAccumulator(2, "cpu")
    env_ids, scores = acc.accumulate(s1.rewards[..., 0], s1.values[..., 0], s1.returns[..., 0], s1.dones[..., 0].bool())
    np.testing.assert_allclose(scores.numpy(), [2.0, 1.375, 1.0])
    acc2 = EpisodeScoreAccumulator(2, "cpu")
    assert torch.equal(acc2.accumulate_storage(s1)[1], scores)


def test_errors():
    with pytest.raises(ValueError, match="gae"):
        EpisodeScoreAccumulator(2, "cpu", kind="td")
    acc = EpisodeScoreAccumulator(3, "cpu")
    s1 = _hand_storages()[0]
    with pytest.raises(ValueError):
        feed(acc, s1)  # 2 envs in the rollout
    with pytest.raises(ValueError):
        acc.accumulate(torch.zeros(3, 3, 2), torch.zeros(3, 3, 2), torch.zeros(3, 3, 2), torch.zeros(3, 3, 2))
