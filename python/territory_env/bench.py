"""`python -m territory_env.bench`: game steps a second, from Python.

Measures, in one run, on the paper's scenario (two guards, one invader):

- one `parallel_env` (PettingZoo's API, a dict of actions in, five dicts out, every step);
- one `InvaderEnv` against the Apollonius guards (Gymnasium's API; the guards plan in Rust);
- `VecEnv(1024)` on one and on two threads, every player steered from Python
  (`learners="all"`), and the invader alone against Apollonius guards;
- the same VecEnv through `territory_env.sb3.VecEnv` (SB3's API; with the [sb3] extra), and
  Gymnasium's `SyncVectorEnv` of 8 `InvaderEnv`s, what one builds without `VecEnv`;
- PettingZoo's MPE2 `simple_tag` (`parallel_env`, its default 3 adversaries, 1 agent and 2
  obstacles), the reference multi-agent environment in pure Python and numpy.

Actions are drawn before timing (a pool of 64 steps' worth, cycled), so what is timed is the
environment. Each figure is the median of `--repeats` runs of `--seconds` each. The Python
overhead of one environment is its time per step less the core's own time per game step (the
single-threaded `VecEnv`'s, where the per-call cost is spread over 1024 games).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import numpy as np


def _rate(step, seconds: float, per_call: int) -> float:
    """Game steps a second of `step()`, which advances `per_call` games."""
    calls = 0
    t0 = time.perf_counter()
    deadline = t0 + seconds
    while True:
        for _ in range(16):
            step()
        calls += 16
        t = time.perf_counter()
        if t >= deadline:
            return calls * per_call / (t - t0)


def _median(f, repeats: int) -> float:
    return statistics.median(f() for _ in range(repeats))


def bench_parallel(seconds: float, repeats: int) -> float:
    import territory_env as te

    env = te.parallel_env()
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    pool = [{a: rng.uniform(-np.pi, np.pi, 1) for a in env.possible_agents} for _ in range(64)]
    k = [0]

    def step():
        if not env.agents:
            env.reset()
        env.step({a: pool[k[0] % 64][a] for a in env.agents})
        k[0] += 1

    return _median(lambda: _rate(step, seconds, 1), repeats)


def bench_invader(seconds: float, repeats: int) -> float:
    import territory_env as te

    env = te.InvaderEnv(guards="apollonius")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    pool = [rng.uniform(-np.pi, np.pi, 1) for _ in range(64)]
    k = [0]

    def step():
        _, _, term, trunc, _ = env.step(pool[k[0] % 64])
        k[0] += 1
        if term or trunc:
            env.reset()

    return _median(lambda: _rate(step, seconds, 1), repeats)


def bench_vec(n: int, threads: int, learners: str, seconds: float, repeats: int) -> float:
    import territory_env as te

    env = te.VecEnv(n, learners=learners, threads=threads)
    env.reset(seed=0)
    env.action_space.seed(0)
    pool = [env.action_space.sample() for _ in range(64)]
    k = [0]

    def step():
        env.step(pool[k[0] % 64])
        k[0] += 1

    return _median(lambda: _rate(step, seconds, n), repeats)


def bench_sync(n: int, seconds: float, repeats: int) -> float:
    """Gymnasium's `SyncVectorEnv` of `n` InvaderEnvs against Apollonius guards: what a
    researcher builds without `VecEnv`."""
    import gymnasium as gym

    import territory_env as te

    env = gym.vector.SyncVectorEnv([lambda: te.InvaderEnv(guards="apollonius") for _ in range(n)])
    env.reset(seed=0)
    env.action_space.seed(0)
    pool = [env.action_space.sample() for _ in range(64)]
    k = [0]

    def step():
        env.step(pool[k[0] % 64])
        k[0] += 1

    return _median(lambda: _rate(step, seconds, n), repeats)


def bench_sb3(n: int, threads: int, seconds: float, repeats: int) -> float | None:
    """`territory_env.sb3.VecEnv(n)` against Apollonius guards, SB3's vector API (a list of
    info dicts a step); None without stable-baselines3."""
    try:
        from territory_env.sb3 import VecEnv
    except ImportError:
        return None
    env = VecEnv(n, guards="apollonius", threads=threads)
    env.reset()
    rng = np.random.default_rng(0)
    pool = [rng.uniform(-np.pi, np.pi, (n, 1)) for _ in range(64)]
    k = [0]

    def step():
        env.step(pool[k[0] % 64])
        k[0] += 1

    return _median(lambda: _rate(step, seconds, n), repeats)


def bench_mpe2(seconds: float, repeats: int) -> float | None:
    try:
        from mpe2 import simple_tag_v4 as simple_tag
    except ImportError:
        try:
            from mpe2 import simple_tag_v3 as simple_tag
        except ImportError:
            return None
    env = simple_tag.parallel_env(max_cycles=1 << 30)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    pool = [{a: int(rng.integers(env.action_space(a).n)) for a in env.possible_agents} for _ in range(64)]
    k = [0]

    def step():
        if not env.agents:
            env.reset()
        env.step({a: pool[k[0] % 64][a] for a in env.agents})
        k[0] += 1

    return _median(lambda: _rate(step, seconds, 1), repeats)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(prog="python -m territory_env.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=1.0, help="length of one timed run (default 1)")
    ap.add_argument("--repeats", type=int, default=3, help="runs per figure, the median kept (default 3)")
    ap.add_argument("--games", type=int, default=1024, help="games of the VecEnv (default 1024)")
    ap.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    args = ap.parse_args(argv)
    s, r, n = args.seconds, args.repeats, args.games

    f = {
        "parallel_env": bench_parallel(s, r),
        "invader_env_vs_apollonius": bench_invader(s, r),
        f"vecenv_{n}_all_1_thread": bench_vec(n, 1, "all", s, r),
        f"vecenv_{n}_all_2_threads": bench_vec(n, 2, "all", s, r),
        f"vecenv_{n}_invader_vs_apollonius_1_thread": bench_vec(n, 1, "invader", s, r),
        f"vecenv_{n}_invader_vs_apollonius_2_threads": bench_vec(n, 2, "invader", s, r),
        f"sb3_vecenv_{n}_invader_vs_apollonius_2_threads": bench_sb3(n, 2, s, r),
        "sync_vector_env_8_invader_vs_apollonius": bench_sync(8, s, r),
        "mpe2_simple_tag": bench_mpe2(s, r),
    }
    core_us = 1e6 / f[f"vecenv_{n}_all_1_thread"]
    one_us = 1e6 / f["parallel_env"]
    best = max(f[f"vecenv_{n}_all_1_thread"], f[f"vecenv_{n}_all_2_threads"])
    mpe = f["mpe2_simple_tag"]
    summary = {
        "steps_per_second": f,
        "core_us_per_game_step": core_us,
        "parallel_env_us_per_step": one_us,
        "parallel_env_python_overhead_us_per_step": one_us - core_us,
        "vecenv_best_over_mpe2": best / mpe if mpe else None,
        "parallel_env_over_mpe2": f["parallel_env"] / mpe if mpe else None,
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
    }
    if args.json:
        print(json.dumps(summary))
        return summary
    print(f"game steps a second (median of {r} runs of {s:g} s; {os.cpu_count()} CPUs, Python {platform.python_version()})")
    for name, v in f.items():
        print(f"  {name:45s} {'not installed (the [bench] or [sb3] extra)' if v is None else f'{v:14,.0f}'}")
    print(f"  core, per game step (VecEnv, 1 thread)      {core_us:14.3f} us")
    print(f"  parallel_env, per step                      {one_us:14.3f} us")
    print(f"  parallel_env's Python overhead per step     {one_us - core_us:14.3f} us")
    if mpe:
        print(f"  VecEnv ({best:,.0f}) over MPE2 simple_tag      {best / mpe:14,.0f} x")
        print(f"  parallel_env over MPE2 simple_tag           {f['parallel_env'] / mpe:14,.1f} x")
    return summary


if __name__ == "__main__":
    main()
