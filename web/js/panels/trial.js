// The trial card: start a trial (name, duration, rest first, step to the target) and stop the
// running one; its number and name in the card's head and in the status bar.

import { byId as $, formMsg } from '../format.js';
import { kLeaseKeys } from './lease.js';

export function init(store, api) {
  function render() {
    const id = store.get('state')?.trial_id ?? null;
    const running = id !== null && id !== undefined;
    $('trial-start').disabled = running;
    $('trial-stop').disabled = !running;
    const name = running ? store.get('trialNames')[id] : null;
    $('trial-status').textContent = running ? `#${id}${name ? ` “${name}”` : ''} running` : 'no trial running';
    $('trial-now').textContent = running ? `#${id} running` : 'none';
  }

  // The names of the trials this page has seen started (the state carries only the id).
  function named(id, name) {
    store.update({ trialNames: { ...store.get('trialNames'), [id]: name } });
  }

  $('trial-form').addEventListener('submit', async (event) => {
    event.preventDefault();
    const name = $('trial-name').value.trim();
    if (!name) return;
    const s = store.get();
    const body = { name, estimator: s.state?.estimator || s.config?.estimator || 'integral', reset: $('trial-reset').checked };
    const duration = Number($('trial-duration').value);
    if ($('trial-duration').value !== '' && duration > 0) body.duration_s = duration;
    if ($('trial-target').checked && Array.isArray(s.state?.target_m)) body.target_m = s.state.target_m;
    try {
      const reply = await api.post('/api/trials', body);
      named(reply.id, name);
      formMsg('trial-msg', `Trial #${reply.id} started (${body.estimator}${body.duration_s ? `, ${body.duration_s} s` : ', until stopped'}).`, 'ok');
    } catch (e) {
      formMsg('trial-msg', `Not started (${e.code}): ${e.message}`, 'error');
    }
  });

  $('trial-stop').addEventListener('click', async () => {
    const id = store.get('state')?.trial_id;
    if (id === null || id === undefined) return;
    try {
      const trial = await api.post(`/api/trials/${id}/stop`);
      formMsg('trial-msg', `Trial #${id} ${trial.status}: ${trial.samples ?? trial.metrics?.samples ?? '?'} samples.`, 'ok');
    } catch (e) {
      formMsg('trial-msg', `Stop refused (${e.code}): ${e.message}`, 'error');
    }
  });

  store.subscribe([...kLeaseKeys, 'trialNames'], render);  // a name may come after the trial's first state
  store.subscribe(['state'], (s, previous) => {
    if (s.state?.mode !== previous.state?.mode || (s.state?.trial_id ?? null) !== (previous.state?.trial_id ?? null)) render();
  });

  return { render, named };
}
