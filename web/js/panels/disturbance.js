// The disturbance card: a force on the tip of the simulated plant for a while, and the status
// bar's badge while one acts.

import { byId as $, fixed, formMsg } from '../format.js';

export function init(store, api, { log }) {
  function configure(config) {
    const sim = config.plant === 'sim';
    $('force-btn').disabled = !sim;
    $('disturbance-msg').textContent = sim ? '' : 'Disturbances act on the simulated plant only.';
  }

  function tick(s) {
    $('force-badge').hidden = !s.force_active;
  }

  $('disturbance-form').addEventListener('submit', async (event) => {
    event.preventDefault();
    const force = ['x', 'y', 'z'].map((a) => Number($(`force-${a}`).value) / 1000);
    const duration = Number($('force-duration').value);
    try {
      await api.post('/api/disturbance', { force_n: force, duration_s: duration });
      formMsg('disturbance-msg', `Pushing the tip with (${force.map((f) => fixed(f * 1000, 1)).join(', ')}) mN for ${fixed(duration, 1)} s.`, 'ok');
      log(`disturbance ${fixed(Math.hypot(...force) * 1000, 1)} mN for ${fixed(duration, 1)} s`);
    } catch (e) {
      formMsg('disturbance-msg', `Refused (${e.code}): ${e.message}`, 'error');
    }
  });

  return { configure, tick };
}
