"""Seeding: an unseeded environment draws its starts from the OS's entropy, a seed repeats
them, and a VecEnv's games are seeded from `numpy.random.SeedSequence(seed).spawn(n)`, so that
runs of different seeds share no game."""

import numpy as np

import territory_env as te


def rows(obs):
    return {tuple(o) for o in np.asarray(obs)}


def test_unseeded_instances_draw_different_games():
    # Arena starts are continuous draws: two instances that drew the same start were seeded
    # alike.
    firsts = [te.InvaderEnv(start="arena").reset()[0] for _ in range(4)]
    assert len(rows(firsts)) == 4
    parallel = [te.parallel_env(start="arena").reset()[0]["invader_2"] for _ in range(4)]
    assert len(rows(parallel)) == 4
    a, b = te.VecEnv(64, start="arena"), te.VecEnv(64, start="arena")
    assert not rows(a.reset()[0]) & rows(b.reset()[0])


def test_a_seed_repeats_its_games():
    a, b = te.InvaderEnv(start="arena"), te.InvaderEnv(start="arena")
    np.testing.assert_array_equal(a.reset(seed=3)[0], b.reset(seed=3)[0])
    np.testing.assert_array_equal(a.reset()[0], b.reset()[0])
    v, w = te.VecEnv(64, start="arena"), te.VecEnv(64, start="arena", seed=3)
    np.testing.assert_array_equal(v.reset(seed=3)[0], w.reset(seed=3)[0])
    np.testing.assert_array_equal(v.reset()[0], w.reset()[0])
    # Constructed with a seed, a VecEnv has drawn its first games from it: an unseeded reset
    # draws the next.
    v.reset(seed=3)
    np.testing.assert_array_equal(te.VecEnv(64, start="arena", seed=3).reset()[0], v.reset()[0])


def test_seeds_0_and_1_share_no_game():
    n = 1024
    zero = te.VecEnv(n, start="arena").reset(seed=0)[0]
    one = te.VecEnv(n, start="arena").reset(seed=1)[0]
    assert len(rows(zero)) == n, "the games of one seed differ from each other"
    assert not rows(zero) & rows(one)
    assert len(set(te.game_seeds(0, n)) | set(te.game_seeds(1, n))) == 2 * n
