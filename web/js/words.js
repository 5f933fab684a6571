//! The server's words, in one place: every enum of the wire that the browser compares, sends or
//! shows, spelt once. Each is a frozen object (`SessionStatus.Running === 'running'`) and, where
//! the code needs the whole set, a frozen list. The OpenAPI ones are checked against the server's
//! own document (`territory openapi`, `components.schemas`) by web/tests/words.test.mjs; the
//! WebSocket ones, which that document does not hold, against docs/protocol.md. No other module
//! writes one of these words as a string literal (the same test lints web/js for it).

/** `SessionStatus`: a session's lifecycle (`SessionInfo.status`, `welcome`, `status`, `state`). */
export const SessionStatus = Object.freeze({
  Waiting: 'waiting',
  Countdown: 'countdown',
  Running: 'running',
  Ended: 'ended',
  Lost: 'lost',
});

/**
 * `SessionStatus` in the schema's order, which is also protocol 2's status byte (code k is
 * `SESSION_STATUSES[k]`, `proto/src/frame.rs`): frame.js decodes with it, so never reorder it.
 */
export const SESSION_STATUSES = Object.freeze([
  SessionStatus.Waiting,
  SessionStatus.Countdown,
  SessionStatus.Running,
  SessionStatus.Ended,
  SessionStatus.Lost,
]);

/** `JobStatus`: a training job's lifecycle (`JobInfo.status`). */
export const JobStatus = Object.freeze({
  Queued: 'queued',
  Running: 'running',
  Succeeded: 'succeeded',
  Failed: 'failed',
  Cancelled: 'cancelled',
  Interrupted: 'interrupted',
});
export const JOB_STATUSES = Object.freeze(Object.values(JobStatus));

/** The job statuses that are not final: the job still changes (every other one is its last word). */
export const ACTIVE_JOB_STATUSES = Object.freeze([JobStatus.Queued, JobStatus.Running]);

/** `TrialStatus`: one trial of a job (`TrialState.status`). */
export const TrialStatus = Object.freeze({
  Queued: 'queued',
  Running: 'running',
  Succeeded: 'succeeded',
  Failed: 'failed',
  Cancelled: 'cancelled',
});
export const TRIAL_STATUSES = Object.freeze(Object.values(TrialStatus));

/** `Outcome`: how a game ended (`ended.outcome`, `GameInfo.outcome`, `TrainSummary.optimal_outcome`). */
export const Outcome = Object.freeze({
  Captured: 'captured',
  Reached: 'reached',
  Mixed: 'mixed',
  Timeout: 'timeout',
});
export const OUTCOMES = Object.freeze(Object.values(Outcome));

/** `Role`: whether a player defends or attacks the territory. */
export const Role = Object.freeze({
  Guard: 'guard',
  Invader: 'invader',
});

/** `Role` in the schema's order, which is also protocol 2's role byte (frame.js decodes with it). */
export const ROLES = Object.freeze([Role.Guard, Role.Invader]);

/**
 * `Start`: where a game starts, the one word set of sessions (`CreateSession.start`,
 * `SessionInfo.start`), training plans (`plan.starts_from`) and evaluations; `widening` and
 * `mixed` are for training only.
 */
export const Start = Object.freeze({
  Scenario: 'scenario',
  Regions: 'regions',
  Arena: 'arena',
  Widening: 'widening',
  Mixed: 'mixed',
});
export const STARTS = Object.freeze(Object.values(Start));
/** The starts a session takes (the server's `Start::SESSION`). */
export const SESSION_STARTS = Object.freeze([Start.Scenario, Start.Regions, Start.Arena]);

/**
 * `ControllerLabel`: the one word for what plays a slot, as the server reports it (sessions'
 * `slots[].controller`, stored games' `players[].controller`, job summaries' `controllers`). A
 * FACL controller is `facl-learning` while it learns (from zero weights or from a policy) and
 * `facl-frozen` when a stored policy only plays.
 */
export const ControllerLabel = Object.freeze({
  Human: 'human',
  Apollonius: 'apollonius',
  Straight: 'straight',
  FaclLearning: 'facl-learning',
  FaclFrozen: 'facl-frozen',
});
export const CONTROLLER_LABELS = Object.freeze(Object.values(ControllerLabel));

/**
 * The `kind` of a `Controller`, what a request sends for a slot (`CreateSession.slots`): one per
 * entry of the schema's `oneOf`. A `facl` controller carries `policy` and `learn`; the server
 * answers it as `facl-learning` or `facl-frozen` (ControllerLabel).
 */
export const ControllerKind = Object.freeze({
  Human: 'human',
  Apollonius: 'apollonius',
  Straight: 'straight',
  Facl: 'facl',
});
export const CONTROLLER_KINDS = Object.freeze(Object.values(ControllerKind));

/** The `ErrorCode`s the browser acts on (a few of the schema's many; the rest it only shows). */
export const ErrorCode = Object.freeze({
  NotOwner: 'not_owner',
});

/**
 * The `type` of a message the server sends on a session's WebSocket (`proto/src/ws.rs`
 * `ServerMessage`, docs/protocol.md; not in the OpenAPI document).
 */
export const ServerMessage = Object.freeze({
  Welcome: 'welcome',
  Status: 'status',
  State: 'state',
  Ended: 'ended',
  Error: 'error',
  Moved: 'moved',
  Resumed: 'resumed',
});

/** The `type` of a message the browser sends on it (`proto/src/ws.rs` `ClientMessage`). */
export const ClientMessage = Object.freeze({
  Hello: 'hello',
  Input: 'input',
  Overlay: 'overlay',
  Rematch: 'rematch',
});

/** The `kind` of `welcome.you` (`proto/src/ws.rs` `Identity`): a player of a slot, or a spectator. */
export const Identity = Object.freeze({
  Player: 'player',
  Spectator: 'spectator',
});

/**
 * What a person reads for a slot's controller (a ControllerLabel) as a noun phrase; `role`
 * (optional) makes a straight-line controller say where it runs. A word this client does not
 * know (a newer server's) is shown as the server spelt it.
 */
export function controllerPhrase(label, role) {
  switch (label) {
    case ControllerLabel.Human:
      return 'human';
    case ControllerLabel.Apollonius:
      return 'optimal Apollonius play';
    case ControllerLabel.Straight:
      if (role === Role.Guard) return 'straight at the nearest invader';
      if (role === Role.Invader) return 'straight for the territory';
      return 'straight line';
    case ControllerLabel.FaclLearning:
      return 'learning FACL';
    case ControllerLabel.FaclFrozen:
      return 'learned policy';
    default:
      return String(label ?? 'unknown');
  }
}

/**
 * One player for a person: its role and, in brackets, what plays it, with the policy it plays
 * (or learns from) and, for a live human slot (`SlotInfo.connected`), whether someone holds it:
 * `guard (learned policy p-1a2b)`, `guard (learning FACL from p-3c4d)`, `invader (human, open)`.
 */
export function playerPhrase({ role, controller, policy, level, connected }) {
  let what = controllerPhrase(controller, role);
  if (policy) what += controller === ControllerLabel.FaclLearning ? ` from ${policy}` : ` ${policy}`;
  if (level) what += `, level ${level}`;
  if (controller === ControllerLabel.Human && typeof connected === 'boolean') what += connected ? ', connected' : ', open';
  return `${role} (${what})`;
}
