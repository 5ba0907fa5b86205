// The plan card (README "Trial plans"): a plan loaded from a file, edited as JSON, saved, run as a
// trial. The server checks it completely; its problems (step, field, message) are listed under
// the text.

import { byId as $, el, formMsg } from '../format.js';

export function init(store, api, { named }) {
  function showProblems(problems) {
    $('plan-problems').replaceChildren(...problems.map((p) => el('li', {
      text: `${p.step === null || p.step === undefined ? 'plan' : `step ${p.step}`}${p.field ? ` · ${p.field}` : ''}: ${p.message}`,
    })));
  }

  // The text as JSON, or null with the parse error shown as the one problem.
  function fromText() {
    const text = $('plan-text').value.trim();
    if (!text) {
      showProblems([{ step: null, field: '', message: 'no plan: load a file or type one' }]);
      return null;
    }
    try {
      const plan = JSON.parse(text);
      showProblems([]);
      return plan;
    } catch (e) {
      showProblems([{ step: null, field: '', message: `not JSON: ${e.message}` }]);
      return null;
    }
  }

  // A plan_step event of the running plan.
  function onStep(e) {
    $('plan-status').textContent = `trial #${e.trial_id}: step ${e.index} applied`;
  }

  $('plan-text').addEventListener('input', () => fromText());
  $('plan-file').addEventListener('change', async () => {
    const file = $('plan-file').files?.[0];
    if (!file) return;
    $('plan-text').value = await file.text();
    if (!$('plan-name').value) $('plan-name').value = file.name.replace(/\.json$/i, '');
    if (fromText()) formMsg('plan-msg', `Loaded ${file.name}.`, 'ok');
  });
  $('plan-save').addEventListener('click', () => {
    const blob = new Blob([$('plan-text').value], { type: 'application/json' });
    const link = el('a', { href: URL.createObjectURL(blob), download: `${$('plan-name').value.trim() || 'plan'}.json` });
    document.body.append(link);
    link.click();
    link.remove();
    setTimeout(() => URL.revokeObjectURL(link.href), 1000);
  });
  $('plan-run').addEventListener('click', async () => {
    const plan = fromText();
    if (!plan) return;
    const name = $('plan-name').value.trim() || 'plan';
    try {
      const reply = await api.post('/api/trials', { name, plan });
      named(reply.id, name);
      formMsg('plan-msg', `Trial #${reply.id} runs the plan (${plan.steps?.length ?? 0} steps, ${plan.duration_s} s).`, 'ok');
    } catch (e) {
      if (Array.isArray(e.details?.problems)) showProblems(e.details.problems);
      formMsg('plan-msg', `Not started (${e.code}): ${e.details?.problems ? `${e.details.problems.length} problem(s), listed above` : e.message}`, 'error');
    }
  });

  return { onStep };
}
