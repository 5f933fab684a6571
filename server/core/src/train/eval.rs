//! Evaluation over many starts: how far given controllers fall from optimal play, and from
//! where.
//!
//! One test start says little about learned guards: a trial is trained and tested from the same
//! fixed starts, and a person (or another invader) does not start there. Here N starts are drawn
//! from a seed, each is played twice (by the controllers under test, then with every slot
//! Apollonius), and the payoffs are compared start by start.
//!
//! ## Starts
//! [`Start::Regions`]: every player uniformly in its training region, the rule training
//! uses ([`region_starts`]). [`Start::Arena`]: across the whole arena ([`arena_starts`]).
//! Either way a draw in which the game is over at once (an invader inside the territory or
//! within capture range) is drawn again.
//!
//! ## Determinism
//! The N starts come from one sequential stream: ChaCha8 seeded with the seed, stream 0, drawn
//! start after start, so the first k of N starts are the same starts for every N >= k. Test
//! episodes do not explore, so playing draws nothing. Starts are played in parallel on rayon's
//! pool and collected in order: the numbers do not depend on the number of threads.
//!
//! ## Unstoppable starts
//! A start from which optimal guards cannot stop the invader (the optimal episode ends
//! `reached`, or at payoff 0) says nothing about the guards under test and has no ratio: it is
//! counted apart ([`proto::Unstoppable`]) and left out of the means, the ratio and the worst
//! start.

use proto::{EvalReport, OutcomeCounts, PanelReport, PanelRow, Pose, Role, StartResult};
use proto::{Start, Unstoppable};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::facl::Rates;
use crate::game::{Game, Outcome, Scenario, Vec2};
use crate::policies::{Controller, EpisodeSummary, Match, optimal_episode};

/// Draws tried before a start whose game is over at once is kept anyway.
const REDRAWS: usize = 1000;

/// Draws a start in every slot's training region; redraws (up to 1000 times) a draw in which an
/// invader would end at once, inside the territory or within capture range.
pub fn region_starts(game: &mut Game, rng: &mut ChaCha8Rng, out: &mut Vec<Pose>) {
    for _ in 0..REDRAWS {
        out.clear();
        for p in game.scenario().players() {
            let r = p.training_region;
            out.push(Pose {
                x: uniform(rng, r.x),
                y: uniform(rng, r.y),
                heading: uniform(rng, r.heading),
            });
        }
        game.reset(out);
        if !game.is_over() {
            return;
        }
    }
}

/// Draws a start across the whole arena, where a person might begin rather than where training
/// did. With C the territory's centre, R its radius and D the distance from C to the farthest
/// arena corner:
/// - each invader is uniform on the part of the arena at least `R + (D - R) / 2` from C (drawn
///   uniformly on the arena and redrawn while closer; kept after 1000 tries), so it starts far
///   out, on some side of the territory;
/// - guard k, paired with invader `k mod invaders` at I, is uniform on the rectangle along the
///   segment from C to I: at `C + t (I - C) + s n`, t uniform on [0, 1], s uniform on
///   [-|CI|/2, |CI|/2], n the unit normal of CI (redrawn while outside the arena), so it stands
///   somewhere between the territory and that invader's side, not on the line itself;
/// - every heading is uniform on [-pi, pi).
///
/// The whole draw is redrawn (up to 1000 times) when the game is over at once.
pub fn arena_starts(game: &mut Game, rng: &mut ChaCha8Rng, out: &mut Vec<Pose>) {
    let spec = game.scenario().spec().clone();
    let a = spec.arena;
    let c = Vec2::new(spec.territory.center[0], spec.territory.center[1]);
    let corners = [
        (a.x_min, a.y_min),
        (a.x_min, a.y_max),
        (a.x_max, a.y_min),
        (a.x_max, a.y_max),
    ];
    let far = corners
        .iter()
        .map(|&(x, y)| (Vec2::new(x, y) - c).norm())
        .fold(0.0, f64::max);
    let r_min = spec.territory.radius + (far - spec.territory.radius) / 2.0;
    let in_arena =
        |p: Vec2| (a.x_min..=a.x_max).contains(&p.x) && (a.y_min..=a.y_max).contains(&p.y);
    let invaders: Vec<usize> = game.scenario().invaders().to_vec();
    for _ in 0..REDRAWS {
        out.clear();
        out.resize(
            spec.players.len(),
            Pose {
                x: 0.0,
                y: 0.0,
                heading: 0.0,
            },
        );
        let mut at = vec![c; invaders.len()];
        for (k, &slot) in invaders.iter().enumerate() {
            let mut p = c;
            for _ in 0..REDRAWS {
                p = Vec2::new(
                    uniform(rng, [a.x_min, a.x_max]),
                    uniform(rng, [a.y_min, a.y_max]),
                );
                if (p - c).norm() >= r_min {
                    break;
                }
            }
            at[k] = p;
            out[slot] = pose(rng, p);
        }
        for (k, &slot) in game.scenario().guards().iter().enumerate() {
            let i = at.get(k % at.len().max(1)).copied().unwrap_or(c);
            let d = i - c;
            let n = Vec2::new(-d.y, d.x) / d.norm().max(f64::MIN_POSITIVE);
            let mut p = c;
            for _ in 0..REDRAWS {
                let t = uniform(rng, [0.0, 1.0]);
                let s = uniform(rng, [-0.5, 0.5]) * d.norm();
                p = c + d * t + n * s;
                if in_arena(p) {
                    break;
                }
            }
            out[slot] = pose(rng, p);
        }
        game.reset(out);
        if !game.is_over() {
            return;
        }
    }
}

/// Draws a start the share `share` (0 to 1) of the way from the training regions to the arena:
/// a region start and an arena start are drawn ([`region_starts`], then [`arena_starts`]) and
/// each player is put at `r + share (a - r)` of its two positions, with its region start's
/// heading. Share 0 is a region start, share 1 an arena start's positions. Redrawn (up to 1000
/// times) while the game is over at once. Training's curriculum ([`proto::Start`]).
pub fn widening_starts(game: &mut Game, rng: &mut ChaCha8Rng, share: f64, out: &mut Vec<Pose>) {
    let mut far = Vec::with_capacity(out.len());
    for _ in 0..REDRAWS {
        region_starts(game, rng, out);
        arena_starts(game, rng, &mut far);
        for (p, a) in out.iter_mut().zip(&far) {
            p.x += share * (a.x - p.x);
            p.y += share * (a.y - p.y);
        }
        game.reset(out);
        if !game.is_over() {
            return;
        }
    }
}

fn pose(rng: &mut ChaCha8Rng, p: Vec2) -> Pose {
    Pose {
        x: p.x,
        y: p.y,
        heading: uniform(rng, [-std::f64::consts::PI, std::f64::consts::PI]),
    }
}

pub(super) fn uniform(rng: &mut ChaCha8Rng, [lo, hi]: [f64; 2]) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

/// One start drawn from `from` into `out` (cleared first). `share` is widening's place in its
/// curriculum (0: the training regions, 1: the arena), which training sets from the epoch;
/// outside training, widening is its last epoch. The other words ignore it.
pub fn start_from(
    game: &mut Game,
    rng: &mut ChaCha8Rng,
    from: Start,
    share: f64,
    out: &mut Vec<Pose>,
) {
    match from {
        Start::Scenario => {
            out.clear();
            out.extend(game.scenario().players().iter().map(|p| p.start));
        }
        Start::Regions => region_starts(game, rng, out),
        Start::Arena => arena_starts(game, rng, out),
        Start::Widening => widening_starts(game, rng, share, out),
        Start::Mixed => {
            if rng.random::<bool>() {
                region_starts(game, rng, out)
            } else {
                arena_starts(game, rng, out)
            }
        }
    }
}

/// `n` starts drawn from `from` on one stream of `seed` (see the module doc).
pub fn draw_starts(scenario: &Scenario, from: Start, n: usize, seed: u64) -> Vec<Vec<Pose>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut game = Game::new(scenario.clone());
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let mut start = Vec::with_capacity(scenario.players().len());
        start_from(&mut game, &mut rng, from, 1.0, &mut start);
        out.push(start);
    }
    out
}

/// One test episode (no learning, no exploration) of `controllers` from `starts`.
pub fn play(scenario: &Scenario, controllers: &[Controller], starts: &[Pose]) -> EpisodeSummary {
    let mut m = Match::new(Game::new(scenario.clone()), controllers.to_vec());
    m.reset(starts);
    let rates = Rates::for_epoch(scenario, 0);
    // Test episodes do not explore, so the generator is never drawn from.
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    m.run(&rates, false, &mut rng, None)
}

/// Every slot Apollonius from each of `starts`, in parallel, in order.
pub fn optimal_results(scenario: &Scenario, starts: &[Vec<Pose>]) -> Vec<EpisodeSummary> {
    let game = Game::new(scenario.clone());
    starts
        .par_iter()
        .map(|s| optimal_episode(&game, s, None))
        .collect()
}

/// Each of `starts` played by `controllers`, beside its optimal result (`optimal[k]` is start
/// k's, from [`optimal_results`]), in parallel, in order.
pub fn evaluate(
    scenario: &Scenario,
    controllers: &[Controller],
    starts: &[Vec<Pose>],
    optimal: &[EpisodeSummary],
) -> Vec<StartResult> {
    assert_eq!(starts.len(), optimal.len(), "one optimal result per start");
    starts
        .par_iter()
        .zip(optimal.par_iter())
        .enumerate()
        .map(|(index, (s, o))| {
            let r = play(scenario, controllers, s);
            StartResult {
                index,
                starts: s.clone(),
                outcome: r.outcome,
                payoff: r.payoff,
                optimal_outcome: o.outcome,
                optimal_payoff: o.payoff,
            }
        })
        .collect()
}

/// Whether optimal guards fail to stop the invader from this start (see the module doc).
pub fn unstoppable(r: &StartResult) -> bool {
    r.optimal_outcome == Outcome::Reached || r.optimal_payoff <= 0.0
}

/// `payoff / optimal_payoff` of one start, `None` for an unstoppable one.
pub fn start_ratio(r: &StartResult) -> Option<f64> {
    (!unstoppable(r)).then(|| r.payoff / r.optimal_payoff)
}

/// The aggregates of per-start results (see [`EvalReport`] for each field).
pub fn report(scenario: &Scenario, from: Start, seed: u64, results: &[StartResult]) -> EvalReport {
    let (apart, counted): (Vec<&StartResult>, Vec<&StartResult>) =
        results.iter().partition(|r| unstoppable(r));
    let mean = |xs: &[&StartResult], f: fn(&StartResult) -> f64| {
        (!xs.is_empty()).then(|| xs.iter().map(|r| f(r)).sum::<f64>() / xs.len() as f64)
    };
    let mean_payoff = mean(&counted, |r| r.payoff);
    let mean_optimal_payoff = mean(&counted, |r| r.optimal_payoff);
    let worst = counted
        .iter()
        .min_by(|a, b| {
            let (ra, rb) = (a.payoff / a.optimal_payoff, b.payoff / b.optimal_payoff);
            ra.total_cmp(&rb).then(a.index.cmp(&b.index))
        })
        .map(|r| (*r).clone());
    let mut ratios: Vec<f64> = counted
        .iter()
        .map(|r| r.payoff / r.optimal_payoff)
        .collect();
    ratios.sort_by(f64::total_cmp);
    let tenth = ratios.len().div_ceil(10);
    let worst_tenth = (tenth > 0).then(|| ratios[..tenth].iter().sum::<f64>() / tenth as f64);
    EvalReport {
        scenario: scenario.name().to_owned(),
        starts_from: from,
        seed,
        n: results.len(),
        counted: counted.len(),
        mean_payoff,
        mean_optimal_payoff,
        ratio: mean_payoff.zip(mean_optimal_payoff).map(|(p, o)| p / o),
        outcomes: counts(&counted),
        unstoppable: Unstoppable {
            n: apart.len(),
            mean_payoff: mean(&apart, |r| r.payoff),
            outcomes: counts(&apart),
        },
        worst,
        worst_tenth,
    }
}

fn counts(rs: &[&StartResult]) -> OutcomeCounts {
    let mut c = OutcomeCounts::default();
    for r in rs {
        match r.outcome {
            Outcome::Captured => c.captured += 1,
            Outcome::Reached => c.reached += 1,
            Outcome::Mixed => c.mixed += 1,
            Outcome::Timeout => c.timeout += 1,
        }
    }
    c
}

/// One invader of a panel: its name and one controller per slot (the guard slots' are ignored).
#[derive(Debug, Clone)]
pub struct PanelInvader {
    pub name: String,
    pub controllers: Vec<Controller>,
}

/// The starts a panel plays besides the test starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PanelStarts {
    pub from: Start,
    /// How many (0: the test starts only).
    pub n: usize,
    pub seed: u64,
}

/// `guards` (one controller per slot; the invader slots' are ignored) against each invader of
/// `panel`, from the test starts and from `starts`. The optimal episodes are played once and
/// shared by every row, since they do not depend on who is tested.
pub fn panel(
    scenario: &Scenario,
    guards: &[Controller],
    panel: &[PanelInvader],
    starts: PanelStarts,
) -> PanelReport {
    let test = vec![super::test_starts(scenario)];
    let test_optimal = optimal_results(scenario, &test);
    let drawn = draw_starts(scenario, starts.from, starts.n, starts.seed);
    let drawn_optimal = optimal_results(scenario, &drawn);
    let rows: Vec<PanelRow> = panel
        .iter()
        .map(|inv| {
            let controllers = by_role(scenario, guards, &inv.controllers);
            let t = evaluate(scenario, &controllers, &test, &test_optimal).remove(0);
            let report = (starts.n > 0).then(|| {
                let rs = evaluate(scenario, &controllers, &drawn, &drawn_optimal);
                report(scenario, starts.from, starts.seed, &rs)
            });
            PanelRow {
                invader: inv.name.clone(),
                test_ratio: start_ratio(&t),
                test: t,
                starts: report,
            }
        })
        .collect();
    let robustness = rows
        .iter()
        .flat_map(|r| [r.test_ratio, r.starts.as_ref().and_then(|s| s.ratio)])
        .flatten()
        .min_by(f64::total_cmp);
    PanelReport {
        scenario: scenario.name().to_owned(),
        guards: scenario
            .guards()
            .iter()
            .map(|&g| guards[g].label().as_str().to_owned())
            .collect(),
        rows,
        robustness,
    }
}

/// Each guard slot's controller from `guards`, each invader slot's from `invaders`.
fn by_role(scenario: &Scenario, guards: &[Controller], invaders: &[Controller]) -> Vec<Controller> {
    scenario
        .players()
        .iter()
        .enumerate()
        .map(|(slot, p)| match p.role {
            Role::Guard => guards[slot].clone(),
            Role::Invader => invaders[slot].clone(),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::game::builtin;

    fn paper() -> Scenario {
        Scenario::new(builtin("paper-two-guards").unwrap()).unwrap()
    }

    #[test]
    fn starts_are_the_same_for_a_seed_and_a_prefix_for_fewer() {
        let s = paper();
        for from in [Start::Regions, Start::Arena] {
            let a = draw_starts(&s, from, 20, 7);
            assert_eq!(a, draw_starts(&s, from, 20, 7));
            assert_eq!(a[..5], draw_starts(&s, from, 5, 7)[..]);
            assert_ne!(a, draw_starts(&s, from, 20, 8));
        }
    }

    #[test]
    fn region_starts_lie_in_the_training_regions_and_the_game_is_not_over() {
        let s = paper();
        let mut game = Game::new(s.clone());
        for start in draw_starts(&s, Start::Regions, 200, 3) {
            for (p, spec) in start.iter().zip(s.players()) {
                let r = spec.training_region;
                assert!((r.x[0]..r.x[1]).contains(&p.x) && (r.y[0]..r.y[1]).contains(&p.y));
            }
            game.reset(&start);
            assert!(!game.is_over());
        }
    }

    #[test]
    fn arena_starts_follow_their_rule() {
        let s = paper();
        let spec = s.spec();
        let (a, c) = (spec.arena, spec.territory.center);
        let c = Vec2::new(c[0], c[1]);
        // The farthest corner of the paper's arena from (22, 8) is (0, 30).
        let far = (Vec2::new(0.0, 30.0) - c).norm();
        let r_min = spec.territory.radius + (far - spec.territory.radius) / 2.0;
        let mut game = Game::new(s.clone());
        for start in draw_starts(&s, Start::Arena, 200, 3) {
            let i = Vec2::new(start[2].x, start[2].y);
            assert!((i - c).norm() >= r_min, "{start:?}");
            for g in &start[..2] {
                let p = Vec2::new(g.x, g.y);
                assert!((a.x_min..=a.x_max).contains(&p.x) && (a.y_min..=a.y_max).contains(&p.y));
                // Within the rectangle along C -> I: projection in [0, |CI|], offset <= |CI|/2.
                let d = i - c;
                let t = (p - c).dot(&d) / d.norm_squared();
                let off = ((p - c) - d * t).norm();
                assert!((-1e-9..=1.0 + 1e-9).contains(&t) && off <= d.norm() / 2.0 + 1e-9);
            }
            game.reset(&start);
            assert!(!game.is_over());
        }
    }

    #[test]
    fn mixed_starts_are_region_or_arena_starts_by_a_coin_from_the_same_stream() {
        let s = paper();
        let mut game = Game::new(s.clone());
        let (mut out, mut by_hand) = (vec![], vec![]);
        let mut regions = 0;
        for k in 0..200u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(k);
            start_from(&mut game, &mut rng, Start::Mixed, 0.0, &mut out);
            let mut again = ChaCha8Rng::seed_from_u64(k);
            if again.random::<bool>() {
                region_starts(&mut game, &mut again, &mut by_hand);
                regions += 1;
            } else {
                arena_starts(&mut game, &mut again, &mut by_hand);
            }
            assert_eq!(out, by_hand, "seed {k}");
        }
        // A fair coin: 100 of 200 expected, standard deviation 7.1; 4.9 of them either way
        // (65 to 135) happens less than once in a million seeds.
        assert!(
            (65..=135).contains(&regions),
            "{regions} region starts of 200"
        );
    }

    #[test]
    fn widening_starts_lie_the_share_of_the_way_from_a_region_start_to_an_arena_start() {
        let s = paper();
        let mut game = Game::new(s.clone());
        let (mut out, mut region, mut arena) = (vec![], vec![], vec![]);
        let mut checked = 0;
        for k in 0..200u64 {
            let share = (k % 11) as f64 / 10.0;
            let mut rng = ChaCha8Rng::seed_from_u64(k);
            widening_starts(&mut game, &mut rng, share, &mut out);
            assert!(!game.is_over(), "share {share}: {out:?}");
            // The same stream again, by hand: the first region and arena draws. When the widened
            // draw was kept at once (the usual case), it is the mix of exactly these two.
            let mut again = ChaCha8Rng::seed_from_u64(k);
            region_starts(&mut game, &mut again, &mut region);
            arena_starts(&mut game, &mut again, &mut arena);
            let mixed: Vec<Pose> = region
                .iter()
                .zip(&arena)
                .map(|(r, a)| Pose {
                    x: r.x + share * (a.x - r.x),
                    y: r.y + share * (a.y - r.y),
                    heading: r.heading,
                })
                .collect();
            game.reset(&mixed);
            if game.is_over() {
                continue;
            }
            assert_eq!(out, mixed, "share {share}");
            checked += 1;
        }
        assert!(checked > 150, "only {checked} of 200 kept their first draw");
        // Share 0 is a region start, drawn from the same stream as training's.
        let mut a = ChaCha8Rng::seed_from_u64(9);
        let mut b = ChaCha8Rng::seed_from_u64(9);
        widening_starts(&mut game, &mut a, 0.0, &mut out);
        region_starts(&mut game, &mut b, &mut region);
        assert_eq!(out, region);
    }

    #[test]
    fn the_report_agrees_with_starts_played_one_by_one() {
        let s = paper();
        let game = Game::new(s.clone());
        let starts = draw_starts(&s, Start::Arena, 12, 5);
        let controllers = vec![
            Controller::Straight,
            Controller::Straight,
            Controller::Apollonius,
        ];
        let optimal = optimal_results(&s, &starts);
        let results = evaluate(&s, &controllers, &starts, &optimal);
        let r = report(&s, Start::Arena, 5, &results);
        let (mut sum, mut sum_opt, mut counted, mut captured, mut apart) = (0.0, 0.0, 0, 0, 0);
        let mut worst = (f64::INFINITY, usize::MAX);
        for (k, st) in starts.iter().enumerate() {
            let mine = play(&s, &controllers, st);
            let opt = optimal_episode(&game, st, None);
            assert_eq!(
                (results[k].payoff, results[k].optimal_payoff),
                (mine.payoff, opt.payoff)
            );
            if opt.outcome == Outcome::Reached || opt.payoff <= 0.0 {
                apart += 1;
                continue;
            }
            counted += 1;
            sum += mine.payoff;
            sum_opt += opt.payoff;
            captured += usize::from(mine.outcome == Outcome::Captured);
            if mine.payoff / opt.payoff < worst.0 {
                worst = (mine.payoff / opt.payoff, k);
            }
        }
        assert_eq!((r.n, r.counted, r.unstoppable.n), (12, counted, apart));
        assert!(counted > 0, "some start must count");
        assert!((r.mean_payoff.unwrap() - sum / counted as f64).abs() < 1e-12);
        assert!((r.mean_optimal_payoff.unwrap() - sum_opt / counted as f64).abs() < 1e-12);
        assert!((r.ratio.unwrap() - sum / sum_opt).abs() < 1e-12);
        assert_eq!(r.outcomes.captured, captured);
        let w = r.worst.unwrap();
        assert_eq!(w.index, worst.1);
        assert_eq!(w.starts, starts[worst.1]);
    }

    #[test]
    fn unstoppable_starts_are_counted_apart() {
        let s = paper();
        let r = |payoff, optimal_payoff, optimal_outcome| StartResult {
            index: 0,
            starts: vec![],
            outcome: Outcome::Captured,
            payoff,
            optimal_outcome,
            optimal_payoff,
        };
        let results = vec![
            r(2.0, 4.0, Outcome::Captured),
            r(0.5, 0.0, Outcome::Reached),
            r(3.0, 0.0, Outcome::Timeout),
            r(6.0, 4.0, Outcome::Captured),
        ];
        let rep = report(&s, Start::Regions, 0, &results);
        assert_eq!((rep.n, rep.counted, rep.unstoppable.n), (4, 2, 2));
        assert_eq!(rep.ratio, Some(1.0));
        assert_eq!(rep.unstoppable.mean_payoff, Some(1.75));
        assert_eq!(rep.worst.unwrap().payoff, 2.0);
        // Two counted starts: their worst tenth is the worse one, 2 / 4.
        assert_eq!(rep.worst_tenth, Some(0.5));
        let none = report(&s, Start::Regions, 0, &results[1..3]);
        assert_eq!(
            (none.ratio, none.worst, none.worst_tenth),
            (None, None, None)
        );
        // Twenty-one counted starts at ratios 0.0, 0.05, ..., 1.0: the worst tenth is the
        // three lowest (21 / 10 rounded up), mean 0.05.
        let many: Vec<StartResult> = (0..21)
            .map(|k| r(k as f64 / 5.0, 4.0, Outcome::Captured))
            .collect();
        let rep = report(&s, Start::Regions, 0, &many);
        assert!(
            (rep.worst_tenth.unwrap() - 0.05).abs() < 1e-12,
            "{:?}",
            rep.worst_tenth
        );
    }

    #[test]
    fn optimal_guards_against_the_optimal_invader_have_ratio_one() {
        let s = paper();
        let apollonius = vec![Controller::Apollonius; 3];
        let starts = PanelStarts {
            from: Start::Regions,
            n: 6,
            seed: 1,
        };
        let p = panel(&s, &apollonius, &p_invaders(), starts);
        assert_eq!(p.rows[0].test_ratio, Some(1.0));
        assert_eq!(p.rows[0].starts.as_ref().unwrap().ratio, Some(1.0));
        let ratios = [
            p.rows[1].test_ratio.unwrap(),
            p.rows[1].starts.as_ref().unwrap().ratio.unwrap(),
            1.0,
        ];
        assert_eq!(p.robustness, ratios.into_iter().min_by(f64::total_cmp));
        // Deterministic for a seed.
        assert_eq!(p, panel(&s, &apollonius, &p_invaders(), starts));
    }

    fn p_invaders() -> Vec<PanelInvader> {
        vec![
            PanelInvader {
                name: "apollonius".into(),
                controllers: vec![Controller::Apollonius; 3],
            },
            PanelInvader {
                name: "straight".into(),
                controllers: vec![Controller::Straight; 3],
            },
        ]
    }
}
