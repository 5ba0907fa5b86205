// The gains card: the editor of the gains GET /api/config names in gain_names, the stability
// report that follows it as the user types (GET /api/stability?kp=.. is a dry run: nothing is
// applied until Apply), the tune (POST /api/tune searches certified gains on a simulated copy of
// the preset in the background, README "Tune": the page polls GET /api/tune and, when the tune it
// started is done, fills the editor with the tuned gains, applied like any edited gains), and the
// status bar's badge while forced gains are in force.

import { byId as $, el, fixed, formMsg, sig } from '../format.js';

const kProposeDelayMs = 150;       // the dry run waits for a pause in the typing
const kTunePollMs = 500;
const kTuneRetryMs = 2000;

export function init(store, api, { onApplied }) {
  let proposedTimer = null;
  let proposedSeq = 0;             // the newest dry run: an older answer is dropped
  let tunePoll = null;
  let tuneFill = false;            // this page started the tune: its result goes into the editor

  const gains = () => store.get('config')?.gains;
  // The editor's box of each gain the server names (an input per name in the page).
  const inputs = () => (store.get('config')?.gain_names ?? [])
    .map((name) => document.querySelector(`[data-gain="${name}"]`)).filter(Boolean);

  function fill(force) {
    const current = gains();
    if (!current) return;
    for (const input of inputs()) {
      if (!force && input.classList.contains('changed')) continue;
      input.value = current[input.dataset.gain] ?? '';
      input.classList.remove('changed');
    }
  }

  function renderStability(report, which) {
    const table = $('stability');
    if (!report) { table.replaceChildren(); return; }
    $('report-title').textContent = which === 'proposed' ? 'stability report: proposed gains (refused)'
      : which === 'draft' ? `stability report: edited gains, not applied — ${report.ok ? 'proven' : 'NOT proven'}`
      : `stability report: current gains — ${report.ok ? 'proven' : 'NOT proven'}`;
    $('report-title').className = which === 'proposed' || !report.ok ? 'msg error' : 'muted';
    $('alpha-interval').textContent = report.alpha_interval_exists ? `α ∈ (${sig(report.alpha_min, 3)}, ${sig(report.alpha_max, 3)})` : 'no admissible α';
    const head = el('tr', {}, el('th', { text: 'cond.' }), el('th', { text: '' }), el('th', { text: 'margin' }), el('th', { text: 'inequality' }));
    const rows = report.inequalities.map((q) => el('tr', { class: q.gating ? (q.holds ? '' : 'fail') : 'info', title: q.note || '' },
      el('td', { text: q.id === 'positive' ? '> 0' : `(${q.id})` }),
      el('td', { class: 'holds', text: q.holds ? '✓' : '✗' }),
      el('td', { class: 'num', text: sig(q.margin, 3) }),
      el('td', { text: `${q.expression}${q.gating ? '' : ' (info)'}` })));
    table.replaceChildren(el('thead', {}, head), el('tbody', {}, ...rows));
  }

  function propose() {
    clearTimeout(proposedTimer);
    proposedTimer = setTimeout(async () => {
      const changed = inputs().filter((input) => input.classList.contains('changed'));
      if (changed.length === 0) {
        renderStability(store.get('stability'), 'current');
        return;
      }
      const query = new URLSearchParams();
      for (const input of changed) {
        if (input.value === '' || !Number.isFinite(Number(input.value))) return;
        query.set(input.dataset.gain, input.value);
      }
      const seq = ++proposedSeq;
      try {
        const report = await api.get(`/api/stability?${query}`);
        if (seq === proposedSeq) renderStability(report, 'draft');
      } catch { /* an invalid value is refused on Apply with its message */ }
    }, kProposeDelayMs);
  }

  function dropDraft() {
    clearTimeout(proposedTimer);
    ++proposedSeq;  // a dry run still in flight must not overwrite what comes now
  }

  async function loadStability() {
    try {
      const stability = await api.get('/api/stability');
      store.update({ stability, forcedGains: stability && !stability.ok });
      renderStability(stability, 'current');
    } catch { /* shown by the connection status */ }
  }

  async function apply(event) {
    event.preventDefault();
    dropDraft();
    const body = {};
    for (const input of inputs()) body[input.dataset.gain] = Number(input.value);
    if ($('gains-force').checked) body.force = true;
    try {
      const reply = await api.put('/api/gains', body);
      const config = store.get('config');
      store.update({ forcedGains: !!reply.forced, stability: reply.stability, ...(config ? { config: { ...config, gains: reply.gains } } : {}) });
      formMsg('gains-msg', reply.forced ? 'Applied although the stability conditions fail (forced).' : 'Applied: every gating condition holds.', reply.forced ? 'warn' : 'ok');
      fill(true);
      onApplied();
      renderStability(reply.stability, 'current');
    } catch (e) {
      if (e.code === 'unstable_gains' && e.details?.report) {
        const failing = e.details.report.inequalities.filter((q) => q.gating && !q.holds).map((q) => `(${q.id})`).join(', ');
        formMsg('gains-msg', `Refused: fails ${failing}. Tick “force unproven” to apply anyway.`, 'error');
        renderStability(e.details.report, 'proposed');
      } else {
        formMsg('gains-msg', `Refused (${e.code}): ${e.message}`, 'error');
      }
    }
  }

  function renderTune(status) {
    const running = status?.status === 'running';
    $('gains-tune').disabled = running;
    $('gains-tune-cancel').hidden = !running;
    const p = status?.progress;
    const best = p && p.best_cost !== null ? ` · best cost ${sig(p.best_cost, 3)} s` : '';
    if (running) {
      $('tune-status').textContent = `tune: round ${(p?.round ?? 0) + 1}/${p?.rounds ?? '?'} · ${p?.runs_done ?? 0}/${p?.runs_total ?? '?'} runs${best}`;
    } else if (status?.status === 'done' && status.result) {
      const r = status.result;
      $('tune-status').textContent = `tuned in ${r.runs} runs (${fixed(r.wall_s, 1)} s): cost ${sig(r.preset_cost, 3)} s → ${sig(r.cost, 3)} s`;
    } else if (status?.status === 'cancelled' || status?.status === 'failed') {
      $('tune-status').textContent = `tune ${status.status}${status.error ? `: ${status.error}` : ''}`;
    }
  }

  function fillTuned(tuned) {
    for (const input of inputs()) {
      const value = tuned?.[input.dataset.gain];
      if (typeof value !== 'number') continue;
      input.value = String(value);
      input.classList.toggle('changed', value !== gains()?.[input.dataset.gain]);
    }
    formMsg('gains-msg', 'Tuned gains in the editor, not applied: Apply to use them.', 'ok');
    propose();
  }

  // A tune started before (this page or another) shows its progress.
  async function pollTune() {
    clearTimeout(tunePoll);
    let status;
    try {
      status = await api.get('/api/tune');
    } catch {
      tunePoll = setTimeout(pollTune, kTuneRetryMs);
      return;
    }
    renderTune(status);
    if (status.status === 'running') {
      tunePoll = setTimeout(pollTune, kTunePollMs);
      return;
    }
    if (tuneFill && status.status === 'done' && status.result) fillTuned(status.result.gains);
    tuneFill = false;
  }

  // A tune event: its progress while it runs.
  function onTune(e) {
    if (e.progress && e.status === 'running') renderTune(e);
  }

  function tick() {
    $('gains-badge').hidden = !store.get('forcedGains');
  }

  for (const input of document.querySelectorAll('[data-gain]')) {
    input.addEventListener('input', () => {
      input.classList.toggle('changed', Number(input.value) !== gains()?.[input.dataset.gain]);
      propose();
    });
  }
  $('gains-revert').addEventListener('click', () => {
    dropDraft();
    fill(true);
    formMsg('gains-msg', '');
    renderStability(store.get('stability'), 'current');
  });
  $('gains-form').addEventListener('submit', apply);
  $('gains-tune').addEventListener('click', async () => {
    const budget = Number($('tune-budget').value);
    const body = Number.isInteger(budget) && budget > 0 ? { budget } : {};
    try {
      renderTune(await api.post('/api/tune', body));
      tuneFill = true;
      pollTune();
    } catch (e) {
      formMsg('gains-msg', `Tune refused (${e.code}): ${e.message}`, 'error');
    }
  });
  $('gains-tune-cancel').addEventListener('click', async () => {
    try {
      await api.del('/api/tune');
    } catch (e) {
      formMsg('gains-msg', `Cancel refused (${e.code}): ${e.message}`, 'error');
    }
    pollTune();
  });

  return { fill, loadStability, pollTune, onTune, tick };
}
