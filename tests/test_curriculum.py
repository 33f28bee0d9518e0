"""Level samplers: VertiSelector maths against an independent numpy reference, sampling statistics,
checkpoints, the manual curriculum and the factory."""

import io

import numpy as np
import pytest
import torch
from scipy.stats import chisquare

from vwarp.curriculum import LevelSampler, ManualCurriculum, UniformSampler, VertiSelector, make_sampler

# ---------------------------------------------------------------------------------------------
# Independent reference (plain Python / numpy, written from the paper and the module docs)
# ---------------------------------------------------------------------------------------------


class RefVS:
    """Straightforward re-implementation: dict-free arrays, Python sort with (-score, index) keys."""

    def __init__(self, L, alpha=0.1, beta=0.1, rank_form="temperature", smoothing=0.0, schedule="fixed", replay_prob=0.5, min_seen=0.1):
        self.L, self.alpha, self.beta, self.form = L, alpha, beta, rank_form
        self.s, self.schedule, self.replay_prob, self.min_seen = smoothing, schedule, replay_prob, min_seen
        self.u = np.zeros(L)
        self.seen = np.zeros(L, bool)
        self.v = np.zeros(L, np.int64)
        self.n = 0

    def update(self, ids, scores):
        for i, x in zip(ids, scores):
            if not (0 <= i < self.L) or not np.isfinite(x):
                continue
            if self.seen[i]:
                self.u[i] = self.s * self.u[i] + (1 - self.s) * x
            else:
                self.u[i] = x
                self.seen[i] = True

    def sampled(self, ids):
        self.n += len(ids)
        for i in ids:
            self.v[i] = self.n

    def ranks(self):
        seen = [i for i in range(self.L) if self.seen[i]]
        order = sorted(seen, key=lambda i: (-np.float32(self.u[i]), i))
        r = np.zeros(self.L, np.int64)
        for k, i in enumerate(order):
            r[i] = k + 1
        return r

    def q(self):
        L = self.L
        seen = self.seen
        ns = int(seen.sum())
        if ns == 0:
            return np.full(L, 1.0 / L)
        r = self.ranks().astype(float)
        if self.form == "temperature":
            if self.beta > 0:
                w = np.where(seen, np.where(seen, r, 1.0) ** (-1.0 / self.beta), 0.0)
            else:
                w = (r == 1).astype(float)
        else:
            w = np.where(seen, np.where(seen, r, 1.0) ** (-self.beta), 0.0)
        qu = w / w.sum()
        st = np.where(seen, self.n - self.v, 0).astype(float)
        qv = st / st.sum() if st.sum() > 0 else seen / ns
        q_replay = (1 - self.alpha) * qu + self.alpha * qv
        nu = L - ns
        if nu == 0:
            p = 1.0
        elif self.schedule == "proportional":
            p = ns / L
        else:
            p = self.replay_prob if ns >= self.min_seen * L else 0.0
        return np.where(seen, p * q_replay, (1 - p) / max(nu, 1))


def q_of(sampler):
    q = sampler.probabilities()
    assert q.dtype == torch.float64 and q.shape == (sampler.num_levels,)
    return q.cpu().numpy()


# ---------------------------------------------------------------------------------------------
# VertiSelector maths
# ---------------------------------------------------------------------------------------------


def test_rank_ties_broken_by_level_index(device):
    L = 7
    vs = VertiSelector(L, alpha=0.0, beta=1.0, rank_form="literal", device=device)
    ids = np.arange(L)
    scores = np.array([2.0, 5.0, 2.0, 5.0, 0.0, 2.0, 0.0], np.float32)
    vs.update(torch.as_tensor(ids), torch.as_tensor(scores))
    expected = np.array([3, 1, 4, 2, 6, 5, 7])
    np.testing.assert_array_equal(vs.ranks().cpu().numpy(), expected)
    np.testing.assert_allclose(q_of(vs), (1.0 / expected) / np.sum(1.0 / expected), rtol=1e-12)
    ref = RefVS(L, alpha=0.0, beta=1.0, rank_form="literal")
    ref.update(ids, scores)
    np.testing.assert_array_equal(ref.ranks(), expected)


def test_negative_and_zero_scores_rank_correctly(device):
    vs = VertiSelector(4, alpha=0.0, beta=1.0, rank_form="literal", device=device)
    vs.update([0, 1, 2, 3], [-1.0, 0.0, -0.0, 3.0])
    np.testing.assert_array_equal(vs.ranks().cpu().numpy(), [4, 2, 3, 1])


@pytest.mark.parametrize("rank_form", ["temperature", "literal"])
@pytest.mark.parametrize("alpha", [0.0, 0.1, 1.0])
@pytest.mark.parametrize("beta", [0.0, 0.1, 1.0])
def test_q_matches_reference(device, rank_form, alpha, beta):
    L = 12
    rng = np.random.default_rng(7)
    vs = VertiSelector(L, alpha=alpha, beta=beta, rank_form=rank_form, score_smoothing=0.5, device=device, seed=3)
    ref = RefVS(L, alpha=alpha, beta=beta, rank_form=rank_form, smoothing=0.5)
    for it in range(6):
        ids = rng.integers(0, L, size=9)
        scores = rng.choice([0.5, 1.0, 2.0, 3.0], size=9).astype(np.float32)  # many ties
        vs.update(torch.as_tensor(ids), torch.as_tensor(scores))
        ref.update(ids, scores)
        np.testing.assert_allclose(q_of(vs), ref.q(), rtol=1e-9, atol=1e-15)
        drawn = vs.sample(5).cpu().numpy()
        ref.sampled(drawn)
        np.testing.assert_allclose(q_of(vs), ref.q(), rtol=1e-9, atol=1e-15)
    np.testing.assert_array_equal(vs.ranks().cpu().numpy(), ref.ranks())
    np.testing.assert_allclose(vs.stats()["scores"].cpu().numpy(), ref.u, rtol=1e-6)
    # the full state is covered: all seen, so q is exactly Eq. 3 here
    assert ref.seen.all()


def test_limits_in_closed_form(device):
    L = 5
    ids = torch.arange(L)
    scores = torch.tensor([0.3, 0.9, 0.1, 0.5, 0.7])  # ranks 4 1 5 3 2
    ranks = np.array([4, 1, 5, 3, 2], float)

    def make(**kw):
        s = VertiSelector(L, device=device, **kw)
        s.update(ids, scores)
        return s

    # temperature, beta -> 0: greedy on the best level
    np.testing.assert_allclose(q_of(make(alpha=0.0, beta=0.0)), [0, 1, 0, 0, 0], atol=0)
    # literal, beta = 0: uniform over seen levels
    np.testing.assert_allclose(q_of(make(alpha=0.0, beta=0.0, rank_form="literal")), np.full(L, 0.2), rtol=1e-12)
    # beta = 1: both forms give 1 / rank
    for form in ("temperature", "literal"):
        np.testing.assert_allclose(q_of(make(alpha=0.0, beta=1.0, rank_form=form)), (1 / ranks) / np.sum(1 / ranks), rtol=1e-12)
    # temperature beta = 0.1 vs literal beta = 0.1
    np.testing.assert_allclose(q_of(make(alpha=0.0, beta=0.1)), ranks**-10 / np.sum(ranks**-10), rtol=1e-12)
    np.testing.assert_allclose(q_of(make(alpha=0.0, beta=0.1, rank_form="literal")), ranks**-0.1 / np.sum(ranks**-0.1), rtol=1e-12)


def test_staleness(device):
    L = 4
    vs = VertiSelector(L, alpha=1.0, device=device)
    vs.update(torch.arange(L), torch.ones(L))
    # nothing sampled yet: every staleness is n - v = 0 - 0 -> uniform fallback
    np.testing.assert_allclose(q_of(vs), np.full(L, 0.25), rtol=1e-12)
    vs.note_sampled(torch.tensor([0]))  # n = 1, v0 = 1
    vs.note_sampled(torch.tensor([1, 1]))  # n = 3, v1 = 3
    np.testing.assert_allclose(q_of(vs), np.array([2, 0, 3, 3]) / 8, rtol=1e-12)
    st = vs.stats()
    assert st["episodes_sampled"].item() == 3
    np.testing.assert_array_equal(st["last_sampled"].cpu().numpy(), [1, 3, 0, 0])
    # a real draw: level drawn by every env has staleness 0 afterwards
    vs2 = VertiSelector(L, alpha=1.0, device=device, seed=1)
    vs2.update(torch.arange(L), torch.ones(L))
    vs2.note_sampled(torch.tensor([0, 1, 2]))  # n = 3: staleness 0, 0, 0, 3 -> level 3 certain
    np.testing.assert_allclose(q_of(vs2), [0, 0, 0, 1], atol=0)
    drawn = vs2.sample(6)
    assert (drawn == 3).all()
    assert vs2.stats()["last_sampled"][3].item() == 9
    # alpha mixes the two distributions linearly (Eq. 3)
    vs3 = VertiSelector(L, alpha=0.25, beta=1.0, rank_form="literal", device=device)
    vs3.update(torch.arange(L), torch.tensor([4.0, 3.0, 2.0, 1.0]))
    vs3.note_sampled(torch.tensor([0]))
    vs3.note_sampled(torch.tensor([1, 1]))
    qu = (1 / np.arange(1, 5)) / np.sum(1 / np.arange(1, 5))
    np.testing.assert_allclose(q_of(vs3), 0.75 * qu + 0.25 * np.array([2, 0, 3, 3]) / 8, rtol=1e-12)


def test_unseen_levels_fixed_schedule(device):
    L = 20
    vs = VertiSelector(L, alpha=0.0, beta=1.0, device=device)
    np.testing.assert_allclose(q_of(vs), np.full(L, 1 / L), rtol=1e-12)  # nothing seen: uniform
    vs.update([4], [1.0])  # 1/20 = 5 % seen < 10 %: only unseen levels are drawn
    q = q_of(vs)
    assert q[4] == 0.0
    np.testing.assert_allclose(np.delete(q, 4), np.full(L - 1, 1 / (L - 1)), rtol=1e-12)
    vs.update([7], [3.0])  # 10 % seen: replay with probability 0.5
    q = q_of(vs)
    np.testing.assert_allclose([q[7], q[4]], 0.5 * np.array([1, 0.5]) / 1.5, rtol=1e-12)
    np.testing.assert_allclose(np.delete(q, [4, 7]), np.full(L - 2, 0.5 / (L - 2)), rtol=1e-12)
    vs.update(np.arange(L), np.linspace(0, 1, L))  # all seen: pure Eq. 3
    ref = RefVS(L, alpha=0.0, beta=1.0)
    ref.update(np.arange(L), np.linspace(0, 1, L))
    np.testing.assert_allclose(q_of(vs), ref.q(), rtol=1e-9)
    assert vs.ranks()[L - 1].item() == 1


def test_unseen_levels_proportional_schedule(device):
    L = 10
    vs = VertiSelector(L, alpha=0.0, beta=1.0, unseen_schedule="proportional", device=device)
    vs.update([2, 5, 6], [1.0, 2.0, 2.0])
    q = q_of(vs)
    unseen = np.setdiff1d(np.arange(L), [2, 5, 6])
    np.testing.assert_allclose(q[unseen], 1 / L, rtol=1e-12)  # every unseen level keeps 1 / L
    w = np.array([1 / 3, 1, 1 / 2])  # ranks 3, 1 (tie, lower id), 2
    np.testing.assert_allclose(q[[2, 5, 6]], 0.3 * w / w.sum(), rtol=1e-12)
    ref = RefVS(L, alpha=0.0, beta=1.0, schedule="proportional")
    ref.update([2, 5, 6], [1.0, 2.0, 2.0])
    np.testing.assert_allclose(q, ref.q(), rtol=1e-12)


@pytest.mark.parametrize("smoothing", [0.0, 0.9])
def test_score_update_sequential_semantics(device, smoothing):
    L = 6
    rng = np.random.default_rng(0)
    vs = VertiSelector(L, score_smoothing=smoothing, device=device)
    ref = RefVS(L, smoothing=smoothing)
    for _ in range(5):
        ids = rng.integers(-1, L + 1, size=15)  # duplicates and out-of-range ids
        scores = rng.normal(size=15).astype(np.float32)
        scores[rng.integers(0, 15)] = np.nan  # ignored
        vs.update(torch.as_tensor(ids), torch.as_tensor(scores))
        ref.update(ids, scores)
        np.testing.assert_allclose(vs.stats()["scores"].cpu().numpy(), ref.u, rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(vs.stats()["seen"].cpu().numpy(), ref.seen)
    if smoothing == 0.0:  # replace: the latest episode of each level wins
        vs.update([1, 1, 1], [5.0, 6.0, 7.0])
        assert vs.stats()["scores"][1].item() == 7.0
    else:  # code's EMA on top of the first score
        fresh = VertiSelector(3, score_smoothing=0.9, device=device)
        fresh.update([0, 0], [1.0, 2.0])
        assert fresh.stats()["scores"][0].item() == pytest.approx(0.9 * 1.0 + 0.1 * 2.0)


def test_update_counts_episodes_and_successes(device):
    vs = VertiSelector(3, device=device)
    vs.update(torch.tensor([0, 2, 2, 5]), torch.tensor([1.0, 2.0, 3.0, 4.0]), successes=torch.tensor([True, False, True, True]))
    st = vs.stats()
    np.testing.assert_array_equal(st["episode_counts"].cpu().numpy(), [1, 0, 2])
    np.testing.assert_array_equal(st["success_counts"].cpu().numpy(), [1, 0, 1])
    with pytest.raises(ValueError):
        vs.update([0, 1], [1.0])


def test_invalid_arguments(device):
    for kw in ({"alpha": 1.5}, {"beta": -0.1}, {"rank_form": "foo"}, {"score_smoothing": 1.0}, {"unseen_schedule": "x"}):
        with pytest.raises(ValueError):
            VertiSelector(5, device=device, **kw)


# ---------------------------------------------------------------------------------------------
# Sampling statistics and determinism
# ---------------------------------------------------------------------------------------------


def _pooled_chisquare(counts, q, min_expected=5.0):
    """Chi-square goodness of fit, pooling bins of small expected count into one."""
    n = counts.sum()
    exp = q * n
    small = exp < min_expected
    obs = np.append(counts[~small], counts[small].sum())
    ex = np.append(exp[~small], exp[small].sum())
    if ex[-1] == 0:
        assert obs[-1] == 0, "a level of probability 0 was drawn"
        obs, ex = obs[:-1], ex[:-1]
    return chisquare(obs, ex * obs.sum() / ex.sum()).pvalue


def _chi_sampler(device):
    L = 30
    vs = VertiSelector(L, alpha=0.3, beta=0.5, device=device, seed=11)
    rng = np.random.default_rng(1)
    vs.update(torch.arange(L - 5), torch.as_tensor(rng.random(L - 5), dtype=torch.float32))  # 5 unseen
    vs.note_sampled(torch.as_tensor(rng.integers(0, L, 40)))
    return vs


def test_sampled_frequencies_match_q(device):
    vs = _chi_sampler(device)
    q = q_of(vs)
    n = 300_000
    draws = vs.sample(n).cpu().numpy()
    counts = np.bincount(draws, minlength=vs.num_levels)
    assert _pooled_chisquare(counts, q) > 1e-3
    # the test has power: a slightly wrong q is rejected with the same counts
    wrong = 0.97 * q + 0.03 / vs.num_levels
    assert _pooled_chisquare(counts, wrong) < 1e-6
    swapped = q.copy()
    top = np.argsort(-q)[:2]
    swapped[top] = swapped[top[::-1]]
    assert _pooled_chisquare(counts, swapped) < 1e-6


def test_masked_resample_frequencies_and_bookkeeping(device):
    vs = _chi_sampler(device)
    q = q_of(vs)
    n = 200_000
    levels = torch.full((n,), -7, dtype=torch.int64)
    mask = torch.zeros(n, dtype=torch.bool)
    mask[::3] = True
    before = vs.stats()["episodes_sampled"].item()
    vs.resample_(levels, mask)
    assert (levels[~mask] == -7).all()
    counts = np.bincount(levels[mask].numpy(), minlength=vs.num_levels)
    assert _pooled_chisquare(counts, q) > 1e-3
    st = vs.stats()
    assert st["episodes_sampled"].item() - before == int(mask.sum())
    assert st["sample_counts"].sum().item() == st["episodes_sampled"].item()


def test_sampling_is_deterministic_given_seed(device):
    a, b = _chi_sampler(device), _chi_sampler(device)
    xa = [a.sample(50) for _ in range(3)]
    xb = [b.sample(50) for _ in range(3)]
    for u, v in zip(xa, xb):
        assert torch.equal(u, v)
    assert not torch.equal(xa[0], xa[1])  # the stream moves on between calls
    c = _chi_sampler(device)
    c.manual_seed(12)
    assert not torch.equal(c.sample(50), _chi_sampler(device).sample(50))
    # re-seeding restarts the stream
    d = UniformSampler(10, device=device)
    first = d.sample(40, seed=5)
    assert not torch.equal(d.sample(40), first)  # same distribution, new random numbers per call
    assert torch.equal(d.sample(40, seed=5), first)
    # many small calls are independent draws too (the stream advances per call on the device)
    counts = np.bincount(torch.cat([d.sample(7) for _ in range(3000)]).numpy(), minlength=10)
    assert _pooled_chisquare(counts, np.full(10, 0.1)) > 1e-3


def test_record_false_leaves_state(device):
    vs = _chi_sampler(device)
    before = vs.state_dict()
    vs.sample(100, record=False)
    after = vs.state_dict()
    for k in ("episodes_sampled", "sample_counts", "last_sampled"):
        assert torch.equal(before[k], after[k])


def test_uniform_sampler(device):
    u = make_sampler("uniform", 8, device, seed=2)
    np.testing.assert_allclose(q_of(u), np.full(8, 1 / 8), rtol=1e-12)
    draws = u.sample(80_000).numpy()
    assert draws.min() >= 0 and draws.max() < 8
    assert _pooled_chisquare(np.bincount(draws, minlength=8), np.full(8, 1 / 8)) > 1e-3
    u.update(torch.tensor([1, 1, 3]), None, successes=torch.tensor([1.0, 0.0, 1.0]))
    np.testing.assert_array_equal(u.stats()["episode_counts"].numpy(), [0, 2, 0, 1, 0, 0, 0, 0])


# ---------------------------------------------------------------------------------------------
# Checkpoints
# ---------------------------------------------------------------------------------------------


def _roundtrip(state):
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    return torch.load(buf, weights_only=True)


@pytest.mark.parametrize("name", ["vs", "uniform", "manual"])
def test_state_dict_roundtrip(device, name):
    L = 25
    a = make_sampler(name, L, device, seed=4)
    rng = np.random.default_rng(3)
    for _ in range(3):
        ids = a.sample(16)
        a.update(ids, torch.as_tensor(rng.random(16), dtype=torch.float32), successes=torch.ones(16))
    state = _roundtrip(a.state_dict())
    for v in state.values():
        assert isinstance(v, (torch.Tensor, int, float, str, dict))
    b = make_sampler(name, L, device, seed=99)
    b.load_state_dict(state)
    np.testing.assert_array_equal(q_of(a), q_of(b))
    assert torch.equal(a.sample(64), b.sample(64))
    for k, v in a.stats().items():
        assert torch.equal(v, b.stats()[k]), k
    with pytest.raises(ValueError):
        make_sampler(name, L + 1, device).load_state_dict(state)
    other = "uniform" if name != "uniform" else "vs"
    with pytest.raises(ValueError):
        make_sampler(other, L, device).load_state_dict(state)
    # another rank resuming from rank 0's state keeps its own seed: the same q, other draws
    ref, c = make_sampler(name, L, device, seed=99), make_sampler(name, L, device, seed=99)
    ref.load_state_dict(state)
    c.load_state_dict(state, keep_seed=True)
    np.testing.assert_array_equal(q_of(ref), q_of(c))
    assert c.seed == 99 and ref.seed == 4 and not torch.equal(ref.sample(64), c.sample(64))


@pytest.mark.parametrize("name, kw", [("vs", dict(alpha=0.5)), ("vs", dict(rank_form="literal")), ("manual", dict(window=7))])
def test_state_dict_with_other_settings_is_refused(device, name, kw):
    state = _roundtrip(make_sampler(name, 25, device).state_dict())
    key = next(iter(kw))
    with pytest.raises(ValueError, match=f"other sampler settings: {key}"):
        make_sampler(name, 25, device, **kw).load_state_dict(state)


# ---------------------------------------------------------------------------------------------
# Manual curriculum
# ---------------------------------------------------------------------------------------------


def test_manual_curriculum_advances(device):
    L = 100
    mc = ManualCurriculum(L, device=device, seed=0)
    assert mc.bands == ((0, 20), (20, 40), (40, 60), (60, 80), (80, 100))
    assert mc.thresholds == (1.0, 1.0, 0.8, 0.6, 0.5)
    assert mc.stage == 0
    np.testing.assert_allclose(q_of(mc), np.r_[np.full(20, 0.05), np.zeros(80)], rtol=1e-12)
    draws = mc.sample(2000)
    assert draws.min() >= 0 and draws.max() < 20

    # 9 successes, 1 failure -> 0.9 < 1: stay; then the window slides to 10 straight successes
    lv = mc.sample(10)
    mc.update(lv, None, successes=torch.tensor([1, 1, 1, 1, 1, 1, 1, 1, 1, 0]))
    assert mc.stage == 0
    mc.update(mc.sample(9), None, successes=torch.ones(9))
    assert mc.stage == 0
    mc.update(mc.sample(1), None, successes=torch.ones(1))
    assert mc.stage == 1
    draws = mc.sample(2000)
    assert draws.min() >= 20 and draws.max() < 40

    # episodes of other bands (started before the stage changed) do not count
    mc.update(torch.arange(10), None, successes=torch.ones(10))
    assert mc.stage == 1
    # the window restarted empty: 10 fresh stage-1 successes needed (one batch, sequential)
    mc.update(torch.full((10,), 25), None, successes=torch.ones(10))
    assert mc.stage == 2
    # stage 2 needs 0.8: 7/10 stays; the window slides (oldest out) until 8/10
    mc.update(torch.full((10,), 45), None, successes=torch.tensor([1, 0, 0, 1, 1, 1, 1, 1, 1, 0]))
    assert mc.stage == 2
    mc.update(torch.full((1,), 45), None, successes=torch.ones(1))  # 0 0 1 1 1 1 1 1 0 1 -> 7/10
    assert mc.stage == 2
    mc.update(torch.full((1,), 45), None, successes=torch.ones(1))  # 0 1 1 1 1 1 1 0 1 1 -> 8/10
    assert mc.stage == 3
    mc.update(torch.full((10,), 65), None, successes=torch.tensor([1, 0] * 5).float())
    assert mc.stage == 3  # 0.5 < 0.6
    mc.update(torch.full((10,), 65), None, successes=torch.tensor([1, 1, 0] * 3 + [1]))
    assert mc.stage == 4
    assert not mc.completed
    mc.update(torch.full((10,), 85), None, successes=torch.tensor([1, 0] * 5))
    assert mc.completed and mc.stage == 4
    draws = mc.sample(1000)
    assert draws.min() >= 80 and draws.max() < 100
    with pytest.raises(ValueError):
        mc.update(torch.tensor([85]), None)


def test_manual_curriculum_options(device):
    mc = ManualCurriculum(10, thresholds=[0.5, 1.0], window=2, bands=[(0, 3), (3, 10)], device=device)
    mc.update([1, 2], None, successes=[0, 1])
    assert mc.stage == 1
    np.testing.assert_allclose(q_of(mc), np.r_[np.zeros(3), np.full(7, 1 / 7)], rtol=1e-12)
    with pytest.raises(ValueError):
        ManualCurriculum(3, device=device)  # 5 stages need 5 levels
    with pytest.raises(ValueError):
        ManualCurriculum(10, thresholds=[0.5], bands=[(0, 11)], device=device)


# ---------------------------------------------------------------------------------------------
# Factory
# ---------------------------------------------------------------------------------------------


def test_make_sampler(device):
    assert isinstance(make_sampler("vs", 5, device, alpha=0.2), VertiSelector)
    assert make_sampler("vs", 5, device, alpha=0.2).alpha == 0.2
    assert isinstance(make_sampler("uniform", 5, device), UniformSampler)
    assert isinstance(make_sampler("manual", 5, device), ManualCurriculum)
    assert isinstance(make_sampler("VertiSelector", 5, device), VertiSelector)
    assert isinstance(make_sampler("vr", 5, device), UniformSampler)
    for s in (make_sampler("vs", 5, device), make_sampler("mc", 5, device)):
        assert isinstance(s, LevelSampler)
        out = s.sample(7)
        assert out.dtype == torch.int64 and out.shape == (7,) and out.device == s.torch_device
    with pytest.raises(ValueError, match="'vs'.*'uniform'.*'manual'"):
        make_sampler("plr", 5, device)


def test_fractional_levels_counts_and_masks_are_refused():
    """Level ids 1.7 were truncated to level 1, ``sample(2.7)`` drew 2 and a float mask was cast: refused by name; a
    list or numpy mask of bools (or 0/1 integers) is taken, and integral float ids still are."""
    s = make_sampler("vs", 5, "cpu", seed=0)
    lv = torch.zeros(4, dtype=torch.int64)
    s.resample_(lv, [True, False, True, False])
    assert lv[1] == 0 and lv[3] == 0
    with pytest.raises(TypeError, match="mask must be boolean"):
        s.resample_(lv, [0.5, 0.0, 0.0, 1.0])
    with pytest.raises(TypeError, match="level_ids must hold integers, got torch.float64"):
        s.update([1.7, 2.2], torch.tensor([1.0, 2.0]))
    with pytest.raises(TypeError, match="a boolean mask"):
        s.note_sampled(torch.tensor([True, False]))
    for bad in (2.7, True, -1):
        with pytest.raises(ValueError, match="num must be a non-negative integer"):
            s.sample(bad)
    s.update(torch.tensor([1.0, 2.0]), torch.tensor([1.0, 2.0]))  # integral floats are level ids
    assert s.stats()["seen"].tolist() == [0, 1, 1, 0, 0]
