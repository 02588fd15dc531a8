"""Replay buffer: ring, terminated vs truncated, n-step, sum tree, PER weights, save/load."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from flightrl.agents.replay import ReplayBuffer, SumTree

torch.set_num_threads(1)


def fill(buf: ReplayBuffer, rewards, terminated=None, truncated=None, valid=None):
    """Add one row per reward; obs = reward value, next_obs = reward + 0.5 (to identify rows)."""
    n = buf.n_envs
    for t, r in enumerate(rewards):
        r = np.broadcast_to(np.asarray(r, np.float32), (n,))
        obs = np.repeat(r[:, None], buf.obs_dim, axis=1)
        buf.add(
            obs,
            np.zeros((n, buf.act_dim)),
            r,
            obs + 0.5,
            np.zeros(n, bool) if terminated is None else terminated[t],
            None if truncated is None else truncated[t],
            None if valid is None else valid[t],
        )


# --- ring buffer ---------------------------------------------------------------------------------
def test_ring_wraps_around_and_overwrites_oldest():
    buf = ReplayBuffer(obs_dim=3, act_dim=2, capacity=5)
    fill(buf, [0, 1, 2, 3, 4, 5, 6])
    assert len(buf) == 5 and buf.full and buf.pos == 2
    np.testing.assert_array_equal(buf.reward[:, 0], [5, 6, 2, 3, 4])
    batch = buf.sample(2000, np.random.default_rng(0))
    seen = set(batch.reward.numpy().tolist())
    assert seen == {3.0, 4.0, 5.0, 6.0}  # 2, the oldest, is the next overwritten: never sampled
    # rows stay consistent: obs and next_obs come from the same transition as the reward
    torch.testing.assert_close(batch.obs[:, 0], batch.reward)
    torch.testing.assert_close(batch.next_obs[:, 0], batch.reward + 0.5)


def test_batched_add_layout_and_flat_indices():
    buf = ReplayBuffer(obs_dim=2, act_dim=1, capacity=12, n_envs=3)
    assert buf.capacity == 12 and buf.rows == 4
    for t in range(2):
        r = np.array([10 * t + e for e in range(3)], np.float32)
        buf.add(np.tile(r[:, None], (1, 2)), np.zeros((3, 1)), r, np.zeros((3, 2)), np.zeros(3))
    assert len(buf) == 6
    b = buf.gather(np.array([0, 2, 3, 5]))  # flat index = t * n_envs + e
    np.testing.assert_array_equal(b.reward.numpy(), [0, 2, 10, 12])
    with pytest.raises(ValueError):
        buf.add(np.zeros((2, 2)), np.zeros((2, 1)), np.zeros(2), np.zeros((2, 2)), np.zeros(2))


def test_capacity_rounds_down_to_multiple_of_n_envs():
    assert ReplayBuffer(4, 2, capacity=10, n_envs=4).capacity == 8
    with pytest.raises(ValueError):
        ReplayBuffer(4, 2, capacity=3, n_envs=4)


def test_discount_is_gamma_times_one_minus_terminated_truncation_bootstraps():
    buf = ReplayBuffer(obs_dim=1, act_dim=1, capacity=8, gamma=0.9)
    fill(buf, [1, 2, 3], terminated=[False, False, True], truncated=[False, True, False])
    b = buf.gather(np.arange(3))
    np.testing.assert_allclose(b.discount.numpy(), [0.9, 0.9, 0.0])
    assert b.discount.dtype == torch.float32 and b.reward.dtype == torch.float32
    # the stored next_obs at a truncation is the real next observation, not a reset one
    np.testing.assert_allclose(b.next_obs[1].numpy(), [2.5])


def test_invalid_slots_are_never_sampled():
    buf = ReplayBuffer(obs_dim=1, act_dim=1, capacity=20, n_envs=2)
    valid = [np.array([True, t % 3 != 0]) for t in range(10)]
    fill(buf, [[t, 100 + t] for t in range(10)], valid=valid)
    assert buf.n_valid == 20 - 4
    r = buf.sample(5000, np.random.default_rng(1)).reward.numpy()
    assert not np.isin(r, [100, 103, 106, 109]).any()
    # row 0 (rewards 0 and 100) is the oldest of the full ring, the next overwritten: left out
    assert set(np.unique(r)) == set(range(1, 10)) | {101, 102, 104, 105, 107, 108}


def test_sample_from_empty_buffer_raises():
    with pytest.raises(ValueError, match="no valid transitions"):
        ReplayBuffer(2, 1, capacity=4).sample(2, np.random.default_rng(0))


def test_nbytes_and_describe():
    buf = ReplayBuffer(obs_dim=60, act_dim=4, capacity=1000)
    per = (
        2 * 60 + 4 + 2
    ) * 4 + 2  # float32 obs, next_obs, action, reward, terminated; bool done, valid
    assert buf.nbytes == 1000 * per
    line = buf.describe()
    assert "1,000 transitions" in line and "MiB" in line and "\n" not in line


# --- n-step returns ------------------------------------------------------------------------------
def reference_nstep(buf: ReplayBuffer, rewards, terminated, done, order, idx):
    """Naive per-transition n-step return on the chronological list of one env's transitions."""
    g, n = buf.gamma, buf.n_step
    pos = order.index(idx)
    total, k = 0.0, 0
    while True:
        j = order[pos + k]
        total += g**k * rewards[j]
        k += 1
        if done[j] or k == n or pos + k >= len(order):
            break
    return total, j, g**k * (1.0 - terminated[j])


def test_nstep_hand_made_sequence_with_truncation_terminal_and_head():
    g = 0.5
    buf = ReplayBuffer(obs_dim=1, act_dim=1, capacity=16, n_step=3, gamma=g)
    #         ep 1: t0 t1 t2(trunc) | ep 2: t3 t4(term) | ep 3: t5 t6 t7 (newest, running)
    rewards = [1, 2, 4, 8, 16, 32, 64, 128]
    term = [False, False, False, False, True, False, False, False]
    trunc = [False, False, True, False, False, False, False, False]
    fill(buf, rewards, terminated=term, truncated=trunc)
    b = buf.gather(np.arange(8))
    r, nxt, disc = b.reward.numpy(), b.next_obs[:, 0].numpy(), b.discount.numpy()
    expect = {  # start: (reward, next_obs from row, discount)
        0: (1 + g * 2 + g**2 * 4, 2, g**3),  # full 3 steps
        1: (2 + g * 4, 2, g**2),  # stops at the truncation, still bootstraps
        2: (4, 2, g),
        3: (8 + g * 16, 4, 0.0),  # stops at the terminal: no bootstrap
        4: (16, 4, 0.0),
        5: (32 + g * 64 + g**2 * 128, 7, g**3),
        6: (64 + g * 128, 7, g**2),  # stops at the newest row
        7: (128, 7, g),
    }
    for i, (er, row, ed) in expect.items():
        assert r[i] == pytest.approx(er), i
        assert nxt[i] == pytest.approx(rewards[row] + 0.5), i
        assert disc[i] == pytest.approx(ed), i


def test_nstep_does_not_cross_the_write_head_after_wrap():
    buf = ReplayBuffer(obs_dim=1, act_dim=1, capacity=4, n_step=3, gamma=0.5)
    fill(buf, [1, 2, 4, 8, 16, 32])  # rows now hold t4 t5 t2 t3, pos = 2
    b = buf.gather(np.array([0, 1, 2, 3]))
    np.testing.assert_allclose(
        b.reward.numpy(), [16 + 0.5 * 32, 32, 4 + 0.5 * 8 + 0.25 * 16, 8 + 0.5 * 16 + 0.25 * 32]
    )
    np.testing.assert_allclose(b.discount.numpy(), [0.25, 0.5, 0.125, 0.125])
    np.testing.assert_allclose(b.next_obs[:, 0].numpy(), [32.5, 32.5, 16.5, 32.5])


@settings(max_examples=40, deadline=None)
@given(
    n_envs=st.integers(1, 3),
    rows=st.integers(2, 7),
    n_step=st.integers(1, 4),
    steps=st.integers(1, 20),
    seed=st.integers(0, 2**16),
)
def test_nstep_matches_naive_reference(n_envs, rows, n_step, steps, seed):
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(
        obs_dim=1, act_dim=1, capacity=rows * n_envs, n_envs=n_envs, n_step=n_step, gamma=0.9
    )
    R = rng.normal(size=(steps, n_envs)).astype(np.float32)
    term = rng.random((steps, n_envs)) < 0.15
    trunc = ~term & (rng.random((steps, n_envs)) < 0.15)
    for t in range(steps):
        buf.add(
            np.full((n_envs, 1), t),
            np.zeros((n_envs, 1)),
            R[t],
            np.full((n_envs, 1), t + 0.5),
            term[t],
            trunc[t],
        )
    kept = list(range(max(0, steps - rows), steps))  # the times still in the ring
    for e in range(n_envs):
        flat = [(t % rows) * n_envs + e for t in kept]
        b = buf.gather(np.array(flat))
        for i, t in enumerate(kept):
            want_r, last_t, want_d = reference_nstep(
                buf, R[:, e], term[:, e], term[:, e] | trunc[:, e], kept, t
            )
            assert b.reward[i].item() == pytest.approx(want_r, rel=1e-5, abs=1e-5)
            assert b.next_obs[i, 0].item() == last_t + 0.5
            assert b.discount[i].item() == pytest.approx(want_d, rel=1e-6)


# --- sum tree and prioritised replay -------------------------------------------------------------
def test_sum_tree_invariants_after_random_updates():
    rng = np.random.default_rng(0)
    tree = SumTree(37)  # not a power of two
    for _ in range(50):
        idx = rng.integers(0, 37, size=rng.integers(1, 20))
        vals = rng.random(len(idx)) * (rng.random(len(idx)) > 0.2)  # some zeros
        tree.update(idx, vals)
    leaves = tree.leaves
    assert tree.total == pytest.approx(leaves.sum(), rel=1e-12)
    internal = np.arange(1, tree.size)
    np.testing.assert_allclose(
        tree.sum[internal], tree.sum[2 * internal] + tree.sum[2 * internal + 1]
    )
    assert tree.min_leaf == leaves[leaves > 0].min()
    # set_all rebuilds the same tree
    other = SumTree(37)
    other.set_all(leaves.copy())
    np.testing.assert_allclose(other.sum, tree.sum, rtol=1e-12)
    np.testing.assert_array_equal(other.min, tree.min)


def test_sum_tree_sampling_is_proportional_and_skips_zeros():
    p = np.array([1.0, 0.0, 2.0, 3.0, 0.0, 4.0, 10.0, 0.0, 0.5])
    tree = SumTree(len(p))
    tree.update(np.arange(len(p)), p)
    n = 200_000
    u = np.random.default_rng(0).random(n) * tree.total
    counts = np.bincount(tree.find(u), minlength=len(p))
    assert counts[p == 0].sum() == 0
    expected = n * p / p.sum()
    sigma = np.sqrt(expected * (1 - p / p.sum())) + 1e-9
    assert np.all(np.abs(counts - expected) < 5 * sigma)
    # u at (or rounded to) the very top never lands on an empty padding leaf
    assert p[tree.find(np.array([np.nextafter(tree.total, 0.0), tree.total]))].min() > 0


def test_prioritised_sampling_frequency_and_importance_weights():
    buf = ReplayBuffer(
        obs_dim=1, act_dim=1, capacity=8, prioritized=True, alpha=0.5, beta0=0.4, beta_steps=10
    )
    fill(buf, range(6))
    td = np.array([0.0, 1.0, 3.0, 8.0, 15.0, 24.0])
    buf.update_priorities(np.arange(6), td)
    p = (np.abs(td) + buf.eps) ** 0.5
    np.testing.assert_allclose(buf.tree.leaves[:6], p)
    P = p / p.sum()
    rng = np.random.default_rng(0)
    counts = np.zeros(6)
    for i in range(400):
        beta = buf.beta
        b = buf.sample(64, rng)
        counts += np.bincount(b.indices, minlength=8)[:6]
        # w_i = (N P_i)^-beta / max_j (N P_j)^-beta over all stored transitions
        w = (6 * P) ** -beta
        np.testing.assert_allclose(b.weights.numpy(), (w / w.max())[b.indices], rtol=1e-5)
        assert b.weights.max() <= 1.0
        if i == 0:
            assert beta == pytest.approx(0.4)
    assert buf.beta == 1.0  # annealed after beta_steps samples
    assert np.all(np.abs(counts - counts.sum() * P) < 5 * np.sqrt(counts.sum() * P) + 1)


def test_new_transitions_get_max_priority():
    buf = ReplayBuffer(obs_dim=1, act_dim=1, capacity=8, prioritized=True, alpha=1.0)
    fill(buf, range(3))
    np.testing.assert_allclose(buf.tree.leaves[:3], 1.0)
    buf.update_priorities(np.array([0, 1]), torch.tensor([5.0, -0.1]))
    fill(buf, [7])
    assert buf.tree.leaves[3] == pytest.approx(5.0 + buf.eps)
    assert buf.tree.leaves[1] == pytest.approx(0.1 + buf.eps)


def test_update_priorities_requires_prioritized():
    buf = ReplayBuffer(1, 1, capacity=4)
    with pytest.raises(ValueError, match="prioritized"):
        buf.update_priorities(np.array([0]), np.array([1.0]))


# --- persistence ---------------------------------------------------------------------------------
@pytest.mark.parametrize("prioritized", [False, True])
def test_save_load_round_trip(tmp_path, prioritized):
    kw = dict(obs_dim=3, act_dim=2, capacity=12, n_envs=2, n_step=2, prioritized=prioritized)
    buf = ReplayBuffer(**kw)
    rng = np.random.default_rng(0)
    for _ in range(9):  # wraps: 9 rows into 6
        buf.add(
            rng.normal(size=(2, 3)),
            rng.uniform(-1, 1, (2, 2)),
            rng.normal(size=2),
            rng.normal(size=(2, 3)),
            rng.random(2) < 0.2,
            rng.random(2) < 0.2,
        )
    if prioritized:
        buf.update_priorities(np.arange(12), rng.random(12))
    path = tmp_path / "replay.npz"
    buf.save(path)
    assert os.listdir(tmp_path) == ["replay.npz"]  # no temp file left behind
    other = ReplayBuffer(**kw)
    other.load(path)
    for name in ("obs", "action", "reward", "next_obs", "terminated", "done", "valid"):
        np.testing.assert_array_equal(getattr(other, name), getattr(buf, name), err_msg=name)
    assert (other.pos, other.full, len(other)) == (buf.pos, buf.full, len(buf))
    a, b = buf.sample(32, np.random.default_rng(5)), other.sample(32, np.random.default_rng(5))
    for x, y in zip(a, b, strict=True):
        if x is not None:
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_load_partially_filled_buffer(tmp_path):
    buf = ReplayBuffer(obs_dim=2, act_dim=1, capacity=100)
    fill(buf, range(7))
    buf.save(tmp_path / "b.npz")
    other = ReplayBuffer(obs_dim=2, act_dim=1, capacity=100)
    other.load(tmp_path / "b.npz")
    assert len(other) == 7 and not other.full
    np.testing.assert_array_equal(other.reward[:7, 0], np.arange(7))


def test_load_rejects_corrupt_and_incompatible_files(tmp_path):
    buf = ReplayBuffer(obs_dim=2, act_dim=1, capacity=10)
    fill(buf, range(4))
    good = tmp_path / "good.npz"
    buf.save(good)

    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip file at all")
    with pytest.raises(ValueError, match="garbage.npz"):
        buf.load(garbage)

    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ValueError, match="cut.npz"):
        buf.load(cut)

    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, obs=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="foreign.npz.*not a flightrl replay"):
        buf.load(foreign)

    with pytest.raises(ValueError, match="good.npz.*obs_dim"):
        ReplayBuffer(obs_dim=3, act_dim=1, capacity=10).load(good)

    with pytest.raises(ValueError, match="missing.npz"):
        buf.load(tmp_path / "missing.npz")


@pytest.mark.slow
def test_one_million_transitions_save_and_load_in_seconds(tmp_path):
    buf = ReplayBuffer(obs_dim=60, act_dim=4, capacity=1_000_000, n_envs=8)
    buf.obs[:] = 1.0
    buf.pos, buf.full = 0, True
    buf.valid[:] = True
    t0 = time.perf_counter()
    buf.save(tmp_path / "big.npz")
    t1 = time.perf_counter()
    buf.load(tmp_path / "big.npz")
    t2 = time.perf_counter()
    assert buf.obs[-1, -1, -1] == 1.0 and buf.n_valid == 1_000_000
    assert t1 - t0 < 15 and t2 - t1 < 15, (t1 - t0, t2 - t1)


def test_a_shared_buffer_sees_what_a_forked_process_adds():
    import multiprocessing as mp

    buf = ReplayBuffer(obs_dim=3, act_dim=2, capacity=8)
    fill(buf, [0, 1])
    buf.share_memory_()
    assert buf.reward[1, 0] == 1.0  # the contents moved with the arrays
    parent, child = mp.get_context("fork").Pipe()

    def writer():
        fill(buf, [7, 8, 9])
        child.send(buf.cursor())

    proc = mp.get_context("fork").Process(target=writer)
    proc.start()
    cursor = parent.recv()
    proc.join()
    assert len(buf) == 2  # this copy's bookkeeping is its own until it adopts the writer's
    buf.set_cursor(cursor)
    assert len(buf) == 5 and buf.cursor() == (5, False, 5)
    assert set(buf.sample(500, np.random.default_rng(0)).reward.numpy().tolist()) == {0, 1, 7, 8, 9}
    with pytest.raises(ValueError, match="prioritised"):
        ReplayBuffer(obs_dim=3, act_dim=2, capacity=8, prioritized=True).share_memory_()
