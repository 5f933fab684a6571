//! Zero-order Sugeno fuzzy inference with triangular sets (section 3.1, eqs. 9-11).
//!
//! Singleton fuzzification, product inference, weighted-average defuzzification. Each input has a
//! partition of triangular sets that overlap pairwise, so an input value belongs to at most two
//! sets whose memberships sum to one. A rule base over n inputs therefore has at most 2^n firing
//! rules, and their product strengths already sum to one: the normalisation of eq. (11) is the
//! identity. [`RuleBase::activate`] finds those rules without touching the others, which is what
//! makes a 24010-rule invader cost 32 multiply-adds per evaluation. Pure code: no I/O.

use std::f64::consts::{PI, TAU};

use proto::{AnglePartition, InputPartition};

use crate::game::observe::MAX_INPUTS;

/// The most rules that can fire at once.
pub const MAX_FIRING: usize = 1 << MAX_INPUTS;

/// How one input is partitioned.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Partition {
    /// `sets` centres spread evenly around the circle [-pi, pi), centre 0 at -pi; the last set
    /// neighbours the first, so the angle has no seam.
    Wrapping { sets: usize },
    /// `sets` centres spread evenly on [lo, hi] including both ends; inputs are clamped.
    Clamped { sets: usize, lo: f64, hi: f64 },
}

impl Partition {
    /// The partition described by a policy file or scenario.
    pub fn from_proto(p: InputPartition) -> Self {
        match p {
            InputPartition::Angle {
                sets,
                layout: AnglePartition::Wrapping,
            } => Partition::Wrapping { sets },
            InputPartition::Angle {
                sets,
                layout: AnglePartition::Ends,
            } => Partition::Clamped {
                sets,
                lo: -PI,
                hi: PI,
            },
            InputPartition::Offset { sets, range } => Partition::Clamped {
                sets,
                lo: -range,
                hi: range,
            },
            InputPartition::Distance { sets, range } => Partition::Clamped {
                sets,
                lo: 0.0,
                hi: range,
            },
            InputPartition::Bearing { sets } => Partition::Clamped {
                sets,
                lo: 0.0,
                hi: PI,
            },
        }
    }

    pub fn sets(&self) -> usize {
        match *self {
            Partition::Wrapping { sets } | Partition::Clamped { sets, .. } => sets,
        }
    }

    /// The (at most) two sets `x` belongs to: `(lower, mu_lower, upper, mu_upper)` with
    /// `mu_lower + mu_upper = 1`.
    #[inline]
    pub fn fuzzify(&self, x: f64) -> (usize, f64, usize, f64) {
        match *self {
            Partition::Wrapping { sets } => {
                let width = TAU / sets as f64;
                let u = (x + PI) / width;
                let u = u - sets as f64 * (u / sets as f64).floor();
                // u is in [0, sets]; rounding may give exactly `sets`.
                let i = (u as usize).min(sets - 1);
                let frac = (u - i as f64).clamp(0.0, 1.0);
                (i, 1.0 - frac, (i + 1) % sets, frac)
            }
            Partition::Clamped { sets, lo, hi } => {
                let width = (hi - lo) / (sets - 1) as f64;
                let u = (x.clamp(lo, hi) - lo) / width;
                let i = (u as usize).min(sets - 2);
                let frac = (u - i as f64).clamp(0.0, 1.0);
                (i, 1.0 - frac, i + 1, frac)
            }
        }
    }

    /// Membership of `x` in set `j`, computed directly from the triangle (for tests and for
    /// checking [`Partition::fuzzify`]).
    pub fn membership(&self, j: usize, x: f64) -> f64 {
        match *self {
            Partition::Wrapping { sets } => {
                let width = TAU / sets as f64;
                let centre = -PI + j as f64 * width;
                let d = crate::game::wrap_angle(x - centre).abs();
                (1.0 - d / width).max(0.0)
            }
            Partition::Clamped { sets, lo, hi } => {
                let width = (hi - lo) / (sets - 1) as f64;
                let centre = lo + j as f64 * width;
                (1.0 - (x.clamp(lo, hi) - centre).abs() / width).max(0.0)
            }
        }
    }
}

/// The firing rules for one input vector: rule indices and normalised strengths.
#[derive(Debug, Clone, Copy)]
pub struct Activation {
    len: usize,
    rules: [u32; MAX_FIRING],
    strengths: [f64; MAX_FIRING],
}

impl Default for Activation {
    fn default() -> Self {
        Self {
            len: 0,
            rules: [0; MAX_FIRING],
            strengths: [0.0; MAX_FIRING],
        }
    }
}

impl Activation {
    /// `(rule, normalised strength)` for every rule that can fire (some strengths may be 0 when
    /// an input sits exactly on a set's centre).
    pub fn iter(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        self.rules[..self.len]
            .iter()
            .zip(&self.strengths[..self.len])
            .map(|(&r, &s)| (r as usize, s))
    }

    /// sum_l phi^l c^l over the firing rules (eqs. 10, 12, 15).
    #[inline]
    pub fn dot(&self, consequents: &[f64]) -> f64 {
        let mut acc = 0.0;
        for k in 0..self.len {
            acc += self.strengths[k] * consequents[self.rules[k] as usize];
        }
        acc
    }

    /// One rule of strength 1 and no input yet.
    #[inline(always)]
    fn start(&mut self) {
        self.len = 1;
        self.rules[0] = 0;
        self.strengths[0] = 1.0;
    }

    /// Takes one more input into account: each of the first `n` rules splits into the two sets
    /// the input belongs to, `(lower offset, mu, upper offset, mu)`. Returns the new count, 2n.
    /// (`n` is passed, not read from `self.len`, so that with a known input count the loops
    /// unroll completely.)
    #[inline(always)]
    fn split(&mut self, n: usize, (a, mu_lo, b, mu_hi): (u32, f64, u32, f64)) -> usize {
        for j in 0..n {
            let (r, s) = (self.rules[j], self.strengths[j]);
            self.rules[j] = r + a;
            self.strengths[j] = s * mu_lo;
            self.rules[n + j] = r + b;
            self.strengths[n + j] = s * mu_hi;
        }
        2 * n
    }

    /// (sum_l phi^l a^l, sum_l phi^l b^l) over interleaved pairs `[a^l, b^l]`: the actor and
    /// the critic in one pass.
    #[inline]
    pub fn dot_pair(&self, pairs: &[[f64; 2]]) -> (f64, f64) {
        let (mut a, mut b) = (0.0, 0.0);
        for k in 0..self.len {
            let p = pairs[self.rules[k] as usize];
            a += self.strengths[k] * p[0];
            b += self.strengths[k] * p[1];
        }
        (a, b)
    }

    /// `[a^l, b^l] += [step_a phi^l, step_b phi^l]` for every firing rule (the updates of
    /// eqs. 17-18 with eq. 19).
    #[inline]
    pub fn add_scaled_pair(&self, pairs: &mut [[f64; 2]], step: [f64; 2]) {
        for k in 0..self.len {
            let p = &mut pairs[self.rules[k] as usize];
            p[0] += step[0] * self.strengths[k];
            p[1] += step[1] * self.strengths[k];
        }
    }
}

/// A rule base: one partition per input, one rule per combination of sets (mixed radix, first
/// input slowest).
#[derive(Debug, Clone, PartialEq)]
pub struct RuleBase {
    partitions: Vec<Partition>,
    strides: Vec<usize>,
    fast: Vec<Fast>,
    rules: usize,
}

/// A partition with its constants precomputed, for the per-step path: no division, and no
/// `floor` unless an angle is outside [-pi, pi).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Fast {
    lo: f64,
    hi: f64,
    inv_width: f64,
    sets: usize,
    wrap: bool,
    stride: u32,
}

impl Fast {
    fn new(p: Partition, stride: usize) -> Self {
        let stride = u32::try_from(stride).expect("rule bases fit u32 indices");
        match p {
            Partition::Wrapping { sets } => Self {
                lo: -PI,
                hi: PI,
                inv_width: sets as f64 / TAU,
                sets,
                wrap: true,
                stride,
            },
            Partition::Clamped { sets, lo, hi } => Self {
                lo,
                hi,
                inv_width: (sets - 1) as f64 / (hi - lo),
                sets,
                wrap: false,
                stride,
            },
        }
    }

    /// As [`Partition::fuzzify`], with the rule offsets of the two sets.
    #[inline(always)]
    fn fuzzify(&self, x: f64) -> (u32, f64, u32, f64) {
        let (i, frac, j);
        if self.wrap {
            let n = self.sets as f64;
            let mut u = (x - self.lo) * self.inv_width;
            if !(0.0..n).contains(&u) {
                u -= n * (u / n).floor();
            }
            i = (u as usize).min(self.sets - 1);
            frac = (u - i as f64).clamp(0.0, 1.0);
            j = if i + 1 == self.sets { 0 } else { i + 1 };
        } else {
            let u = (x.clamp(self.lo, self.hi) - self.lo) * self.inv_width;
            i = (u as usize).min(self.sets - 2);
            frac = (u - i as f64).clamp(0.0, 1.0);
            j = i + 1;
        }
        (
            i as u32 * self.stride,
            1.0 - frac,
            j as u32 * self.stride,
            frac,
        )
    }
}

impl RuleBase {
    /// # Panics
    /// If there are more than [`MAX_INPUTS`] inputs (scenario validation prevents it).
    pub fn new(partitions: Vec<Partition>) -> Self {
        assert!(
            partitions.len() <= MAX_INPUTS,
            "at most {MAX_INPUTS} inputs"
        );
        let mut strides = vec![1; partitions.len()];
        for k in (0..partitions.len().saturating_sub(1)).rev() {
            strides[k] = strides[k + 1] * partitions[k + 1].sets();
        }
        let rules = partitions.iter().map(Partition::sets).product();
        let fast = partitions
            .iter()
            .zip(&strides)
            .map(|(&p, &s)| Fast::new(p, s))
            .collect();
        Self {
            partitions,
            strides,
            fast,
            rules,
        }
    }

    pub fn partitions(&self) -> &[Partition] {
        &self.partitions
    }

    /// L, the number of rules.
    pub fn rules(&self) -> usize {
        self.rules
    }

    /// The firing rules for `inputs` (one value per partition), written into `out`.
    #[inline]
    pub fn activate(&self, inputs: &[f64], out: &mut Activation) {
        debug_assert_eq!(inputs.len(), self.partitions.len());
        // The paper's controllers have 3 and 5 inputs: with the count known at compile time the
        // doubling loops unroll completely.
        match self.fast.len() {
            3 => self.activate_n::<3>(inputs, out),
            4 => self.activate_n::<4>(inputs, out),
            5 => self.activate_n::<5>(inputs, out),
            _ => self.activate_dyn(inputs, out),
        }
    }

    #[inline(always)]
    fn activate_n<const N: usize>(&self, inputs: &[f64], out: &mut Activation) {
        out.start();
        let mut n = 1;
        for (f, &x) in self.fast[..N].iter().zip(&inputs[..N]) {
            n = out.split(n, f.fuzzify(x));
        }
        out.len = n;
    }

    fn activate_dyn(&self, inputs: &[f64], out: &mut Activation) {
        out.start();
        let mut n = 1;
        for (f, &x) in self.fast.iter().zip(inputs) {
            n = out.split(n, f.fuzzify(x));
        }
        out.len = n;
    }

    /// The normalised strength of every rule, by the definition of eqs. (9) and (11): a pass over
    /// all L rules. Only for tests and checks; the game never calls it.
    pub fn dense_strengths(&self, inputs: &[f64]) -> Vec<f64> {
        let mut psi = vec![0.0; self.rules];
        for (l, v) in psi.iter_mut().enumerate() {
            let mut prod = 1.0;
            for (k, p) in self.partitions.iter().enumerate() {
                let set = (l / self.strides[k]) % p.sets();
                prod *= p.membership(set, inputs[k]);
            }
            *v = prod;
        }
        let total: f64 = psi.iter().sum();
        psi.iter_mut().for_each(|v| *v /= total);
        psi
    }
}

#[cfg(test)]
mod tests {
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    fn paper_invader() -> RuleBase {
        let off = Partition::Clamped {
            sets: 7,
            lo: -30.0,
            hi: 30.0,
        };
        RuleBase::new(vec![Partition::Wrapping { sets: 10 }, off, off, off, off])
    }

    #[test]
    fn memberships_sum_to_one_everywhere() {
        let parts = [
            Partition::Wrapping { sets: 10 },
            Partition::Clamped {
                sets: 10,
                lo: -PI,
                hi: PI,
            },
            Partition::Clamped {
                sets: 7,
                lo: -30.0,
                hi: 30.0,
            },
        ];
        for p in parts {
            for i in -4000..=4000 {
                let x = i as f64 * 0.01;
                let total: f64 = (0..p.sets()).map(|j| p.membership(j, x)).sum();
                assert!((total - 1.0).abs() < 1e-12, "{p:?} at {x}: {total}");
                let (a, ma, b, mb) = p.fuzzify(x);
                assert!((ma + mb - 1.0).abs() < 1e-12);
                assert!((p.membership(a, x) - ma).abs() < 1e-9, "{p:?} at {x}");
                assert!(
                    (p.membership(b, x) - mb).abs() < 1e-9 || a == b,
                    "{p:?} at {x}"
                );
            }
        }
    }

    #[test]
    fn the_angle_partition_wraps_around_pi() {
        let p = Partition::Wrapping { sets: 10 };
        // Just below +pi and just above -pi are the same place: both belong to set 0 (centre -pi)
        // and set 9 (centre 0.8 pi) or set 1 (centre -0.8 pi).
        let (a, ma, b, mb) = p.fuzzify(PI - 0.01);
        assert_eq!((a, b), (9, 0));
        assert!(mb > 0.9 && ma < 0.1);
        let (a, ma, b, _) = p.fuzzify(-PI + 0.01);
        assert_eq!((a, b), (0, 1));
        assert!(ma > 0.9);
        // The memberships are continuous across the seam.
        let left: Vec<f64> = (0..10).map(|j| p.membership(j, PI - 1e-9)).collect();
        let right: Vec<f64> = (0..10).map(|j| p.membership(j, -PI + 1e-9)).collect();
        for (l, r) in left.iter().zip(&right) {
            assert!((l - r).abs() < 1e-6);
        }
        // The non-wrapping reading has two distinct end sets.
        let ends = Partition::Clamped {
            sets: 10,
            lo: -PI,
            hi: PI,
        };
        assert_eq!(ends.fuzzify(PI - 1e-9).2, 9);
        assert_eq!(ends.fuzzify(-PI + 1e-9).0, 0);
    }

    #[test]
    fn the_fast_path_agrees_with_the_partition() {
        let parts = [
            Partition::Wrapping { sets: 10 },
            Partition::Clamped {
                sets: 7,
                lo: -30.0,
                hi: 30.0,
            },
        ];
        for p in parts {
            let f = Fast::new(p, 1);
            for i in -5000..=5000 {
                let x = i as f64 * 0.0071;
                let (a, ma, b, mb) = p.fuzzify(x);
                let (fa, fma, fb, fmb) = f.fuzzify(x);
                assert_eq!((a as u32, b as u32), (fa, fb), "{p:?} at {x}");
                assert!((ma - fma).abs() < 1e-12 && (mb - fmb).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn rule_counts_match_the_paper() {
        let off = Partition::Clamped {
            sets: 7,
            lo: -30.0,
            hi: 30.0,
        };
        let guard = RuleBase::new(vec![Partition::Wrapping { sets: 10 }, off, off]);
        assert_eq!(guard.rules(), 490);
        assert_eq!(paper_invader().rules(), 24010);
    }

    #[test]
    fn sparse_evaluation_equals_the_dense_sum_over_all_rules() {
        let rb = paper_invader();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let consequents: Vec<f64> = (0..rb.rules())
            .map(|_| rng.random_range(-5.0..5.0))
            .collect();
        let mut act = Activation::default();
        for _ in 0..200 {
            let x: Vec<f64> = std::iter::once(rng.random_range(-4.0..4.0))
                .chain((0..4).map(|_| rng.random_range(-40.0..40.0)))
                .collect();
            rb.activate(&x, &mut act);
            let dense = rb.dense_strengths(&x);
            let dense_out: f64 = dense.iter().zip(&consequents).map(|(p, c)| p * c).sum();
            assert!((act.dot(&consequents) - dense_out).abs() < 1e-9);
            // The firing set is exactly the rules with non-zero dense strength.
            let mut sparse = vec![0.0; rb.rules()];
            for (r, s) in act.iter() {
                sparse[r] += s;
            }
            for (l, (s, d)) in sparse.iter().zip(&dense).enumerate() {
                assert!((s - d).abs() < 1e-12, "rule {l}: {s} vs {d}");
            }
            assert_eq!(act.iter().count(), 32);
        }
    }
}
