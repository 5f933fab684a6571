//! Microseconds per player-step of the Apollonius policy: the full scan against the warm start.
//!
//! `cargo run --release --locked -p territory-core --example apollonius_bench [episodes]`
//!
//! Every player plays the Apollonius policy. Each episode is played twice from the same starts,
//! once per planner, in alternating order, so that noise on a shared machine falls on both. A
//! player-step is one player moved by one step: an episode of 3 players and 1000 steps is 3000.
//! The time per step (all players: one plan, one heading each, one game step) is printed too.
//! Wall time comes from `Instant`; CPU time from Linux's per-thread scheduler statistics, where
//! they exist. The examples may read the clock; the library never does.

use std::f64::consts::PI;
use std::time::{Duration, Instant};

use proto::{PlayerSpec, Pose, Role, ScenarioSpec};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use territory_core::apollonius::Planner;
use territory_core::facl::Rates;
use territory_core::game::{Game, Scenario, builtin};
use territory_core::policies::{Controller, Match};

#[derive(Default)]
struct Tally {
    wall: Duration,
    cpu_ns: Option<u64>,
    player_steps: u64,
    steps: u64,
    payoffs: Vec<f64>,
}

impl Tally {
    fn add(&mut self, wall: Duration, cpu_ns: Option<u64>, steps: u64, players: u64, payoff: f64) {
        self.wall += wall;
        self.cpu_ns = match (self.cpu_ns, cpu_ns) {
            (Some(a), Some(b)) => Some(a + b),
            (None, Some(b)) if self.payoffs.is_empty() => Some(b),
            _ => None,
        };
        self.steps += steps;
        self.player_steps += steps * players;
        self.payoffs.push(payoff);
    }

    fn report(&self, label: &str) {
        let n = self.player_steps as f64;
        let wall = self.wall.as_secs_f64() * 1e6 / n;
        let cpu = match self.cpu_ns {
            Some(ns) => format!("{:.3}", ns as f64 * 1e-3 / n),
            None => "n/a".to_owned(),
        };
        let step = self.wall.as_secs_f64() * 1e6 / self.steps as f64;
        println!(
            "  {label:<10} {wall:>7.3} us/player-step wall, {cpu:>7} cpu; {step:>7.3} us/step wall  ({} player-steps)",
            self.player_steps
        );
    }
}

/// This thread's CPU time in nanoseconds (Linux: the first field of schedstat).
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

fn play(game: &Game, starts: &[Pose], planner: Planner, tally: &mut Tally) {
    let mut g = game.clone();
    g.reset(starts);
    let n = g.players().len();
    let mut m = Match::new(g, vec![Controller::Apollonius; n]).with_planner(planner);
    let rates = Rates::frozen();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let (t0, c0) = (Instant::now(), thread_cpu_ns());
    let s = m.run(&rates, false, &mut rng, None);
    let (wall, c1) = (t0.elapsed(), thread_cpu_ns());
    let cpu = c0.zip(c1).map(|(a, b)| b - a);
    tally.add(wall, cpu, s.steps, n as u64, s.payoff);
}

/// Starts drawn in each player's training region, as a training episode draws them.
fn region_starts(game: &mut Game, rng: &mut ChaCha8Rng) -> Vec<Pose> {
    loop {
        let starts: Vec<Pose> = game
            .scenario()
            .players()
            .iter()
            .map(|p| {
                let r = p.training_region;
                Pose {
                    x: rng.random_range(r.x[0]..r.x[1]),
                    y: rng.random_range(r.y[0]..r.y[1]),
                    heading: rng.random_range(r.heading[0]..r.heading[1]),
                }
            })
            .collect();
        game.reset(&starts);
        if !game.is_over() {
            return starts;
        }
    }
}

/// A player with a random start anywhere in the paper's arena, trained from that start.
fn player(rng: &mut ChaCha8Rng, role: Role, speed: f64) -> PlayerSpec {
    let (x, y) = (rng.random_range(1.0..29.0), rng.random_range(1.0..29.0));
    let heading = rng.random_range(-PI..PI);
    PlayerSpec {
        role,
        speed,
        start: Pose { x, y, heading },
        training_region: proto::RegionSpec {
            x: [x, x],
            y: [y, y],
            heading: [heading, heading],
        },
    }
}

/// Three guards of speed 1 and one invader 1.1 to 1.6 times faster, anywhere in the paper's
/// arena, with the paper's territory, capture radius and time step.
fn three_guards(rng: &mut ChaCha8Rng) -> Game {
    let mut spec: ScenarioSpec = builtin("paper-two-guards").expect("built in");
    spec.name = "three-guards-random".to_owned();
    let mut players: Vec<PlayerSpec> = (0..3).map(|_| player(rng, Role::Guard, 1.0)).collect();
    let vi = rng.random_range(1.1..1.6);
    players.push(player(rng, Role::Invader, vi));
    spec.players = players;
    Game::new(Scenario::new(spec).expect("a valid scenario"))
}

fn bench(label: &str, episodes: usize, mut next: impl FnMut(usize) -> (Game, Vec<Pose>)) {
    let (mut full, mut warm) = (Tally::default(), Tally::default());
    for e in 0..episodes {
        let (game, starts) = next(e);
        if e % 2 == 0 {
            play(&game, &starts, Planner::full_scan(), &mut full);
            play(&game, &starts, Planner::new(), &mut warm);
        } else {
            play(&game, &starts, Planner::new(), &mut warm);
            play(&game, &starts, Planner::full_scan(), &mut full);
        }
    }
    let worst = full
        .payoffs
        .iter()
        .zip(&warm.payoffs)
        .map(|(a, b)| (a - b).abs() / a.abs().max(1e-12))
        .fold(0.0, f64::max);
    println!("{label}: {episodes} episodes, every player Apollonius");
    full.report("full scan");
    warm.report("warm");
    println!("  largest relative payoff difference: {worst:.2e}");
}

fn main() {
    let episodes: usize = std::env::args()
        .nth(1)
        .map(|a| a.parse().expect("episodes: a number"))
        .unwrap_or(40);
    let paper = Game::new(Scenario::new(builtin("paper-two-guards").unwrap()).unwrap());
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    bench("paper-two-guards", episodes, |e| {
        let mut g = paper.clone();
        // The first episode from the test starts, the others from training-region starts.
        let starts = if e == 0 {
            g.scenario().players().iter().map(|p| p.start).collect()
        } else {
            region_starts(&mut g, &mut rng)
        };
        (g, starts)
    });
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    bench("three-guards-random", episodes, |_| {
        loop {
            let g = three_guards(&mut rng);
            if !g.is_over() {
                let starts = g.scenario().players().iter().map(|p| p.start).collect();
                return (g, starts);
            }
        }
    });
}
