//! Training: a form that starts a job, the list of jobs and of stored policies (`#/training`),
//! and one job's live view (`#/job/ID`): progress, the mean payoff curve growing as the epochs
//! finish, Cancel (for a job this browser started: it holds the job's owner token), the
//! finished job's plots, and playing against the guards it learned.

import { h, replace, setText, fmt, fmtDate, errorBox } from '../dom.js';
import { get, post, followJob, isFinalJob, mergeCurve, owned, refusalText } from '../net.js';
import { href } from '../route.js';
import { drawCurve, sizeCanvas } from '../render.js';
import { playAgainstGuards, playAgainstPolicy } from '../play.js';
import { policyLabel } from './lobby.js';
import { panelLine } from '../state.js';
import { ErrorCode, JobStatus, Role } from '../words.js';

const REFRESH_MS = 2000;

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
  let alive = true;
  const timers = new Set();
  const later = (f, ms) => {
    const t = setTimeout(() => {
      timers.delete(t);
      if (alive) f();
    }, ms);
    timers.add(t);
  };

  const scenarioSelect = h('select', { id: 'job-scenario', name: 'scenario' });
  // The server's limits: 1 to 64 trials, trials x epochs at most 200000, and a worst case in
  // player-steps within its budget (it says which when over; /health lists the budgets).
  const trials = h('input', { type: 'number', id: 'job-trials', min: '1', max: '64', value: '2', required: true });
  const epochs = h('input', { type: 'number', id: 'job-epochs', min: '1', max: '200000', value: '100', required: true });
  const seed = h('input', { type: 'number', id: 'job-seed', min: '0', value: '1', required: true });
  const label = h('input', { type: 'text', id: 'job-label', maxlength: '80', placeholder: 'optional' });
  const formError = h('div');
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
      field('Scenario', scenarioSelect),
      field('Trials', trials),
      field('Epochs', epochs, 'the paper: 10 x 500; trials x epochs at most 200000, within the step budget /health lists'),
      field('Seed', seed),
      field('Label', label),
    ),
    formError,
    submit,
  );
  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    submit.disabled = true;
    replace(formError);
    try {
      const body = { scenario: scenarioSelect.value, trials: Number(trials.value), epochs: Number(epochs.value), seed: Number(seed.value) };
      if (label.value.trim()) body.label = label.value.trim();
      const job = await post('/api/jobs', body);
      // The answer is the only one that shows the owner token, which cancelling asks for.
      if (job.owner_token) owned.save('job', job.id, job.owner_token);
      location.hash = href('job', job.id);
    } catch (e) {
      replace(formError, errorBox(`The job could not be started: ${e.message}`));
      submit.disabled = false;
    }
  });

  const jobsBody = h('tbody');
  const jobsNote = h('p', { class: 'hint', 'aria-live': 'polite' });
  const jobRows = new Map();
  const policiesBody = h('tbody');
  const policiesNote = h('p', { class: 'hint', 'aria-live': 'polite' });
  const policiesError = h('div');

  replace(
    root,
    form,
    h(
      'section',
      { class: 'card' },
      h('h2', {}, 'Jobs'),
      h(
        'div',
        { class: 'table-wrap' },
        h('table', { id: 'jobs' }, h('thead', {}, h('tr', {}, ['Job', 'Scenario', 'Status', 'Progress', 'Mean payoff', 'Created', ''].map((t) => h('th', { scope: 'col' }, t)))), jobsBody),
      ),
      jobsNote,
    ),
    h(
      'section',
      { class: 'card' },
      h('h2', {}, 'Stored policies'),
      h('p', { class: 'hint' }, 'Each is one player’s learned controller. Play against a guard policy as the invader (with its teammates from the same trial), or against an invader policy as a guard.'),
      policiesError,
      h(
        'div',
        { class: 'table-wrap' },
        h('table', { id: 'policies' }, h('thead', {}, h('tr', {}, ['Policy', 'Role', 'Scenario', 'Slot', 'From', 'Payoff', 'Created', ''].map((t) => h('th', { scope: 'col' }, t)))), policiesBody),
      ),
      policiesNote,
    ),
  );

  get('/api/scenarios')
    .then((list) => replace(scenarioSelect, list.map((s) => h('option', { value: s.name }, s.name))))
    .catch((e) => replace(formError, errorBox(`The scenarios could not be loaded: ${e.message}`)));

  async function loadJobs() {
    try {
      const jobs = await get('/api/jobs');
      app.debug.jobs = jobs;
      jobs.sort((a, b) => (b.created_ms ?? 0) - (a.created_ms ?? 0));
      setText(jobsNote, jobs.length ? '' : 'No jobs yet.');
      for (const job of jobs) {
        let row = jobRows.get(job.id);
        if (!row) {
          const cells = { name: h('td'), scenario: h('td'), status: h('td'), progress: h('td'), payoff: h('td', { class: 'num' }), created: h('td') };
          const tr = h('tr', { 'data-job': job.id }, Object.values(cells), h('td', {}, h('a', { class: 'button', href: href('job', job.id), 'aria-label': `Open job ${job.id}` }, 'open')));
          row = { tr, cells };
          jobRows.set(job.id, row);
        }
        // Jobs this browser started (it holds their owner tokens): the ones it may cancel.
        const mine = owned.get('job', job.id) !== null;
        row.tr.toggleAttribute('data-yours', mine);
        setText(row.cells.name, `${job.label ? `${job.label} (${job.id})` : job.id}${mine ? ' · yours' : ''}`);
        setText(row.cells.scenario, job.scenario);
        setText(row.cells.status, job.status);
        replace(row.cells.progress, progressBar(job), ' ', progressText(job));
        setText(row.cells.payoff, fmt(job.progress.mean_payoff));
        setText(row.cells.created, fmtDate(job.created_ms));
        jobsBody.append(row.tr);
      }
    } catch (e) {
      setText(jobsNote, `The jobs could not be loaded: ${e.message}`);
    }
    later(loadJobs, REFRESH_MS);
  }

  let policies = [];
  let policiesShown = '';
  async function loadPolicies() {
    try {
      policies = await get('/api/policies');
      policies.sort((a, b) => (b.created_ms ?? 0) - (a.created_ms ?? 0));
      const key = policies.map((p) => p.id).join(',');
      // Rebuild only when the list changed, so a focused button keeps its focus.
      if (key !== policiesShown) {
        policiesShown = key;
        setText(policiesNote, policies.length ? '' : 'No stored policies yet.');
        replace(
          policiesBody,
          policies.map((p) => {
            const play = h('button', { type: 'button', 'data-policy': p.id }, p.role === Role.Guard ? 'play the invader against it' : 'play a guard against it');
            play.addEventListener('click', async () => {
              play.disabled = true;
              replace(policiesError);
              try {
                await playAgainstPolicy(p, policies);
              } catch (e) {
                replace(policiesError, errorBox(`The game could not be started: ${e.message}`));
                play.disabled = false;
              }
            });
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
          }),
        );
      }
    } catch (e) {
      setText(policiesNote, `The policies could not be loaded: ${e.message}`);
    }
    later(loadPolicies, 5000);
  }

  loadJobs();
  loadPolicies();
  return {
    unmount() {
      alive = false;
      timers.forEach(clearTimeout);
    },
  };
}

export function mountJob(root, route, app) {
  const id = route.id;
  let alive = true;
  let job = null;
  let curve = null;
  let stopFollowing = null;
  let dirty = true;
  let shownFinal = false;

  const title = h('h1', {}, `Training job ${id}`);
  const statusEl = h('dd', { id: 'job-status' }, '–');
  const progressEl = h('dd', { id: 'job-progress' }, '–');
  const payoffEl = h('dd', { id: 'job-payoff' }, '–');
  const optimalEl = h('dd', { id: 'job-optimal' }, '–');
  // Cancel is offered only with the job's owner token, which only the browser that started the
  // job holds; anyone else would only get the server's 403.
  let ownerToken = owned.get('job', id);
  const cancel = h('button', { type: 'button', id: 'job-cancel', hidden: true }, 'Cancel');
  const ownerNote = h('p', { class: 'hint', id: 'job-owner-note', hidden: true }, 'This browser did not start this job, so it cannot cancel it.');
  const message = h('div', { 'aria-live': 'polite' });
  // The live stream's own state, apart from `message`: a job event clears this note, never
  // an error a click was answered with (a refused Cancel must stay said).
  const liveNote = h('div', { 'aria-live': 'polite' });
  const canvas = h('canvas', { id: 'job-curve', role: 'img', 'aria-label': 'Mean test payoff per epoch, with the optimal payoff as a dashed line' });
  const curveBox = h('div', { class: 'curve' }, canvas);
  const results = h('div', { id: 'job-results' });
  const play = h('div', { id: 'job-play' });

  replace(
    root,
    h(
      'section',
      { class: 'card' },
      title,
      h(
        'dl',
        { class: 'facts' },
        h('dt', {}, 'Status'),
        statusEl,
        h('dt', {}, 'Progress'),
        progressEl,
        h('dt', {}, 'Mean test payoff (latest epochs)'),
        payoffEl,
        h('dt', {}, 'Optimal payoff'),
        optimalEl,
      ),
      cancel,
      ownerNote,
      message,
      liveNote,
    ),
    h('section', { class: 'card' }, h('h2', {}, 'Mean test payoff per epoch'), h('p', { class: 'hint' }, 'The mean over trials of each epoch’s test payoff, with one standard error as a band; the dashed line is the optimal payoff (every player Apollonius).'), curveBox),
    play,
    results,
    h('p', { class: 'links' }, h('a', { href: href('training') }, 'All jobs'), ' · ', h('a', { href: href('lobby') }, 'Lobby')),
  );

  cancel.addEventListener('click', async () => {
    cancel.disabled = true;
    try {
      const j = await post(`/api/jobs/${encodeURIComponent(id)}/cancel`, {}, { owner: ownerToken });
      if (j && j.id) showJob(j);
    } catch (e) {
      replace(message, errorBox(`The job could not be cancelled: ${refusalText(e, `job ${id}`)}`));
      cancel.disabled = false;
      if (e.code === ErrorCode.NotOwner) {
        // The server refused the token kept here: it can never cancel this job, so it is
        // dropped and the button that cannot work goes.
        owned.forget('job', id);
        ownerToken = null;
        if (job) showJob(job);
      }
    }
  });

  function showJob(j) {
    // Answers can cross: the Cancel answer may say "running" after the stream said
    // "cancelled". A final status is the last word.
    if (job && isFinalJob(job.status) && !isFinalJob(j.status)) return;
    job = j;
    app.debug.job = j;
    setText(title, j.label ? `Training job ${j.label} (${j.id})` : `Training job ${j.id}`);
    setText(statusEl, j.status + (j.error ? `: ${j.error}` : ''));
    replace(progressEl, progressBar(j, 'job-progress-bar'), ' ', progressText(j));
    setText(payoffEl, fmt(j.progress.mean_payoff));
    const optimal = j.summary?.optimal_payoff ?? curve?.optimal;
    setText(optimalEl, fmt(optimal));
    cancel.hidden = isFinalJob(j.status) || !ownerToken;
    ownerNote.hidden = isFinalJob(j.status) || Boolean(ownerToken);
    if (isFinalJob(j.status) && !shownFinal) {
      shownFinal = true;
      showFinal(j);
    }
    dirty = true;
  }

  async function showFinal(j) {
    // The final curve, in case the stream ended before its last curve event.
    fetchCurve(id)
      .then(setCurve)
      .catch(() => {});
    if (j.status === JobStatus.Succeeded) {
      const s = j.summary;
      const parts = [h('h2', {}, 'Results')];
      if (s) {
        parts.push(
          h(
            'p',
            { id: 'job-summary' },
            `Final mean test payoff ${fmt(s.final_mean_payoff)} ± ${fmt(s.final_stderr)} (mean of the last ${s.final_window} epochs over ${s.trials} trials); optimal play reaches ${fmt(s.optimal_payoff)} (${s.optimal_outcome}). Last epoch: ${s.final_outcomes.captured} captured, ${s.final_outcomes.reached} reached, ${s.final_outcomes.timeout} timed out${s.final_outcomes.mixed ? `, ${s.final_outcomes.mixed} mixed` : ''}.`,
          ),
        );
      }
      parts.push(
        h(
          'div',
          { class: 'plots' },
          h('figure', {}, h('img', { src: `/api/jobs/${encodeURIComponent(id)}/plots/payoff.png`, alt: 'Payoff curve of the job', id: 'plot-payoff', loading: 'lazy' }), h('figcaption', {}, 'Payoff per epoch')),
          h('figure', {}, h('img', { src: `/api/jobs/${encodeURIComponent(id)}/plots/trajectories.png`, alt: 'Trajectories of the final test episode', id: 'plot-trajectories', loading: 'lazy' }), h('figcaption', {}, 'Trajectories of the final test episodes')),
        ),
      );
      replace(results, h('section', { class: 'card' }, parts));
      await showPlay(j);
    }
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

  async function showPlay(j) {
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
    // One set of guards per trial: the guards of one trial learned together.
    const byTrial = new Map();
    for (const p of guards) {
      const k = p.trial ?? 0;
      if (!byTrial.has(k)) byTrial.set(k, []);
      byTrial.get(k).push(p);
    }
    const err = h('div');
    const scenario = j.summary?.scenario ?? j.scenario;
    // This job's learned invaders join the panel (at most the 10 the server takes).
    const invaders = mine.filter((p) => p.role === Role.Invader).slice(0, 10).map((p) => p.id);
    const fares = [];
    const buttons = [...byTrial.entries()]
      .sort((a, b) => a[0] - b[0])
      .map(([trial, ps]) => {
        fares.push(fareOf(trial, ps, invaders));
        const payoff = ps.find((p) => Number.isFinite(p.payoff))?.payoff;
        const b = h('button', { type: 'button', class: 'primary', 'data-trial': trial }, `Play against trial ${trial}'s guards${Number.isFinite(payoff) ? ` (payoff ${payoff.toFixed(2)})` : ''}`);
        b.addEventListener('click', async () => {
          b.disabled = true;
          replace(err);
          try {
            await playAgainstGuards(scenario, ps);
          } catch (e) {
            replace(err, errorBox(`The game could not be started: ${e.message}`));
            b.disabled = false;
          }
        });
        return b;
      });
    replace(
      play,
      h(
        'section',
        { class: 'card', id: 'job-play-card' },
        h('h2', {}, 'Play against these guards'),
        h('p', { class: 'buttons' }, buttons),
        h('h3', {}, 'How these guards fare'),
        h('p', { class: 'hint' }, 'Each pair against the Apollonius (optimal) invader, one that runs straight for the territory and this job\'s learned invaders, from the test start and 100 seeded starts: the ratio of its payoff to optimal guards\' from the same starts (100% is as good as optimal, 0% lets the invader in). The smallest is the pair\'s robustness.'),
        h('ul', { id: 'job-panels' }, fares),
        h('details', {}, h('summary', {}, 'Policies of this job'), h('ul', {}, mine.map((p) => h('li', { class: 'mono' }, policyLabel(p))))),
        err,
      ),
    );
  }

  function setCurve(c) {
    if (!alive) return;
    curve = c;
    app.debug.curve = c;
    if (Number.isFinite(c.optimal)) setText(optimalEl, fmt(c.optimal));
    dirty = true;
  }

  /** A `curve` event: a patch of the epochs that changed, merged into the copy kept here. */
  function onCurve(patch) {
    // How many patches came (the tests look: after the first, each holds only what changed).
    app.debug.curvePatches = (app.debug.curvePatches ?? 0) + 1;
    const merged = mergeCurve(curve, patch);
    if (merged) {
      setCurve(merged);
      return;
    }
    // Nothing to merge into (the page's fetch failed, say): the whole curve again.
    fetchCurve(id)
      .then(setCurve)
      .catch(() => {});
  }

  Promise.all([get(`/api/jobs/${encodeURIComponent(id)}`), fetchCurve(id).catch(() => null)])
    .then(([j, c]) => {
      if (!alive) return;
      if (c) setCurve(c);
      showJob(j);
      if (!isFinalJob(j.status)) {
        stopFollowing = followJob(id, {
          onJob: (x) => {
            if (!alive) return;
            replace(liveNote);
            showJob(x);
          },
          onCurve: (x) => alive && onCurve(x),
          onTrouble: () => alive && replace(liveNote, h('p', { class: 'hint' }, 'The live updates were interrupted; reconnecting…')),
        });
      }
    })
    .catch((e) => alive && replace(message, errorBox(`The job could not be loaded: ${e.message}`)));

  let size = null;
  const onResize = () => {
    size = null;
    dirty = true;
  };
  window.addEventListener('resize', onResize);

  function frame() {
    if (!dirty || !job) return;
    dirty = false;
    if (!size) {
      const w = Math.max(260, curveBox.clientWidth);
      size = [w, Math.round(Math.min(360, Math.max(200, w * 0.45)))];
    }
    const ctx = sizeCanvas(canvas, size[0], size[1]);
    drawCurve(ctx, size[0], size[1], curve, job.epochs);
  }

  return {
    frame,
    unmount() {
      alive = false;
      stopFollowing?.();
      window.removeEventListener('resize', onResize);
    },
  };
}
