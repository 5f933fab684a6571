//! Training: a form that starts a job, the list of jobs and of stored policies (`#/training`),
//! and one job's live view (`#/job/ID`): progress, the mean payoff curve growing as the epochs
//! finish, Cancel (for a job this browser started: it holds the job's owner token), the
//! finished job's plots, and playing against the guards it learned.

import { h, replace, setText, fmt, fmtDate, errorBox, facts, links, table, attempt, KeptRows } from '../dom.js';
import { get, post, followJob, isFinalJob, mergeCurve, owned, refusalText } from '../net.js';
import { href } from '../route.js';
import { Timers } from '../later.js';
import { drawCurve, sizeCanvas } from '../render.js';
import { playAgainstGuards, playAgainstPolicy } from '../play.js';
import { policyLabel } from './lobby.js';
import { panelLine } from '../state.js';
import { ErrorCode, JobStatus, Role } from '../words.js';

const REFRESH_MS = 2000;
const POLICIES_REFRESH_MS = 5000;

// The most points the server answers for one `/curve` call; a longer range comes thinned.
const CURVE_CHUNK = 10000;

/**
 * A job's whole curve at one point per epoch. The page keeps a stride-1 copy because the event
 * stream's patches are per epoch and must merge into it, and a thinned curve would drop epochs
 * a patch later changes. So a curve longer than the server's 10000 points a call is asked for
 * in ranges of 10000 epochs (a job has at most 200000 epochs: 20 calls at worst, when the page
 * opens and once at the end), each merged in as a patch. Rejects with the ApiError of a call.
 */
export async function fetchCurve(id) {
  let curve = { mean: [], stderr: [], first: 0, stride: 1, epochs: 0 };
  for (let from = 0; from === 0 || from < curve.epochs; from += CURVE_CHUNK) {
    const part = await get(`/api/jobs/${encodeURIComponent(id)}/curve?from=${from}&to=${from + CURVE_CHUNK}&points=${CURVE_CHUNK}`);
    const merged = mergeCurve(curve, part);
    if (!merged) throw new Error(`the server thinned epochs ${from} to ${from + CURVE_CHUNK} of the curve (stride ${part.stride})`);
    curve = merged;
  }
  return curve;
}

// Progress counts trial-epochs: a 2 x 100 job is done at 200, so say what is counted.
function progressText(job) {
  const p = job.progress;
  const pct = p.epochs_total ? Math.floor((100 * p.epochs_done) / p.epochs_total) : 0;
  const trials = `${job.trials} trial${job.trials === 1 ? '' : 's'}`;
  return `${p.epochs_done} of ${p.epochs_total} trial-epochs (${trials} x ${job.epochs} epochs, ${pct}%)`;
}

function progressBar(job, id) {
  const p = job.progress;
  return h('progress', { id, max: String(Math.max(1, p.epochs_total)), value: String(p.epochs_done), 'aria-label': 'Training progress' });
}

export function mountTraining(root, _route, app) {
  const timers = new Timers();
  const form = jobForm();
  const jobsBody = h('tbody');
  const jobs = { tbody: jobsBody, note: h('p', { class: 'hint', 'aria-live': 'polite' }), rows: new KeptRows(jobsBody, jobRow, updateJobRow) };
  const policies = { tbody: h('tbody'), note: h('p', { class: 'hint', 'aria-live': 'polite' }), error: h('div'), list: [], shown: '' };
  replace(
    root,
    form.form,
    h('section', { class: 'card' }, h('h2', {}, 'Jobs'), table('jobs', ['Job', 'Scenario', 'Status', 'Progress', 'Mean payoff', 'Created', ''], jobs.tbody), jobs.note),
    h(
      'section',
      { class: 'card' },
      h('h2', {}, 'Stored policies'),
      h('p', { class: 'hint' }, 'Each is one player’s learned controller. Play against a guard policy as the invader (with its teammates from the same trial), or against an invader policy as a guard.'),
      policies.error,
      table('policies', ['Policy', 'Role', 'Scenario', 'Slot', 'From', 'Payoff', 'Created', ''], policies.tbody),
      policies.note,
    ),
  );
  get('/api/scenarios')
    .then((list) => replace(form.scenario, list.map((s) => h('option', { value: s.name }, s.name))))
    .catch((e) => replace(form.error, errorBox(`The scenarios could not be loaded: ${e.message}`)));
  loadJobs(jobs, app, timers);
  loadPolicies(policies, timers);
  return { unmount: () => timers.stop() };
}

// --- The form ---------------------------------------------------------------------------------

/** The form that starts a training job; on success the page moves to the job's. */
function jobForm() {
  const scenario = h('select', { id: 'job-scenario', name: 'scenario' });
  // The server's limits: 1 to 64 trials, trials x epochs at most 200000, and a worst case in
  // player-steps within its budget (it says which when over; /health lists the budgets).
  const trials = h('input', { type: 'number', id: 'job-trials', min: '1', max: '64', value: '2', required: true });
  const epochs = h('input', { type: 'number', id: 'job-epochs', min: '1', max: '200000', value: '100', required: true });
  const seed = h('input', { type: 'number', id: 'job-seed', min: '0', value: '1', required: true });
  const label = h('input', { type: 'text', id: 'job-label', maxlength: '80', placeholder: 'optional' });
  const error = h('div');
  const submit = h('button', { type: 'submit', class: 'primary', id: 'job-start' }, 'Start training');
  const field = (lbl, input, hint) => h('div', { class: 'field' }, h('label', { for: input.id }, lbl), input, hint ? h('span', { class: 'hint' }, hint) : null);
  const form = h(
    'form',
    { class: 'card', id: 'job-form' },
    h('h2', {}, 'Train players'),
    h('p', { class: 'hint' }, 'Every player of the scenario learns at once with fuzzy actor-critic learning (the paper’s Train-Test loop). Each trial is an independent run; each epoch is one training episode followed by one test episode from the test starts.'),
    h(
      'div',
      { class: 'row' },
      field('Scenario', scenario),
      field('Trials', trials),
      field('Epochs', epochs, 'the paper: 10 x 500; trials x epochs at most 200000, within the step budget /health lists'),
      field('Seed', seed),
      field('Label', label),
    ),
    error,
    submit,
  );
  form.addEventListener('submit', (ev) => {
    ev.preventDefault();
    const body = { scenario: scenario.value, trials: Number(trials.value), epochs: Number(epochs.value), seed: Number(seed.value) };
    if (label.value.trim()) body.label = label.value.trim();
    attempt(submit, error, 'The job could not be started', () => startJob(body));
  });
  return { form, scenario, error };
}

async function startJob(body) {
  const job = await post('/api/jobs', body);
  // The answer is the only one that shows the owner token, which cancelling asks for.
  if (job.owner_token) owned.save('job', job.id, job.owner_token);
  location.hash = href('job', job.id);
}

// --- The jobs and the policies ----------------------------------------------------------------

async function loadJobs(jobs, app, timers) {
  try {
    const list = await get('/api/jobs');
    app.debug.jobs = list;
    list.sort((a, b) => (b.created_ms ?? 0) - (a.created_ms ?? 0));
    setText(jobs.note, list.length ? '' : 'No jobs yet.');
    jobs.rows.show(list);
  } catch (e) {
    setText(jobs.note, `The jobs could not be loaded: ${e.message}`);
  }
  timers.later(() => loadJobs(jobs, app, timers), REFRESH_MS);
}

function jobRow(id) {
  const cells = { name: h('td'), scenario: h('td'), status: h('td'), progress: h('td'), payoff: h('td', { class: 'num' }), created: h('td') };
  const tr = h('tr', { 'data-job': id }, Object.values(cells), h('td', {}, h('a', { class: 'button', href: href('job', id), 'aria-label': `Open job ${id}` }, 'open')));
  return { tr, cells };
}

function updateJobRow(row, job) {
  // Jobs this browser started (it holds their owner tokens): the ones it may cancel.
  const mine = owned.get('job', job.id) !== null;
  row.tr.toggleAttribute('data-yours', mine);
  setText(row.cells.name, `${job.label ? `${job.label} (${job.id})` : job.id}${mine ? ' · yours' : ''}`);
  setText(row.cells.scenario, job.scenario);
  setText(row.cells.status, job.status);
  replace(row.cells.progress, progressBar(job), ' ', progressText(job));
  setText(row.cells.payoff, fmt(job.progress.mean_payoff));
  setText(row.cells.created, fmtDate(job.created_ms));
}

async function loadPolicies(policies, timers) {
  try {
    const list = await get('/api/policies');
    list.sort((a, b) => (b.created_ms ?? 0) - (a.created_ms ?? 0));
    policies.list = list;
    const key = list.map((p) => p.id).join(',');
    // Rebuild only when the list changed, so a focused button keeps its focus.
    if (key !== policies.shown) {
      policies.shown = key;
      setText(policies.note, list.length ? '' : 'No stored policies yet.');
      replace(
        policies.tbody,
        list.map((p) => policyRow(p, policies)),
      );
    }
  } catch (e) {
    setText(policies.note, `The policies could not be loaded: ${e.message}`);
  }
  timers.later(() => loadPolicies(policies, timers), POLICIES_REFRESH_MS);
}

function policyRow(p, policies) {
  const play = h('button', { type: 'button', 'data-policy': p.id }, p.role === Role.Guard ? 'play the invader against it' : 'play a guard against it');
  play.addEventListener('click', () => attempt(play, policies.error, 'The game could not be started', () => playAgainstPolicy(p, policies.list)));
  const from = p.job ? h('a', { href: href('job', p.job) }, `${p.job}${p.trial !== undefined && p.trial !== null ? ` trial ${p.trial}` : ''}`) : p.source;
  return h(
    'tr',
    {},
    h('td', { class: 'mono' }, p.id),
    h('td', {}, p.role),
    h('td', {}, p.scenario),
    h('td', { class: 'num' }, String(p.slot)),
    h('td', {}, from),
    h('td', { class: 'num' }, fmt(p.payoff)),
    h('td', {}, fmtDate(p.created_ms)),
    h('td', {}, play),
  );
}

// --- One job ----------------------------------------------------------------------------------

export function mountJob(root, route, app) {
  const id = route.id;
  const page = {
    id,
    debug: app.debug,
    alive: true,
    job: null,
    curve: null,
    stopFollowing: null,
    // The curve is drawn again only when something changed.
    dirty: true,
    shownFinal: false,
    // Cancel is offered only with the job's owner token, which only the browser that started
    // the job holds; anyone else would only get the server's 403.
    ownerToken: owned.get('job', id),
    size: null,
  };
  page.els = jobPanel(root, id);
  page.els.cancel.addEventListener('click', () => cancelJob(page));
  loadJob(page);
  const onResize = () => {
    page.size = null;
    page.dirty = true;
  };
  window.addEventListener('resize', onResize);
  return {
    frame: () => frame(page),
    unmount() {
      page.alive = false;
      page.stopFollowing?.();
      window.removeEventListener('resize', onResize);
    },
  };
}

/** Fills `root` with the job's page; returns the elements that change. */
function jobPanel(root, id) {
  const els = {
    title: h('h1', {}, `Training job ${id}`),
    status: h('dd', { id: 'job-status' }, '–'),
    progress: h('dd', { id: 'job-progress' }, '–'),
    payoff: h('dd', { id: 'job-payoff' }, '–'),
    optimal: h('dd', { id: 'job-optimal' }, '–'),
    cancel: h('button', { type: 'button', id: 'job-cancel', hidden: true }, 'Cancel'),
    ownerNote: h('p', { class: 'hint', id: 'job-owner-note', hidden: true }, 'This browser did not start this job, so it cannot cancel it.'),
    message: h('div', { 'aria-live': 'polite' }),
    // The live stream's own state, apart from `message`: a job event clears this note, never
    // an error a click was answered with (a refused Cancel must stay said).
    liveNote: h('div', { 'aria-live': 'polite' }),
    canvas: h('canvas', { id: 'job-curve', role: 'img', 'aria-label': 'Mean test payoff per epoch, with the optimal payoff as a dashed line' }),
    results: h('div', { id: 'job-results' }),
    play: h('div', { id: 'job-play' }),
  };
  els.curveBox = h('div', { class: 'curve' }, els.canvas);
  replace(
    root,
    h(
      'section',
      { class: 'card' },
      els.title,
      facts(['Status', els.status], ['Progress', els.progress], ['Mean test payoff (latest epochs)', els.payoff], ['Optimal payoff', els.optimal]),
      els.cancel,
      els.ownerNote,
      els.message,
      els.liveNote,
    ),
    h('section', { class: 'card' }, h('h2', {}, 'Mean test payoff per epoch'), h('p', { class: 'hint' }, 'The mean over trials of each epoch’s test payoff, with one standard error as a band; the dashed line is the optimal payoff (every player Apollonius).'), els.curveBox),
    els.play,
    els.results,
    links([href('training'), 'All jobs'], [href('lobby'), 'Lobby']),
  );
  return els;
}

/** The job and its curve, then the job's events while it is not final. */
function loadJob(page) {
  const { id, els } = page;
  Promise.all([get(`/api/jobs/${encodeURIComponent(id)}`), fetchCurve(id).catch(() => null)])
    .then(([j, c]) => {
      if (!page.alive) return;
      if (c) setCurve(page, c);
      showJob(page, j);
      if (isFinalJob(j.status)) return;
      page.stopFollowing = followJob(id, {
        onJob: (x) => {
          if (!page.alive) return;
          replace(els.liveNote);
          showJob(page, x);
        },
        onCurve: (x) => page.alive && onCurve(page, x),
        onTrouble: () => page.alive && replace(els.liveNote, h('p', { class: 'hint' }, 'The live updates were interrupted; reconnecting…')),
      });
    })
    .catch((e) => page.alive && replace(els.message, errorBox(`The job could not be loaded: ${e.message}`)));
}

async function cancelJob(page) {
  const { id, els } = page;
  els.cancel.disabled = true;
  try {
    const j = await post(`/api/jobs/${encodeURIComponent(id)}/cancel`, {}, { owner: page.ownerToken });
    if (j && j.id) showJob(page, j);
  } catch (e) {
    replace(els.message, errorBox(`The job could not be cancelled: ${refusalText(e, `job ${id}`)}`));
    els.cancel.disabled = false;
    if (e.code === ErrorCode.NotOwner) {
      // The server refused the token kept here: it can never cancel this job, so it is
      // dropped and the button that cannot work goes.
      owned.forget('job', id);
      page.ownerToken = null;
      if (page.job) showJob(page, page.job);
    }
  }
}

function showJob(page, j) {
  const { els } = page;
  // Answers can cross: the Cancel answer may say "running" after the stream said
  // "cancelled". A final status is the last word.
  if (page.job && isFinalJob(page.job.status) && !isFinalJob(j.status)) return;
  page.job = page.debug.job = j;
  setText(els.title, j.label ? `Training job ${j.label} (${j.id})` : `Training job ${j.id}`);
  setText(els.status, j.status + (j.error ? `: ${j.error}` : ''));
  replace(els.progress, progressBar(j, 'job-progress-bar'), ' ', progressText(j));
  setText(els.payoff, fmt(j.progress.mean_payoff));
  setText(els.optimal, fmt(j.summary?.optimal_payoff ?? page.curve?.optimal));
  const final = isFinalJob(j.status);
  els.cancel.hidden = final || !page.ownerToken;
  els.ownerNote.hidden = final || Boolean(page.ownerToken);
  if (final && !page.shownFinal) {
    page.shownFinal = true;
    showFinal(page, j);
  }
  page.dirty = true;
}

async function showFinal(page, j) {
  // The final curve, in case the stream ended before its last curve event.
  fetchCurve(page.id)
    .then((c) => setCurve(page, c))
    .catch(() => {});
  if (j.status !== JobStatus.Succeeded) return;
  replace(page.els.results, resultsCard(page.id, j.summary));
  await showPlay(page, j);
}

/** A succeeded job's results: its summary (when it has one) and its plots. */
function resultsCard(id, summary) {
  const plot = (name, alt, imgId, caption) => h('figure', {}, h('img', { src: `/api/jobs/${encodeURIComponent(id)}/plots/${name}`, alt, id: imgId, loading: 'lazy' }), h('figcaption', {}, caption));
  return h(
    'section',
    { class: 'card' },
    h('h2', {}, 'Results'),
    summary ? h('p', { id: 'job-summary' }, summaryText(summary)) : null,
    h(
      'div',
      { class: 'plots' },
      plot('payoff.png', 'Payoff curve of the job', 'plot-payoff', 'Payoff per epoch'),
      plot('trajectories.png', 'Trajectories of the final test episode', 'plot-trajectories', 'Trajectories of the final test episodes'),
    ),
  );
}

/** A run's summary (`TrainSummary`) in a sentence or two. */
export function summaryText(s) {
  const o = s.final_outcomes;
  return `Final mean test payoff ${fmt(s.final_mean_payoff)} ± ${fmt(s.final_stderr)} (mean of the last ${s.final_window} epochs over ${s.trials} trials); optimal play reaches ${fmt(s.optimal_payoff)} (${s.optimal_outcome}). Last epoch: ${o.captured} captured, ${o.reached} reached, ${o.timeout} timed out${o.mixed ? `, ${o.mixed} mixed` : ''}.`;
}

/** Playing against the guards the job learned, one button a trial, and how each pair fares. */
async function showPlay(page, j) {
  const { play } = page.els;
  let all;
  try {
    all = await get('/api/policies');
  } catch (e) {
    replace(play, errorBox(`The job's policies could not be loaded: ${e.message}`));
    return;
  }
  const mine = all.filter((p) => j.policies.includes(p.id));
  const guards = mine.filter((p) => p.role === Role.Guard);
  if (!guards.length) {
    replace(play, h('section', { class: 'card' }, h('p', { class: 'hint' }, 'This job stored no guard policy to play against.')));
    return;
  }
  const err = h('div');
  const scenario = j.summary?.scenario ?? j.scenario;
  // This job's learned invaders join the panel (at most the 10 the server takes).
  const invaders = mine.filter((p) => p.role === Role.Invader).slice(0, 10).map((p) => p.id);
  const trials = guardsByTrial(guards);
  replace(
    play,
    h(
      'section',
      { class: 'card', id: 'job-play-card' },
      h('h2', {}, 'Play against these guards'),
      h(
        'p',
        { class: 'buttons' },
        trials.map(([trial, ps]) => trialButton(trial, ps, scenario, err)),
      ),
      h('h3', {}, 'How these guards fare'),
      h('p', { class: 'hint' }, 'Each pair against the Apollonius (optimal) invader, one that runs straight for the territory and this job\'s learned invaders, from the test start and 100 seeded starts: the ratio of its payoff to optimal guards\' from the same starts (100% is as good as optimal, 0% lets the invader in). The smallest is the pair\'s robustness.'),
      h(
        'ul',
        { id: 'job-panels' },
        trials.map(([trial, ps]) => fareOf(trial, ps, invaders)),
      ),
      h('details', {}, h('summary', {}, 'Policies of this job'), h('ul', {}, mine.map((p) => h('li', { class: 'mono' }, policyLabel(p))))),
      err,
    ),
  );
}

/** Guard policies grouped by trial (`[trial, policies]`, by trial): one trial's learned together. */
export function guardsByTrial(guards) {
  const byTrial = new Map();
  for (const p of guards) {
    const k = p.trial ?? 0;
    if (!byTrial.has(k)) byTrial.set(k, []);
    byTrial.get(k).push(p);
  }
  return [...byTrial.entries()].sort((a, b) => a[0] - b[0]);
}

function trialButton(trial, ps, scenario, err) {
  const payoff = ps.find((p) => Number.isFinite(p.payoff))?.payoff;
  const b = h('button', { type: 'button', class: 'primary', 'data-trial': trial }, `Play against trial ${trial}'s guards${Number.isFinite(payoff) ? ` (payoff ${payoff.toFixed(2)})` : ''}`);
  b.addEventListener('click', () => attempt(b, err, 'The game could not be started', () => playAgainstGuards(scenario, ps)));
  return b;
}

/** A list item that measures one trial's pair on its panel when asked. */
function fareOf(trial, ps, invaders) {
  const ids = [...ps].sort((a, b) => a.slot - b.slot).map((p) => p.id);
  const out = h('span', { id: `job-panel-${trial}`, 'aria-live': 'polite' });
  const b = h('button', { type: 'button', 'data-panel-trial': trial }, `Measure trial ${trial}'s guards`);
  b.addEventListener('click', async () => {
    b.disabled = true;
    setText(out, ' Measuring…');
    const q = new URLSearchParams({ guards: ids.join(','), starts: '100', seed: '1' });
    if (invaders.length) q.set('invaders', invaders.join(','));
    try {
      const report = await get(`/api/policies/panel?${q}`);
      setText(out, ` ${panelLine(report)}`);
    } catch (e) {
      setText(out, ` The panel could not be measured: ${e.message}`);
      b.disabled = false;
    }
  });
  return h('li', {}, b, out);
}

function setCurve(page, c) {
  if (!page.alive) return;
  page.curve = page.debug.curve = c;
  if (Number.isFinite(c.optimal)) setText(page.els.optimal, fmt(c.optimal));
  page.dirty = true;
}

/** A `curve` event: a patch of the epochs that changed, merged into the copy kept here. */
function onCurve(page, patch) {
  // How many patches came (the tests look: after the first, each holds only what changed).
  page.debug.curvePatches = (page.debug.curvePatches ?? 0) + 1;
  const merged = mergeCurve(page.curve, patch);
  if (merged) {
    setCurve(page, merged);
    return;
  }
  // Nothing to merge into (the page's fetch failed, say): the whole curve again.
  fetchCurve(page.id)
    .then((c) => setCurve(page, c))
    .catch(() => {});
}

/** The curve's canvas for a box `width` CSS pixels wide: at least 260 wide, 200 to 360 high. */
export function curveSize(width) {
  const w = Math.max(260, width);
  return [w, Math.round(Math.min(360, Math.max(200, w * 0.45)))];
}

function frame(page) {
  if (!page.dirty || !page.job) return;
  page.dirty = false;
  if (!page.size) page.size = curveSize(page.els.curveBox.clientWidth);
  const [w, hgt] = page.size;
  drawCurve(sizeCanvas(page.els.canvas, w, hgt), w, hgt, page.curve, page.job.epochs);
}
