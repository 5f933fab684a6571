//! `territory_env._core`: the binding of the core's environments (`territory_core::env`) for
//! Python. It converts (scenario and policy JSON in, numpy arrays in and out) and releases the
//! GIL while a batch steps; the game, the opponents, the starts and the optimal play are the
//! core's. The Python modules of `territory_env` build PettingZoo and Gymnasium APIs on it.

use numpy::{
    PyArray1, PyArray2, PyArray3, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyUntypedArrayMethods,
};
use proto::api::{ScenarioRef, SessionStatus, Start};
use proto::env::EnvController;
use proto::{Outcome, PolicyFile};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyTuple;
use strum::VariantArray;
use territory_core::env::{
    self, Action, Autoreset, Batch, BatchOut, Decisions, EnvConfig, EnvState, EpisodeEnd,
    Observation, Rewards,
};
use territory_core::facl::{FaclPolicy, entry_for_slot};
use territory_core::fuzzy::Activation;
use territory_core::game::observe::Sight;
use territory_core::game::{BUILTIN, InvaderFate, PlayerState, Scenario, Vec2};
use territory_core::policies::Controller;
use territory_core::train::SlotSetup;

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// The words of one of `proto`'s closed sets, in its order.
fn words<T: VariantArray + Copy + Into<&'static str>>() -> Vec<&'static str> {
    T::VARIANTS.iter().map(|&v| v.into()).collect()
}

/// One of `proto`'s closed sets from its word; a word it does not have is refused, naming the
/// ones it has.
fn word<T: VariantArray + Copy + Into<&'static str> + std::str::FromStr>(
    what: &str,
    w: &str,
) -> PyResult<T> {
    w.parse()
        .map_err(|_| value_error(format!("{what} {w:?}: one of {}", words::<T>().join(", "))))
}

/// Where an environment's games start: a word of `STARTS` ([`Start::SESSION`]).
fn session_start(word: &str) -> PyResult<Start> {
    Start::parse_within(word, "an environment", Start::SESSION)
        .map_err(|e| value_error(format!("start: {e}")))
}

/// The built-in scenarios: `(name, description)`.
#[pyfunction]
fn builtin_scenarios() -> Vec<(&'static str, &'static str)> {
    BUILTIN.to_vec()
}

/// A scenario checked field by field: a built-in name or a scenario document (JSON text), with
/// `path=value` overrides (the CLI's `--set`). Answers the checked document as JSON.
#[pyfunction]
#[pyo3(signature = (name_or_json, overrides = Vec::new()))]
fn load_scenario(name_or_json: &str, overrides: Vec<String>) -> PyResult<String> {
    let scenario =
        Scenario::resolve(&reference_of(name_or_json)?, &overrides).map_err(value_error)?;
    serde_json::to_string(scenario.spec()).map_err(value_error)
}

/// A built-in name, or a scenario document when the text is a JSON object.
fn reference_of(name_or_json: &str) -> PyResult<ScenarioRef> {
    if !name_or_json.trim_start().starts_with('{') {
        return Ok(ScenarioRef::Name(name_or_json.to_owned()));
    }
    proto::json::from_json_str(name_or_json)
        .map(|spec| ScenarioRef::Spec(Box::new(spec)))
        .map_err(|e| value_error(format!("not a scenario: {e}")))
}

fn scenario_of(json: &str) -> PyResult<Scenario> {
    Scenario::resolve(&reference_of(json)?, &[]).map_err(value_error)
}

/// One slot's controller from Python: a word of [`EnvController`] and, for `"policy"`, a
/// policy file's JSON (its entry for the slot plays, frozen). A learner's slot is `None`.
fn controllers_of(
    scenario: &Scenario,
    given: Vec<Option<(String, Option<String>)>>,
) -> PyResult<Vec<Controller>> {
    let n = scenario.players().len();
    if given.len() != n {
        return Err(value_error(format!(
            "{} controllers for the scenario's {n} slots",
            given.len()
        )));
    }
    given
        .into_iter()
        .enumerate()
        .map(|(slot, c)| {
            let Some((kind, policy)) = c else {
                return Ok(Controller::External { heading: 0.0 });
            };
            Ok(
                match (word(&format!("slot {slot}: controller"), &kind)?, policy) {
                    (EnvController::Apollonius, _) => Controller::Apollonius,
                    (EnvController::Straight, _) => Controller::Straight,
                    (EnvController::Policy, Some(json)) => {
                        let policy = policy_for(scenario, slot, &json)?;
                        SlotSetup::Frozen(policy).controller(scenario, slot)
                    }
                    (EnvController::Policy, None) => {
                        return Err(value_error(format!(
                            "slot {slot}: controller \"policy\" without a policy file"
                        )));
                    }
                },
            )
        })
        .collect()
}

/// The entry of a policy file (JSON) that plays `slot`, checked against it.
fn policy_for(scenario: &Scenario, slot: usize, json: &str) -> PyResult<FaclPolicy> {
    let file: PolicyFile = proto::json::from_json_str(json)
        .map_err(|e| value_error(format!("not a policy file: {e}")))?;
    let entry = entry_for_slot(&file, scenario, slot).map_err(value_error)?;
    FaclPolicy::from_proto(scenario, slot, entry)
        .map_err(|e| value_error(format!("the policy does not fit slot {slot}: {e}")))
}

/// The words of an environment's setup: what its learners observe, how they are rewarded,
/// where games start, when an episode ends.
struct Words<'a> {
    observation: &'a str,
    rewards: &'a str,
    start: &'a str,
    ends: &'a str,
    /// Steps of the physics an action holds.
    decision_steps: u32,
    /// `heading` or `normalized` ([`Action`]).
    action: &'a str,
}

fn config_of(learners: Vec<usize>, w: Words<'_>) -> PyResult<EnvConfig> {
    let action = match w.action {
        "heading" => Action::Heading,
        "normalized" => Action::Turn,
        other => {
            return Err(value_error(format!(
                "action {other:?}: one of heading, normalized"
            )));
        }
    };
    Ok(EnvConfig {
        learners,
        observation: word::<Observation>("observation", w.observation)?,
        rewards: word::<Rewards>("rewards", w.rewards)?,
        start: session_start(w.start)?,
        ends: word::<EpisodeEnd>("ends", w.ends)?,
        decisions: Decisions {
            steps: w.decision_steps,
            action,
        },
    })
}

/// The scenario, controllers and setup of an environment, each checked.
fn setup_of(
    scenario: &str,
    controllers: Vec<Option<(String, Option<String>)>>,
    learners: Vec<usize>,
    words: Words<'_>,
) -> PyResult<(Scenario, Vec<Controller>, EnvConfig)> {
    let scenario = scenario_of(scenario)?;
    let controllers = controllers_of(&scenario, controllers)?;
    let config = config_of(learners, words)?;
    Ok((scenario, controllers, config))
}

/// `x, y, heading, active` of every slot of `env`'s game, flat.
fn state_array<'py>(py: Python<'py>, env: &env::Env) -> Bound<'py, PyArray1<f64>> {
    let mut out = vec![0.0; 4 * env.game().players().len()];
    env.write_state(&mut out);
    PyArray1::from_vec(py, out)
}

/// The index of an outcome in `OUTCOMES`, -1 for a game not over.
fn outcome_code(o: Option<Outcome>) -> i8 {
    o.and_then(|o| Outcome::VARIANTS.iter().position(|v| *v == o))
        .map_or(-1, |i| i as i8)
}

/// A step's observations, rewards, and whether the game terminated or was truncated.
type OneStep<'py> = (
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<f64>>,
    bool,
    bool,
);

/// An observation's lower and upper bounds.
type Bounds<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<f64>>);

/// An [`EnvState`] as Python values (what pickling an environment stores): per slot
/// `(x, y, heading, active)` and its fate `(0 active | 1 reached | 2 captured, step, by)`,
/// the steps, this game's start, who was active before the last step, and the draws' start
/// word, seed (four little-endian words) and position (high and low words).
type PyState = (
    Vec<(f64, f64, f64, bool)>,
    Vec<(u8, u64, usize)>,
    u64,
    Vec<(f64, f64, f64)>,
    Vec<bool>,
    String,
    [u64; 4],
    (u64, u64),
);

fn state_to_py(s: &EnvState) -> PyState {
    let (from, seed, pos) = s.draws;
    let fate = |f: &InvaderFate| match *f {
        InvaderFate::Active => (0, 0, 0),
        InvaderFate::Reached { step } => (1, step, 0),
        InvaderFate::Captured { step, by } => (2, step, by),
    };
    (
        s.players
            .iter()
            .map(|p| (p.pos.x, p.pos.y, p.heading, p.active))
            .collect(),
        s.fates.iter().map(fate).collect(),
        s.steps,
        s.start.iter().map(|p| (p.x, p.y, p.heading)).collect(),
        s.was_active.clone(),
        from.as_str().to_owned(),
        std::array::from_fn(|k| {
            u64::from_le_bytes(seed[8 * k..8 * k + 8].try_into().expect("8 bytes"))
        }),
        ((pos >> 64) as u64, pos as u64),
    )
}

fn state_from_py(s: PyState) -> PyResult<EnvState> {
    let (players, fates, steps, start, was_active, from, seed, (hi, lo)) = s;
    let fate = |(kind, step, by): (u8, u64, usize)| match kind {
        0 => Ok(InvaderFate::Active),
        1 => Ok(InvaderFate::Reached { step }),
        2 => Ok(InvaderFate::Captured { step, by }),
        k => Err(value_error(format!("not an environment's state: fate {k}"))),
    };
    let mut bytes = [0u8; 32];
    for (chunk, w) in bytes.chunks_exact_mut(8).zip(seed) {
        chunk.copy_from_slice(&w.to_le_bytes());
    }
    Ok(EnvState {
        players: players
            .into_iter()
            .map(|(x, y, heading, active)| PlayerState {
                pos: Vec2::new(x, y),
                heading,
                active,
            })
            .collect(),
        fates: fates.into_iter().map(fate).collect::<PyResult<_>>()?,
        steps,
        start: start
            .into_iter()
            .map(|(x, y, heading)| proto::Pose { x, y, heading })
            .collect(),
        was_active,
        draws: (
            session_start(&from)?,
            bytes,
            (u128::from(hi) << 64) | u128::from(lo),
        ),
    })
}

/// One game: the learners' observations, the core's controllers for the other slots.
///
/// It pickles and copies as its arguments and its state ([`EnvState`]): a copy is rebuilt from
/// them and plays on as the original would, independently.
#[pyclass(module = "territory_env._core")]
struct Env {
    env: env::Env,
    /// What made it, for `__reduce__`.
    args: Py<PyTuple>,
}

#[pymethods]
impl Env {
    #[new]
    #[pyo3(signature = (scenario, controllers, learners, observation = "inputs", rewards = "paper", start = "regions", seed = 0, ends = "game", decision_steps = 1, action = "heading"))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        scenario: &str,
        controllers: Vec<Option<(String, Option<String>)>>,
        learners: Vec<usize>,
        observation: &str,
        rewards: &str,
        start: &str,
        seed: u64,
        ends: &str,
        decision_steps: u32,
        action: &str,
    ) -> PyResult<Self> {
        let args = (
            scenario,
            controllers.clone(),
            learners.clone(),
            observation,
            rewards,
            start,
            seed,
            ends,
            decision_steps,
            action,
        )
            .into_pyobject(py)?
            .unbind();
        let words = Words {
            observation,
            rewards,
            start,
            ends,
            decision_steps,
            action,
        };
        let (scenario, controllers, config) = setup_of(scenario, controllers, learners, words)?;
        let env = env::Env::new(scenario, controllers, config, seed).map_err(value_error)?;
        Ok(Self { env, args })
    }

    /// Pickled (and copied) as `Env(*args)` put in this one's state.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, Py<PyTuple>, PyState)> {
        let me = slf.borrow();
        let args = me.args.clone_ref(slf.py());
        Ok((
            slf.get_type().into_any(),
            args,
            state_to_py(&me.env.state()),
        ))
    }

    fn __setstate__(&mut self, state: PyState) -> PyResult<()> {
        self.env
            .restore(&state_from_py(state)?)
            .map_err(value_error)
    }

    /// The next game (or the first draw of `seed`); answers the learners' observations.
    #[pyo3(signature = (seed = None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> Bound<'py, PyArray2<f64>> {
        self.env.reset(seed);
        self.observations(py)
    }

    /// One step with one heading per learner: `(observations, rewards, terminated, truncated)`.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<OneStep<'py>> {
        let r = self.env.step(actions.as_slice()?).map_err(value_error)?;
        let l = self.env.learners().len();
        let rewards: Vec<f64> = (0..l).map(|k| self.env.reward(k)).collect();
        Ok((
            self.observations(py),
            PyArray1::from_vec(py, rewards),
            r.terminated,
            r.truncated,
        ))
    }

    /// Where the next games start: a word of `STARTS`.
    fn set_start(&mut self, start: &str) -> PyResult<()> {
        self.env.set_start(session_start(start)?);
        Ok(())
    }

    /// Every learner's observation, one row each (zero-padded to the widest).
    fn observations<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let (l, w) = (self.env.learners().len(), self.width());
        let out = PyArray2::<f64>::zeros(py, [l, w], false);
        {
            let mut rw = out.readwrite();
            let buf = rw.as_slice_mut().expect("a new array is contiguous");
            self.env.observe_all(w, buf);
        }
        out
    }

    /// The widest learner's observation length.
    #[getter]
    fn width(&self) -> usize {
        (0..self.env.learners().len())
            .map(|k| self.env.observation_len(k))
            .max()
            .unwrap_or(0)
    }

    fn observation_len(&self, k: usize) -> PyResult<usize> {
        self.check_learner(k)?;
        Ok(self.env.observation_len(k))
    }

    /// The range of learner `k`'s observation: `(low, high)`.
    fn bounds<'py>(&self, py: Python<'py>, k: usize) -> PyResult<Bounds<'py>> {
        self.check_learner(k)?;
        let (lo, hi) = self.env.observation_bounds(k);
        Ok((PyArray1::from_vec(py, lo), PyArray1::from_vec(py, hi)))
    }

    /// Whether each learner plays on.
    fn live(&self) -> Vec<bool> {
        (0..self.env.learners().len())
            .map(|k| self.env.is_live(k))
            .collect()
    }

    /// `(outcome, payoff, steps)` once the episode is over, else `None`.
    fn ending(&self) -> Option<(&'static str, f64, u64)> {
        self.env
            .ending()
            .map(|e| (e.outcome.as_str(), e.payoff, e.steps))
    }

    /// The Apollonius action of every learner, in its frame.
    fn optimal_actions<'py>(&mut self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        let mut out = vec![0.0; self.env.learners().len()];
        self.env.optimal_actions(&mut out);
        PyArray1::from_vec(py, out)
    }

    /// `x, y, heading, active` of every slot, flat.
    fn state<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        state_array(py, &self.env)
    }

    /// This game's start: `(x, y, heading)` per slot.
    fn start(&self) -> Vec<(f64, f64, f64)> {
        self.env
            .start()
            .iter()
            .map(|p| (p.x, p.y, p.heading))
            .collect()
    }

    /// Puts the game at `poses`, `(x, y, heading)` per slot, every player active (a live game's
    /// state, for one; an invader already inside the territory or caught ends at once), and
    /// answers the learners' observations there.
    fn place<'py>(
        &mut self,
        py: Python<'py>,
        poses: Vec<(f64, f64, f64)>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let n = self.env.game().players().len();
        if poses.len() != n {
            return Err(value_error(format!("{} poses for {n} slots", poses.len())));
        }
        if let Some(i) = poses
            .iter()
            .position(|(x, y, h)| !(x.is_finite() && y.is_finite() && h.is_finite()))
        {
            return Err(value_error(format!(
                "slot {i}: a pose is not finite numbers"
            )));
        }
        let poses: Vec<proto::Pose> = poses
            .into_iter()
            .map(|(x, y, heading)| proto::Pose { x, y, heading })
            .collect();
        self.env.place(&poses);
        Ok(self.observations(py))
    }

    #[getter]
    fn steps(&self) -> u64 {
        self.env.game().steps()
    }

    #[getter]
    fn time(&self) -> f64 {
        self.env.game().time()
    }

    /// The team payoff now (final once the game is over).
    #[getter]
    fn payoff(&self) -> f64 {
        self.env.game().payoff()
    }
}

impl Env {
    fn check_learner(&self, k: usize) -> PyResult<()> {
        let l = self.env.learners().len();
        if k >= l {
            return Err(value_error(format!("learner {k}: there are {l}")));
        }
        Ok(())
    }
}

/// Many games stepped together in Rust: numpy arrays in and out, the GIL released while they
/// step, on `threads` threads. It pickles and copies as its arguments and each game's state,
/// as [`Env`] does.
#[pyclass(module = "territory_env._core")]
struct VecCore {
    batch: Batch,
    pool: rayon::ThreadPool,
    args: Py<PyTuple>,
}

type StepArrays<'py> = (
    Bound<'py, PyArray3<f64>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray3<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<i8>>,
    Bound<'py, PyArray1<u64>>,
);

#[pymethods]
impl VecCore {
    #[new]
    #[pyo3(signature = (scenario, controllers, learners, seeds, observation = "inputs", rewards = "paper", start = "regions", threads = 1, ends = "game", autoreset = "next_step", decision_steps = 1, action = "heading"))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        scenario: &str,
        controllers: Vec<Option<(String, Option<String>)>>,
        learners: Vec<usize>,
        seeds: Vec<u64>,
        observation: &str,
        rewards: &str,
        start: &str,
        threads: usize,
        ends: &str,
        autoreset: &str,
        decision_steps: u32,
        action: &str,
    ) -> PyResult<Self> {
        let args = (
            scenario,
            controllers.clone(),
            learners.clone(),
            seeds.clone(),
            observation,
            rewards,
            start,
            threads,
            ends,
            autoreset,
            decision_steps,
            action,
        )
            .into_pyobject(py)?
            .unbind();
        if seeds.is_empty() {
            return Err(value_error("n: at least one game"));
        }
        if threads == 0 {
            return Err(value_error("threads: at least one"));
        }
        let words = Words {
            observation,
            rewards,
            start,
            ends,
            decision_steps,
            action,
        };
        let (scenario, controllers, config) = setup_of(scenario, controllers, learners, words)?;
        let autoreset = match autoreset {
            "next_step" => Autoreset::NextStep,
            "same_step" => Autoreset::SameStep,
            other => {
                return Err(value_error(format!(
                    "autoreset {other:?}: one of next_step, same_step"
                )));
            }
        };
        let batch = Batch::new(scenario, controllers, config, &seeds)
            .map_err(value_error)?
            .with_autoreset(autoreset);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("territory-env-{i}"))
            .build()
            .map_err(value_error)?;
        Ok(Self { batch, pool, args })
    }

    /// Pickled (and copied) as `VecCore(*args)` put in every game's state.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, Py<PyTuple>, Vec<PyState>)> {
        let me = slf.borrow();
        let states = (0..me.batch.len())
            .map(|i| state_to_py(&me.batch.env(i).state()))
            .collect();
        let args = me.args.clone_ref(slf.py());
        Ok((slf.get_type().into_any(), args, states))
    }

    fn __setstate__(&mut self, states: Vec<PyState>) -> PyResult<()> {
        if states.len() != self.batch.len() {
            return Err(value_error(format!(
                "{} states for {} games",
                states.len(),
                self.batch.len()
            )));
        }
        for (i, s) in states.into_iter().enumerate() {
            self.batch
                .restore(i, &state_from_py(s)?)
                .map_err(|e| value_error(format!("game {i}: {e}")))?;
        }
        Ok(())
    }

    #[getter]
    fn width(&self) -> usize {
        self.batch.width()
    }

    /// The range of learner `k`'s observation in every game: `(low, high)`.
    fn bounds<'py>(&self, py: Python<'py>, k: usize) -> PyResult<Bounds<'py>> {
        if k >= self.batch.learners() {
            return Err(value_error(format!(
                "learner {k}: there are {}",
                self.batch.learners()
            )));
        }
        let (lo, hi) = self.batch.env(0).observation_bounds(k);
        Ok((PyArray1::from_vec(py, lo), PyArray1::from_vec(py, hi)))
    }

    /// Resets every game (with `seeds`, game i at the first draw of `seeds[i]`): observations
    /// `(n, L, W)`.
    #[pyo3(signature = (seeds = None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seeds: Option<Vec<u64>>,
    ) -> PyResult<Bound<'py, PyArray3<f64>>> {
        if let Some(s) = &seeds
            && s.len() != self.batch.len()
        {
            return Err(value_error(format!(
                "{} seeds for {} games",
                s.len(),
                self.batch.len()
            )));
        }
        let obs = self.obs_array(py);
        {
            let mut rw = obs.readwrite();
            let buf = rw.as_slice_mut().expect("a new array is contiguous");
            let (batch, pool) = (&mut self.batch, &self.pool);
            py.detach(|| pool.install(|| batch.reset(seeds.as_deref(), buf)));
        }
        Ok(obs)
    }

    /// One step of every game with actions `(n, L)`: observations, rewards `(n, L)`,
    /// terminated, truncated, the last observations of the games that ended, their payoffs
    /// (NaN for the others), outcome codes (-1 for the others) and steps (0 for the others).
    /// A game ended at the last step is reset instead, under `next_step` autoreset.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<StepArrays<'py>> {
        let (n, l) = (self.batch.len(), self.batch.learners());
        if actions.shape() != [n, l] {
            return Err(value_error(format!(
                "actions of shape {:?}, expected ({n}, {l}): one heading per learner per game",
                actions.shape()
            )));
        }
        let a = actions.as_slice()?;
        let obs = self.obs_array(py);
        let fin = self.obs_array(py);
        let rewards = PyArray2::<f64>::zeros(py, [n, l], false);
        let term = PyArray1::<bool>::zeros(py, n, false);
        let trunc = PyArray1::<bool>::zeros(py, n, false);
        let payoffs = PyArray1::<f64>::zeros(py, n, false);
        let codes = PyArray1::<i8>::zeros(py, n, false);
        let steps = PyArray1::<u64>::zeros(py, n, false);
        {
            let (mut o, mut f, mut r) = (obs.readwrite(), fin.readwrite(), rewards.readwrite());
            let (mut te, mut tr, mut p) =
                (term.readwrite(), trunc.readwrite(), payoffs.readwrite());
            let (mut c, mut st) = (codes.readwrite(), steps.readwrite());
            let contiguous = "a new array is contiguous";
            let mut ends = vec![None; n];
            let out = BatchOut {
                observations: o.as_slice_mut().expect(contiguous),
                rewards: r.as_slice_mut().expect(contiguous),
                terminated: te.as_slice_mut().expect(contiguous),
                truncated: tr.as_slice_mut().expect(contiguous),
                final_observations: f.as_slice_mut().expect(contiguous),
                payoffs: p.as_slice_mut().expect(contiguous),
                outcomes: &mut ends,
                steps: st.as_slice_mut().expect(contiguous),
            };
            let (batch, pool) = (&mut self.batch, &self.pool);
            py.detach(|| pool.install(|| batch.step(a, out)))
                .map_err(|(game, e)| value_error(format!("game {game}: {e}")))?;
            for (code, end) in c.as_slice_mut().expect(contiguous).iter_mut().zip(ends) {
                *code = outcome_code(end);
            }
        }
        Ok((obs, rewards, term, trunc, fin, payoffs, codes, steps))
    }

    /// The Apollonius action of every learner of every game: `(n, L)`.
    fn optimal_actions<'py>(&mut self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let (n, l) = (self.batch.len(), self.batch.learners());
        let out = PyArray2::<f64>::zeros(py, [n, l], false);
        {
            let mut rw = out.readwrite();
            let buf = rw.as_slice_mut().expect("a new array is contiguous");
            let (batch, pool) = (&mut self.batch, &self.pool);
            py.detach(|| pool.install(|| batch.optimal_actions(buf)));
        }
        out
    }

    /// Game `i`'s `x, y, heading, active` of every slot, flat.
    fn state<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyArray1<f64>>> {
        if i >= self.batch.len() {
            return Err(value_error(format!(
                "game {i}: there are {}",
                self.batch.len()
            )));
        }
        Ok(state_array(py, self.batch.env(i)))
    }
}

impl VecCore {
    fn obs_array<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray3<f64>> {
        PyArray3::<f64>::zeros(
            py,
            [self.batch.len(), self.batch.learners(), self.batch.width()],
            false,
        )
    }
}

/// A stored FACL policy's entry for one slot, playing greedily (as test episodes do).
#[pyclass(module = "territory_env._core")]
struct Policy {
    policy: FaclPolicy,
    scratch: Activation,
}

#[pymethods]
impl Policy {
    /// The entry of the policy file `policy_json` that would play `slot` of `scenario`.
    #[new]
    fn new(policy_json: &str, scenario: &str, slot: usize) -> PyResult<Self> {
        let scenario = scenario_of(scenario)?;
        if slot >= scenario.players().len() {
            return Err(value_error(format!(
                "slot {slot}: the scenario has {} slots",
                scenario.players().len()
            )));
        }
        Ok(Self {
            policy: policy_for(&scenario, slot, policy_json)?,
            scratch: Activation::default(),
        })
    }

    /// The greedy heading for an observation of the policy's inputs, in its frame.
    fn heading(&mut self, obs: PyReadonlyArray1<'_, f64>) -> PyResult<f64> {
        let obs = obs.as_slice()?;
        let want = self.policy.rule_base().partitions().len();
        if obs.len() < want {
            return Err(value_error(format!(
                "an observation of {} numbers; the policy has {want} inputs",
                obs.len()
            )));
        }
        if obs[..want].iter().any(|x| x.is_nan()) {
            return Err(value_error("the observation has a NaN"));
        }
        Ok(self.policy.heading(&obs[..want], &mut self.scratch))
    }

    /// The scenario overrides (`path=value`) under which an environment observes what this
    /// policy takes as inputs.
    fn settings(&self) -> Vec<String> {
        match self.policy.sight() {
            Sight::World { distance } => vec![
                "facl.frame=world".into(),
                format!(
                    "facl.guard_inputs={}",
                    if distance { "distance" } else { "paper" }
                ),
            ],
            Sight::Territory(t) => vec![
                "facl.frame=territory".into(),
                format!(
                    "facl.frame_lengths={}",
                    serde_json::to_value(t.lengths)
                        .ok()
                        .and_then(|v| v.as_str().map(str::to_owned))
                        .unwrap_or_default()
                ),
                format!("facl.frame_mates={}", t.mates),
            ],
        }
    }

    #[getter]
    fn role(&self) -> &'static str {
        self.policy.role().as_str()
    }
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(builtin_scenarios, m)?)?;
    m.add_function(wrap_pyfunction!(load_scenario, m)?)?;
    // The words of `proto`'s closed sets, so Python never types them by hand. `OUTCOMES` is
    // in the order of the codes a batch answers, `STATUSES` in that of protocol 2's status byte.
    m.add("OUTCOMES", words::<Outcome>())?;
    m.add(
        "STARTS",
        Start::SESSION
            .iter()
            .map(|s| s.as_str())
            .collect::<Vec<_>>(),
    )?;
    m.add("STATUSES", words::<SessionStatus>())?;
    m.add("CONTROLLERS", words::<EnvController>())?;
    m.add("OBSERVATIONS", words::<Observation>())?;
    m.add("REWARDS", words::<Rewards>())?;
    m.add("ENDS", words::<EpisodeEnd>())?;
    m.add_class::<Env>()?;
    m.add_class::<VecCore>()?;
    m.add_class::<Policy>()?;
    Ok(())
}
