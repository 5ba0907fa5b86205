// The target: the tip / target / error readout, the x y z form, clicks and drags in the views
// and the arrow keys (nudge). One target request is in flight at a time; while it is, only the
// newest wanted point waits (a drag sends what the pointer is at now, not every point it crossed).

import { byId as $, el, fixed, fmtMm, fmtPointMm, formMsg } from '../format.js';

const kAxes = ['x', 'y', 'z'];
const kAcceptedFreshMs = 300;      // a nudge starts from the target just accepted, not yet in a state

export function init(store, api, { link, control, views }) {
  let inFlight = false;
  let queued = null;               // the newest point waiting for the request in flight
  let lastAccepted = null;         // { p, at }
  let lastRequested = null;

  const viewOnly = (what) => (control.leaseState() === 'other' ? `View only: ${store.get('holder')} has control${what}` : null);

  function send(point) {
    if (!control.canControl()) {
      formMsg('target-msg', viewOnly('.') ?? 'Not connected.', 'error');
      return;
    }
    if (!point.every(Number.isFinite)) return;
    queued = point;
    lastRequested = point;
    if (inFlight) return;
    (async () => {
      while (queued) {
        const wanted = queued;
        queued = null;
        inFlight = true;
        try {
          const reply = await link.request({ type: 'target', target_m: wanted });
          const accepted = reply.result?.target_m || wanted;
          lastAccepted = { p: accepted, at: performance.now() };
          views.setNearest(null);
          formMsg('target-msg', `Target ${fmtPointMm(accepted)} accepted.`, 'ok');
        } catch (e) {
          lastAccepted = null;
          onRefused(wanted, e);
        } finally {
          inFlight = false;
        }
      }
      views.setPreview(null);
    })();
  }

  function onRefused(wanted, e) {
    if (e.code === 'unreachable' && Array.isArray(e.details?.nearest_m)) {
      const nearest = e.details.nearest_m;
      views.setNearest(nearest);
      const go = el('button', { type: 'button', id: 'go-nearest', text: 'Go to nearest' });
      go.addEventListener('click', () => send(nearest));
      formMsg('target-msg', el('span', { 'data-code': 'unreachable' },
        el('b', { text: 'Unreachable: ' }), `${fmtPointMm(wanted)} is outside the workspace. Nearest reachable point `,
        el('b', { id: 'nearest-text', text: fmtPointMm(nearest) }), ' (marked ◇).', go), 'error');
    } else {
      formMsg('target-msg', `Target refused (${e.code}): ${e.message}`, 'error');
    }
  }

  // A click or drag in a view the page may not steer from.
  function refusedInView() {
    formMsg('target-msg', viewOnly('; the target stays where it is.') ?? 'Not connected: the target cannot be set.', 'error');
  }

  // An arrow key: step along axis by sign × the step box (mm).
  function nudge(axis, sign) {
    let base = null;
    if ((inFlight || queued) && lastRequested) base = [...lastRequested];
    else if (lastAccepted && performance.now() - lastAccepted.at < kAcceptedFreshMs) base = [...lastAccepted.p];
    else if (store.get('state')?.target_m) base = [...store.get('state').target_m];
    const stepMm = Number($('step-mm').value);
    if (!base || !(stepMm > 0)) return;
    base[axis] += (sign * stepMm) / 1000;
    send(base);
  }

  // The form shows the target in force, except while the user types in it (force: anyway).
  function fillInputs(force) {
    const t = store.get('state')?.target_m;
    if (!t) return;
    if (!force && $('target-form').contains(document.activeElement)) return;
    kAxes.forEach((a, i) => { $(`set-${a}`).value = fixed(t[i] * 1000, 2); });
  }

  function tick(s) {
    kAxes.forEach((a, i) => {
      $(`tip-${a}`).textContent = fmtMm(s.tip_m?.[i]);
      $(`target-${a}`).textContent = fmtMm(s.target_m?.[i]);
    });
    if (Array.isArray(s.tip_m) && Array.isArray(s.target_m)) {
      const e = s.tip_m.map((v, i) => v - s.target_m[i]);
      const norm = Math.hypot(...e);
      $('err-readout').textContent = `|e| ${fmtMm(norm, 2)}   (${e.map((v) => fmtMm(v, 2)).join(', ')})`;
      $('err-readout').dataset.errorM = String(norm);
    }
    fillInputs(false);
  }

  $('target-form').addEventListener('submit', (event) => {
    event.preventDefault();
    send(kAxes.map((a) => Number($(`set-${a}`).value) / 1000));
    document.activeElement?.blur();
  });

  return { send, refusedInView, nudge, fillInputs, tick };
}
