// The event log: what this page did and what the server's events say, newest first.

import { byId as $, clockTime, el, fixed, sig } from '../format.js';

const kMaxEvents = 60;

export function init(store) {
  function log(text, kind = '') {
    const list = $('events');
    list.prepend(el('li', { class: kind }, el('time', { text: clockTime() }), text));
    while (list.children.length > kMaxEvents) list.lastChild.remove();
  }

  // The line of a server event (SPEC §5).
  function onServerEvent(e) {
    switch (e.event) {
      case 'trial':
        if (e.status === 'running') log(`trial #${e.trial_id}${e.name ? ` “${e.name}”` : ''} started`);
        else log(`trial #${e.trial_id} ${e.status}: ${e.samples} samples, ${e.dropped_samples} dropped${e.reason ? ` (${e.reason})` : ''}`, e.status === 'completed' || e.status === 'stopped' ? '' : 'bad');
        break;
      case 'estimator':
        log(`estimator → ${e.estimator}${e.rbfnn ? `, RBFNN set “${e.rbfnn}”` : ''}${typeof e.anti_windup === 'boolean' ? `, anti-windup ${e.anti_windup ? 'on' : 'off'}` : ''}${typeof e.shaping === 'boolean' ? `, shaping ${e.shaping ? 'on' : 'off'}` : ''}`);
        break;
      case 'safety':
        log(`safety ${e.state === 'hold' ? 'HOLD' : e.state}: ${e.message ?? ''}`, e.state === 'hold' ? 'warn' : '');
        break;
      case 'gains': {
        const names = store.get('config')?.gain_names ?? Object.keys(e.gains ?? {});
        log(`gains ${names.map((k) => `${k} ${sig(e.gains?.[k])}`).join(', ')}${e.forced ? ' (forced)' : ''}`, e.forced ? 'warn' : '');
        break;
      }
      case 'estop':
        log(e.reset ? 'e-stop reset' : `E-STOP at t = ${fixed(e.t_s, 2)} s`, e.reset ? '' : 'bad');
        break;
      case 'fault':
        log(`FAULT ${e.code ?? ''} at t = ${fixed(e.t_s, 2)} s`, 'bad');
        break;
      case 'storage':
        log(`trial log: ${e.message ?? e.state}`, e.state === 'ok' ? '' : 'bad');
        break;
      case 'tune':
        if (e.status !== 'running') log(`tune ${e.status}${e.error ? `: ${e.error}` : ''}`, e.status === 'failed' ? 'bad' : '');
        break;
      case 'plan_step':
        log(`plan step ${e.index} at t = ${fixed(e.t_s, 2)} s: ${Object.keys(e.step ?? {}).filter((k) => k !== 't_s').join(', ')}`);
        break;
      default:
        log(`${e.event ?? 'event'}`);
    }
  }

  return { log, onServerEvent };
}
