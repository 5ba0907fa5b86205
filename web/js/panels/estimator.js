// The estimator card: the estimator buttons, the RBFNN set, the anti-windup and shaping switches,
// and what each estimator is with the parameters in force. The estimator goes with the RBFNN set
// of the selector (a new set starts a fresh network; the same one keeps what it learnt), and a
// new set with the estimator in use.

import { byId as $, el, sig } from '../format.js';

const kSwitches = ['anti-windup', 'shaping'];

export function init(store, api, { link, log }) {
  const pending = new Set();       // a switch of ours on its way to the loop (the box's id)
  const current = () => store.get('state')?.estimator || store.get('config')?.estimator || 'integral';

  function renderParams() {
    const c = store.get('config');
    if (!c) return;
    const r = c.rbfnn || {};
    const j = c.rbfnn_joint || {};
    const active = store.get('state')?.estimator || c.estimator;
    $('estimator-params').replaceChildren(
      el('div', { class: active === 'integral' ? 'on' : '' }, el('b', { text: 'integral (12)' }),
        `kI ${sig(c.gains?.ki)} · ${c.mapping} mapping · regulates ${(c.regulated || []).join(', ')}`),
      el('div', { class: active === 'rbfnn' ? 'on' : '' }, el('b', { text: `RBFNN “${r.set}”` }),
        `${r.neurons} neurons, width ${sig(r.width, 3)}${r.normalise ? ', normalised inputs' : ''}; first fit after ${r.first_batch} pairs, refit every ${r.batch}, window ${r.window}`),
      el('div', { class: active === 'rbfnn-residual' ? 'on' : '' }, el('b', { text: 'RBFNN + (12)' }),
        `θ̂ = W Φ(x*) + ∫ kI e: the “${r.set}” networks as feedforward, (12) on what error remains`),
      el('div', { class: active === 'rbfnn-joint' ? 'on' : '' }, el('b', { text: 'joint RBFNN + (12)' }),
        `one network (${(c.regulated || []).join(', ')}) → every joint variable: ${j.grid}^${(c.regulated || []).length} centres, ${j.neurons} neurons, width ${sig(j.width, 3)}; plus (12)`));
    if (r.set) $('rbfnn-set').value = r.set;
  }

  async function send(estimator, what) {
    try {
      await link.request({ type: 'estimator', estimator, rbfnn: $('rbfnn-set').value, anti_windup: $('anti-windup').checked, shaping: $('shaping').checked });
    } catch (e) {
      log(`${what} refused: ${e.message}`, 'bad');
      renderParams();  // the selector back on the set in force
    }
  }

  function tick(s) {
    const est = s.estimator;
    for (const b of document.querySelectorAll('[data-estimator]')) b.classList.toggle('active', b.dataset.estimator === est);
    const set = store.get('config')?.rbfnn?.set;
    $('estimator-now').textContent = est ? `active: ${est}${est.startsWith('rbfnn') && set ? ` (“${set}” set)` : ''}${s.anti_windup === false ? ', no anti-windup' : ''}${s.shaping ? ', shaped reference' : ''}` : '';
    // The loop's settings, except while a change of ours is on its way (no flicker back).
    for (const [id, on] of [['anti-windup', s.anti_windup], ['shaping', s.shaping]])
      if (typeof on === 'boolean' && !pending.has(id)) $(id).checked = on;
  }

  for (const button of document.querySelectorAll('[data-estimator]')) {
    button.addEventListener('click', () => send(button.dataset.estimator, 'estimator'));
  }
  $('rbfnn-set').addEventListener('change', () => send(current(), 'RBFNN set'));
  for (const id of kSwitches) {
    $(id).addEventListener('change', async () => {
      pending.add(id);
      try {
        await send(current(), id);
      } finally {
        pending.delete(id);
      }
    });
  }
  store.subscribe(['state'], (s, previous) => {
    if (s.state?.estimator !== previous.state?.estimator) renderParams();
  });

  return { renderParams, tick };
}
