// The Trials page: every logged trial with its status and metrics, downloads of its samples
// (CSV / JSON, streamed by the server), the server's PNG figure of one trial, and the server's
// comparison figure of two (GET /api/trials/{id}/plot.png?compare=ID). The list comes a page at
// a time, newest first (GET /api/trials?limit=N&before=ID); "Load older" pages on with the
// answer's next_before.

import { el, fixed, isoToLocal, sig } from './format.js';

const kAxes = ['x', 'y', 'z'];

function maxOf(values) {
  const finite = values.filter((v) => Number.isFinite(v));
  return finite.length ? Math.max(...finite) : null;
}

function regulatedAxes(trial, fallback) {
  const m = trial.metrics;
  if (!m) return fallback;
  const axes = kAxes.filter((a) => m[a] && Number.isFinite(m[a].rmse_m));
  return axes.length ? axes : fallback;
}

// Time of day for today's trials, the date for older ones.
function shortTime(iso) {
  const full = isoToLocal(iso);
  const today = isoToLocal(new Date().toISOString()).slice(0, 10);
  return full.startsWith(today) ? full.slice(11) : full.slice(0, 10);
}

function lengthS(trial) {
  if (trial.metrics && Number.isFinite(trial.metrics.sim_time_s)) return trial.metrics.sim_time_s;
  return null;
}

export class TrialsPage {
  constructor(api, { canControl, onMessage }) {
    this.api = api;
    this.canControl = canControl;
    this.onMessage = onMessage;
    this.trials = [];
    this.pageSize = 200;           // trials per request (the server's default; 1..1000)
    this.nextBefore = null;        // the id to page on from, null when every trial is listed
    this.total = 0;
    this.selected = null;
    this.regulated = kAxes;
    this.preset = '';              // the server's preset and the unit of its u
    this.uUnit = 'kPa';
    this.figureUrl = '';
    this.figureRequest = 0;
    this.visible = false;
    this.tbody = document.querySelector('#trials-table tbody');
    this.figure = document.getElementById('figure');
    this.figureMsg = document.getElementById('figure-msg');
    this.compare = document.getElementById('compare-with');
    document.getElementById('trials-refresh').addEventListener('click', () => this.refresh());
    document.getElementById('trials-more').addEventListener('click', () => this.loadOlder());
    this.compare.addEventListener('change', () => this.loadFigure());
    for (const box of document.querySelectorAll('[data-signal]')) box.addEventListener('change', () => this.loadFigure());
    document.getElementById('trial-delete').addEventListener('click', () => this.deleteSelected());
    this.figure.addEventListener('load', () => {
      this.figure.hidden = false;
      this.figure.dataset.loaded = String(this.figure.naturalWidth > 0);
    });
    new ResizeObserver(() => { if (this.visible) this.scheduleFigure(); }).observe(document.querySelector('.figure-wrap'));
  }

  setRegulated(axes) { this.regulated = axes && axes.length ? axes : kAxes; }
  setUnit(preset, uUnit) { this.preset = preset; this.uUnit = uUnit; }

  // The unit of a trial's effort: u in kPa, or in model units on the paper's model (paper-sim,
  // no pressure regulators). A trial of another preset than the server's (the same database used
  // with another --preset) is told by its preset's name.
  effortUnit(trial) {
    const unit = trial.preset === this.preset ? this.uUnit : trial.preset === 'paper-sim' ? 'model units' : 'kPa';
    return unit === 'kPa' ? 'kPa²·s' : '(model units)²·s';
  }

  show(visible) {
    this.visible = visible;
    if (visible) this.refresh();
  }

  // One page older than before (before = null: the newest).
  async fetchPage(before) {
    const q = new URLSearchParams({ limit: String(this.pageSize) });
    if (before !== null) q.set('before', String(before));
    return this.api.get(`/api/trials?${q}`);
  }

  // The newest trials again, as many pages as were shown (older pages a user loaded stay).
  async refresh() {
    const wanted = Math.max(this.trials.length, 1);
    const trials = [];
    let before = null;
    let total = 0;
    try {
      do {
        const data = await this.fetchPage(before);
        trials.push(...(data.trials || []));
        before = data.next_before ?? null;
        total = data.total ?? trials.length;
      } while (before !== null && trials.length < wanted);
    } catch (e) {
      this.onMessage(`trials: ${e.message}`, 'bad');
      return;
    }
    this.setTrials(trials, before, total);
  }

  async loadOlder() {
    if (this.nextBefore === null) return;
    let data;
    try {
      data = await this.fetchPage(this.nextBefore);
    } catch (e) {
      this.onMessage(`trials: ${e.message}`, 'bad');
      return;
    }
    const known = new Set(this.trials.map((t) => t.id));
    this.setTrials([...this.trials, ...(data.trials || []).filter((t) => !known.has(t.id))], data.next_before ?? null,
      data.total ?? this.total);
  }

  setTrials(trials, nextBefore, total) {
    this.trials = trials.slice().sort((a, b) => b.id - a.id);
    this.nextBefore = nextBefore;
    this.total = total;
    this.renderList();
    if (this.selected !== null) {
      const still = this.trials.find((t) => t.id === this.selected);
      if (still) this.renderDetail(still, true);
      else this.select(null);
    } else if (this.trials.length && this.visible) {
      this.select(this.trials[0].id);
    }
  }

  renderList() {
    const more = this.nextBefore !== null;
    document.getElementById('trials-count').textContent = more ? `${this.trials.length} of ${this.total} logged` : `${this.trials.length} logged`;
    const button = document.getElementById('trials-more');
    button.hidden = !more;
    button.textContent = `Load older trials (${this.total - this.trials.length} more)`;
    const rows = this.trials.map((t) => {
      const axes = regulatedAxes(t, this.regulated);
      const m = t.metrics;
      const finalErr = m ? maxOf(axes.map((a) => Math.abs(m[a]?.final_error_m))) : null;
      const settling = m ? axes.map((a) => m[a]?.settling_time_s) : [];
      const notSettled = m && settling.some((v) => v === null || v === undefined);
      const row = el('tr', { 'data-id': t.id, class: t.id === this.selected ? 'selected' : '' },
        el('td', { text: t.id }),
        el('td', { class: 'name', text: t.name || '—', title: t.name }),
        el('td', {}, el('span', { class: `status status-${t.status}`, text: t.status, title: t.end_reason ?? null })),
        el('td', { text: t.estimator === 'integral' ? 'integral' : t.estimator === 'rbfnn' ? 'RBFNN' : t.estimator }),
        el('td', { text: shortTime(t.started_at), title: isoToLocal(t.started_at) }),
        el('td', { class: 'num', text: fixed(lengthS(t), 2) }),
        el('td', { class: 'num', text: m && Number.isFinite(m.samples) ? m.samples : '—' }),
        el('td', { class: 'num', text: finalErr === null ? '—' : fixed(finalErr * 1000, 3) }),
        el('td', { class: 'num', text: !m ? '—' : notSettled ? 'never' : fixed(maxOf(settling), 2), title: notSettled ? 'an axis did not settle' : null }));
      row.addEventListener('click', () => this.select(t.id));
      return row;
    });
    this.tbody.replaceChildren(...rows);
  }

  select(id) {
    this.selected = id;
    for (const row of this.tbody.querySelectorAll('tr')) row.classList.toggle('selected', Number(row.dataset.id) === id);
    const trial = this.trials.find((t) => t.id === id);
    this.renderDetail(trial || null, false);
  }

  renderDetail(trial, keepCompare) {
    const csv = document.getElementById('dl-csv');
    const json = document.getElementById('dl-json');
    const mcap = document.getElementById('dl-mcap');
    const del = document.getElementById('trial-delete');
    const title = document.getElementById('detail-title');
    const sub = document.getElementById('detail-sub');
    if (!trial) {
      title.textContent = 'Select a trial';
      sub.textContent = '';
      for (const a of [csv, json, mcap]) { a.removeAttribute('href'); a.classList.add('disabled'); }
      this.compare.disabled = true;
      del.disabled = true;
      document.getElementById('metrics').replaceChildren();
      this.figure.hidden = true;
      this.figure.removeAttribute('src');
      this.figureMsg.textContent = this.trials.length ? '' : 'No trials yet: start one on the Live page.';
      return;
    }
    title.textContent = `#${trial.id} ${trial.name || ''}`;
    sub.textContent = `${trial.status}${trial.end_reason ? ` (${trial.end_reason})` : ''} · ${trial.estimator} · ${trial.preset}/${trial.plant} · ${isoToLocal(trial.started_at)}${trial.ended_at ? ` → ${isoToLocal(trial.ended_at).slice(11)}` : ''}`;
    csv.href = `/api/trials/${trial.id}/samples.csv`;
    csv.setAttribute('download', `trial-${trial.id}.csv`);
    json.href = `/api/trials/${trial.id}/samples.json`;
    json.setAttribute('download', `trial-${trial.id}.json`);
    // MCAP (README "Foxglove and MCAP"): opens in Foxglove.
    mcap.href = `/api/trials/${trial.id}/trial.mcap`;
    mcap.setAttribute('download', `trial-${trial.id}.mcap`);
    for (const a of [csv, json, mcap]) a.classList.remove('disabled');
    del.disabled = trial.status === 'running' || !this.canControl();

    const previous = keepCompare ? this.compare.value : '';
    const options = [el('option', { value: '', text: '— none —' })];
    for (const other of this.trials) {
      if (other.id === trial.id) continue;
      options.push(el('option', { value: other.id, text: `#${other.id} ${other.name || ''} (${other.estimator})` }));
    }
    this.compare.replaceChildren(...options);
    this.compare.value = options.some((o) => o.value === previous) ? previous : '';
    this.compare.disabled = options.length < 2;

    this.renderMetrics(trial);
    this.loadFigure();
  }

  renderMetrics(trial) {
    const table = document.getElementById('metrics');
    const m = trial.metrics;
    if (!m) {
      table.replaceChildren(el('tbody', {}, el('tr', {}, el('td', { text: trial.status === 'running' ? 'running: metrics come when it ends' : 'no metrics' }))));
      return;
    }
    const head = el('thead', {}, el('tr', {},
      ...['axis', 'final error mm', 'overshoot %', 'rise s', 'settling s', 'RMSE mm', 'IAE mm·s'].map((h) => el('th', { text: h }))));
    const body = el('tbody', {}, ...kAxes.map((a) => {
      const v = m[a] || {};
      return el('tr', {},
        el('td', { text: a }),
        el('td', { text: Number.isFinite(v.final_error_m) ? fixed(v.final_error_m * 1000, 3) : '—' }),
        el('td', { text: fixed(v.overshoot_pct, 1) }),
        el('td', { text: fixed(v.rise_time_s, 2) }),
        el('td', { text: Number.isFinite(v.rmse_m) && !Number.isFinite(v.settling_time_s) ? 'not settled' : fixed(v.settling_time_s, 2) }),
        el('td', { text: Number.isFinite(v.rmse_m) ? fixed(v.rmse_m * 1000, 3) : '—' }),
        el('td', { text: Number.isFinite(v.iae_m_s) ? fixed(v.iae_m_s * 1000, 2) : '—' }));
    }));
    const foot = el('tfoot', {}, el('tr', {}, el('td', {
      colspan: 7,
      text: `${m.samples} samples, ${m.dropped_samples} dropped · ${fixed(m.sim_time_s, 2)} s simulated in ${fixed(m.wall_time_s, 2)} s (×${fixed(m.realtime_factor, 1)}) · effort ∫Σu² ${sig(m.effort_u2_s, 3)} ${this.effortUnit(trial)}`,
    })));
    const parts = [head, body];
    const tr = m.tracking;
    if (tr) {
      // A path ran: RMS and max of tip - target and the tip's lag, after the first period.
      parts.push(el('thead', {}, el('tr', {}, ...[`tracking (from ${fixed(tr.start_s, 1)} s)`, 'RMS mm', 'max mm', 'lag s']
        .map((h) => el('th', { text: h })))));
      parts.push(el('tbody', { id: 'tracking-rows' }, ...kAxes.map((a) => {
        const v = tr[a] || {};
        return el('tr', { 'data-axis': a }, el('td', { text: a }),
          el('td', { text: Number.isFinite(v.rms_m) ? fixed(v.rms_m * 1000, 3) : '—' }),
          el('td', { text: Number.isFinite(v.max_m) ? fixed(v.max_m * 1000, 3) : '—' }),
          el('td', { text: Number.isFinite(v.lag_s) ? fixed(v.lag_s, 3) : '—' }));
      })));
    }
    parts.push(foot);
    table.replaceChildren(...parts);
  }

  scheduleFigure() {
    clearTimeout(this.figureTimer);
    this.figureTimer = setTimeout(() => this.loadFigure(), 250);
  }

  figureQuery() {
    const wrap = document.querySelector('.figure-wrap');
    const clamp = (v) => Math.max(320, Math.min(4000, Math.floor(v)));
    const signals = [...document.querySelectorAll('[data-signal]')].filter((b) => b.checked).map((b) => b.dataset.signal);
    const q = new URLSearchParams();
    q.set('width', clamp(wrap.clientWidth - 2));
    q.set('height', clamp(wrap.clientHeight - 2));
    q.set('signals', (signals.length ? signals : ['tip']).join(','));
    if (this.compare.value) q.set('compare', this.compare.value);
    return q.toString();
  }

  // Fetched through the Api (token, 401 handling) rather than set as src: a refusal (e.g. 409 no_samples while a trial
  // has not logged anything yet) is JSON with a message to show, and a re-plot of a trial that
  // gained samples is never served from the image cache.
  async loadFigure() {
    if (this.selected === null || !this.visible) return;
    const trial = this.trials.find((t) => t.id === this.selected);
    if (!trial) return;
    const request = ++this.figureRequest;
    const path = `/api/trials/${trial.id}/plot.png?${this.figureQuery()}`;
    this.figureMsg.textContent = 'drawing figure…';
    let blob;
    try {
      blob = await this.api.blob(path);
    } catch (e) {
      if (request !== this.figureRequest) return;
      if (e.status !== 0) this.figure.hidden = true;
      this.figureMsg.textContent = `figure: ${e.status === 0 ? e.message : e.details?.message || `HTTP ${e.status}`}`;
      return;
    }
    if (request !== this.figureRequest) return;
    if (this.figureUrl) URL.revokeObjectURL(this.figureUrl);
    this.figureUrl = URL.createObjectURL(blob);
    this.figure.dataset.loaded = 'false';
    this.figure.dataset.path = path;
    this.figure.alt = this.compare.value ? `trials ${trial.id} and ${this.compare.value} compared` : `figure of trial ${trial.id}`;
    this.figure.src = this.figureUrl;
    this.figureMsg.textContent = '';
  }

  async deleteSelected() {
    const id = this.selected;
    if (id === null || !window.confirm(`Delete trial ${id} and all its samples?`)) return;
    try {
      await this.api.del(`/api/trials/${id}`);
      this.onMessage(`trial ${id} deleted`, '');
    } catch (e) {
      this.onMessage(`delete trial ${id}: ${e.message}`, 'bad');
    }
    this.selected = null;
    this.refresh();
  }
}
