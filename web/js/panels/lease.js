// The control lease (SPEC §5, README "Server"): who may steer from this page, the lease box in
// the top bar, and everything the lease enables or disables (the forms, clicks in the views, the
// Trials page's Delete). HTTP requests that need control are refused with 409 lease_held while a
// WebSocket client holds the lease, unless they name it: every lease the server grants comes with
// a key, which api sends as X-Softarm-Lease while this page holds it.

import { byId as $, fixed } from '../format.js';

const kPingPeriodMs = 1500;        // the lease ends after lease.timeout_s without a message from its holder

// 'offline' (no connection, no hello yet, holder unknown), 'free', 'mine' or 'other'.
export function leaseOf(snapshot, linkOpen) {
  if (!linkOpen || !snapshot.hello || snapshot.holder === undefined) return 'offline';
  if (snapshot.holder === null) return 'free';
  return snapshot.holder === snapshot.client ? 'mine' : 'other';
}

export const kLeaseKeys = ['hello', 'holder', 'client', 'authProblem', 'hadLease', 'leaseTimeoutS'];

export function init(store, api, { link, views, trials, log }) {
  const leaseState = () => leaseOf(store.get(), link.isOpen());
  const canControl = () => ['mine', 'free'].includes(leaseState());

  function setHolder(holder) {
    const before = leaseState();
    if (holder !== store.get('client')) api.leaseKey = '';
    store.update({ holder });
    const after = leaseState();
    if (before !== after) {
      if (after === 'mine') log('you have control');
      else if (after === 'other') log(`${holder} has control`, 'warn');
      else if (after === 'free' && before !== 'offline') log('control released');
    }
  }

  async function toggle() {
    const lease = leaseState();
    try {
      if (lease === 'mine') {
        await link.request({ type: 'release' });
        setHolder(null);
      } else if (lease === 'free') {
        const reply = await link.request({ type: 'acquire' });
        if (reply.granted && reply.key) api.leaseKey = reply.key;
        setHolder(reply.holder ?? null);
        if (!reply.granted) log(`control refused: ${reply.holder} has it`, 'warn');
        store.update({ hadLease: false });
      }
    } catch (e) {
      log(`lease: ${e.message}`, 'bad');
    }
  }

  function render() {
    const s = store.get();
    const lease = leaseState();
    const text = $('lease-text');
    const button = $('lease-btn');
    text.className = `lease-text ${lease}`;
    if (lease === 'mine') {
      text.textContent = `you have control (${s.client})`;
      button.textContent = 'Release control';
      button.disabled = false;
    } else if (lease === 'free') {
      text.textContent = 'control: free — nobody holds it';
      button.textContent = 'Take control';
      button.disabled = false;
    } else if (lease === 'other') {
      text.textContent = `view only — ${s.holder} has control`;
      button.textContent = 'Take control';
      button.disabled = true;
      button.title = `${s.holder} holds the lease; it ends when they release it or close their page`;
    } else {
      text.textContent = 'control: — (not connected)';
      button.textContent = 'Take control';
      button.disabled = true;
    }
    if (lease !== 'other') button.title = lease === 'mine' ? 'Let someone else control' : 'Lock control to this page (others become view-only)';

    const allowed = canControl();
    for (const fs of document.querySelectorAll('fieldset[data-control]')) fs.disabled = !allowed;
    views.setReadonly(!allowed);
    const reason = $('control-reason');
    if (lease === 'other') {
      reason.hidden = false;
      reason.className = 'reason';
      reason.textContent = `View only: ${s.holder} holds the control lease, so targets, estimator, trials, gains and disturbances are disabled here. ` +
        `The lease ends when they release it, close their page, or stay silent for ${fixed(s.leaseTimeoutS, 0)} s. E-STOP still works.`;
    } else if (lease === 'offline') {
      reason.hidden = false;
      reason.className = 'reason bad';
      reason.textContent = s.authProblem ? 'No access: the server refused the token. Controls are disabled.' : 'Not connected to the server: controls are disabled until it is back.';
    } else if (s.hadLease) {
      reason.hidden = false;
      reason.className = 'reason';
      reason.textContent = 'The connection dropped and the server ended your control lease; the arm holds its last target. Take control again to continue.';
    } else {
      reason.hidden = true;
    }
    $('trial-delete').disabled = !allowed || trials.selected === null ||
      trials.trials.find((t) => t.id === trials.selected)?.status === 'running';
  }

  $('lease-btn').addEventListener('click', toggle);
  setInterval(() => {
    if (leaseState() === 'mine') link.post({ type: 'ping' });
  }, kPingPeriodMs);
  store.subscribe(kLeaseKeys, render);

  return { leaseState, canControl, setHolder, render };
}
