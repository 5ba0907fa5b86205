// The status bar: the preset, the loop's health (rate, overruns, tracker frame age), the rate
// of the state stream, simulated time and the trial log's disk; refreshed at 10 Hz by tick().

import { byId as $, fixed } from '../format.js';

const kRateWindowMs = 2000;        // the stream rate counts the states of the last 2 s

export function init(store) {
  const stateTimes = [];           // arrival of each state in the rate window (performance.now())

  function countState(now) {
    stateTimes.push(now);
    while (stateTimes.length && stateTimes[0] < now - kRateWindowMs) stateTimes.shift();
  }

  function configure(config) {
    $('preset').textContent = `${config.preset} · ${config.plant} plant · ${config.fmas} FMA${config.fmas > 1 ? 's' : ''}${config.time_scale && config.time_scale !== 1 ? ` · time ×${config.time_scale}` : ''}`;
  }

  function tick(s, now) {
    const { config, hello, helloAt } = store.get();
    const timeScale = config?.time_scale;
    $('loop-rate').textContent = fixed(s.loop?.rate_hz, 0);
    $('loop-rate').title = timeScale && timeScale !== 1 ? `wall-clock rate; the simulation runs ×${timeScale}` : '';
    $('loop-overruns').textContent = s.loop?.overruns ?? '—';
    const age = s.tracker_frame_age_s;
    const ageEl = $('tracker-age');
    ageEl.textContent = Number.isFinite(age) ? fixed(age * 1000, 0) : '—';
    ageEl.className = !Number.isFinite(age) ? '' : age > 0.5 ? 'bad' : age > 0.1 ? 'warn' : '';
    // states received in the last 2 s, once the connection is 2 s old (the hello burst is not a rate)
    $('stream-rate').textContent = hello && now - helloAt >= kRateWindowMs ? fixed(stateTimes.length / 2, 0) : '—';
    $('sim-time').textContent = fixed(s.t_s, 1);
    // The trial log's disk: low on space or failing (trials are refused, a running one ended).
    const storage = s.storage;
    const storageBadge = $('storage-badge');
    storageBadge.hidden = !storage || storage.state === 'ok';
    if (!storageBadge.hidden) {
      storageBadge.textContent = storage.state === 'low' ? 'disk low' : 'log not writable';
      storageBadge.title = storage.message ?? '';
    }
  }

  return { countState, configure, tick };
}
