//! Starting a live session from any page: creates it over REST, keeps its human slots' tokens in
//! this tab's sessionStorage and its owner token in this browser's localStorage, and opens the
//! page that plays (or watches) it.

import { post, get, tokens, owned } from './net.js';
import { href } from './route.js';
import { slotsFor, slotsOfRole, withStart } from './state.js';
import { Role } from './words.js';

const scenarioCache = new Map();

/** The full scenario document of a built-in scenario (cached for the page's life). */
export async function scenarioSpec(name) {
  if (!scenarioCache.has(name)) {
    const p = get(`/api/scenarios/${encodeURIComponent(name)}`);
    scenarioCache.set(name, p);
    p.catch(() => scenarioCache.delete(name));
  }
  return scenarioCache.get(name);
}

/**
 * Creates a session (`body` is a `CreateSession`), saves its tokens and opens it: the game page
 * for the first human slot, the spectator page when there is none. Returns the `SessionCreated`.
 */
export async function createAndOpen(body) {
  const created = await post('/api/sessions', body);
  const id = created.session.id;
  for (const t of created.tokens) tokens.save(id, t.slot, t.token);
  // Shown only in this answer: without it nobody here could delete the session later.
  if (created.owner_token) owned.save('session', id, created.owner_token);
  if (created.tokens.length) {
    const first = created.tokens[0].slot;
    location.hash = `${href('game', id)}?slot=${first}`;
  } else {
    location.hash = href('watch', id);
  }
  return created;
}

/**
 * Plays against stored guard policies: `policies` are `PolicyInfo`s of one scenario, each
 * played in its own slot; every invader slot is human and any guard slot left over plays the
 * Apollonius policy. `scenario` is a name or a whole scenario document. `options.start` says
 * where each game starts (`scenario`, `regions` or `arena`; without it the server's default,
 * the scenario's test start) and `options.startSeed` seeds the drawn starts.
 */
export async function playAgainstGuards(scenario, policies, options = {}) {
  const spec = typeof scenario === 'string' ? await scenarioSpec(scenario) : scenario;
  const bySlot = Object.fromEntries(policies.map((p) => [p.slot, p.id]));
  const humans = new Set(slotsOfRole(spec.players, Role.Invader));
  return createAndOpen(withStart({ scenario, slots: slotsFor(spec.players, bySlot, humans) }, options));
}

/**
 * Plays against a stored invader policy: it plays its slot, the first guard slot is human and
 * the other guards play the Apollonius policy.
 */
export async function playAgainstInvader(scenario, policies) {
  const spec = typeof scenario === 'string' ? await scenarioSpec(scenario) : scenario;
  const bySlot = Object.fromEntries(policies.map((p) => [p.slot, p.id]));
  const guard = slotsOfRole(spec.players, Role.Guard).find((s) => !bySlot[s]);
  return createAndOpen({ scenario, slots: slotsFor(spec.players, bySlot, new Set(guard === undefined ? [] : [guard])) });
}

/**
 * Plays against one policy from the policy list, together with the policies of the same role
 * learned beside it (same job and trial), so a guard policy of a two-guard scenario meets the
 * player with its teammate.
 */
export async function playAgainstPolicy(policy, allPolicies) {
  const team = allPolicies.filter(
    (p) =>
      p.id === policy.id ||
      (policy.job && p.job === policy.job && p.trial === policy.trial && p.role === policy.role && p.scenario === policy.scenario && p.slot !== policy.slot),
  );
  return policy.role === Role.Guard ? playAgainstGuards(policy.scenario, team) : playAgainstInvader(policy.scenario, team);
}
