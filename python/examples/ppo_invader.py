"""SB3's PPO trains the invader against the Apollonius guards on the games stepped in Rust
(`territory_env.sb3.VecEnv`), and measures it against optimal play from the same 100 starts of
the training regions; writes the learning curve as a PNG.

    pip install './python[sb3]' matplotlib
    python python/examples/ppo_invader.py --minutes 10 --out ppo_invader.png

The environment as it ships, with the settings docs/python.md gives for learning: a decision
every 0.1 s (`decision_steps=10`), a turn on [-1, 1] (`action="normalized"`), float32
observations, and minus the payoff at the end as the reward (`rewards="payoff"`).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import territory_env as te
from territory_env.sb3 import VecEnv

SETTINGS = dict(guards="apollonius", decision_steps=10, action="normalized", dtype="float32")


def first_payoffs(n: int, seed: int, act) -> np.ndarray:
    """Each of `n` games' payoff at its first end, from the starts `seed` draws in the training
    regions, every learner taking `act(env, obs)`."""
    env = te.VecEnv(n, start="regions", autoreset_mode="same_step", **SETTINGS)
    obs, _ = env.reset(seed=seed)
    out = np.full(n, np.nan)
    while np.isnan(out).any():
        obs, _, _, _, info = env.step(act(env, obs))
        if info:
            ended = info["_final_obs"] & np.isnan(out)
            out[ended] = info["final_info"]["payoff"][ended]
    return out


def main() -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="training time (default 10)")
    ap.add_argument("--games", type=int, default=64, help="games stepped together (default 64)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="ppo_invader.png", help="the learning curve (PNG)")
    ap.add_argument("--rewards", default="payoff", help="payoff (minus the payoff at the end) or paper (eq. 23)")
    args = ap.parse_args()

    starts, eval_seed = 100, 12345
    optimal = first_payoffs(starts, eval_seed, lambda env, obs: env.optimal_actions()).mean()
    print(f"optimal play from the {starts} region starts: {optimal:.3f}")
    env = VecEnv(args.games, start="regions", rewards=args.rewards, threads=2, **SETTINGS)
    model = PPO("MlpPolicy", env, n_steps=128, batch_size=1024, n_epochs=5, gamma=0.995,
                learning_rate=3e-4, ent_coef=0.0, seed=args.seed, device="cpu", verbose=0)
    curve: list[tuple[float, int, float]] = []
    t0 = time.perf_counter()

    def evaluate() -> float:
        greedy = lambda env, obs: model.predict(obs, deterministic=True)[0]  # noqa: E731
        mean = first_payoffs(starts, eval_seed, greedy).mean()
        curve.append((time.perf_counter() - t0, model.num_timesteps, mean))
        print(f"{curve[-1][0]:7.0f} s {model.num_timesteps:9d} decisions: payoff {mean:.3f} "
              f"({mean / optimal - 1:+.1%} of optimal)", flush=True)
        return mean

    class Clock(BaseCallback):
        def _on_step(self) -> bool:
            return time.perf_counter() - t0 < 60 * args.minutes

        def _on_rollout_end(self) -> None:
            if len(curve) == 0 or time.perf_counter() - t0 > curve[-1][0] + 30:
                evaluate()

    evaluate()
    model.learn(total_timesteps=10**9, callback=Clock())
    final = evaluate()
    plot(curve, optimal, args.out)
    print(f"final: {final:.3f} against optimal {optimal:.3f} ({final / optimal - 1:+.1%}); curve in {args.out}")


def plot(curve, optimal: float, out: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [c[0] / 60 for c in curve]
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    ax.plot(t, [c[2] for c in curve], marker="o", label="PPO, greedy")
    ax.axhline(optimal, color="k", linestyle="--", label="optimal play")
    ax.axhline(1.1 * optimal, color="grey", linestyle=":", label="optimal + 10%")
    ax.set_xlabel("training time (min, 2 cores)")
    ax.set_ylabel("mean payoff, 100 region starts")
    ax.set_title("The invader against Apollonius guards (lower is better)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out)


if __name__ == "__main__":
    main()
