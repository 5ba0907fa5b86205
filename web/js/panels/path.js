// The path card: a moving setpoint as the server takes it (README, "Moving setpoints"), drawn
// dashed on both views while it is edited, sent with its centre (the target when it was drawn) so
// what runs is what was drawn; the active path (state.path) drawn solid while the target follows it.

import { byId as $, el, fixed, fmtPointMm, formMsg } from '../format.js';
import { pathPolyline } from '../path.js';

const kInputs = ['path-kind', 'path-axis', 'path-plane', 'path-size', 'path-period', 'path-phase', 'path-interpolation'];

export function init(store, api, { link, control, views, sendTarget }) {
  const edit = { waypoints: [], center: null };   // the path being drawn
  let activeKey = '';                              // the active path's shape, drawn once per shape
  const kind = () => $('path-kind').value;
  const target = () => store.get('state')?.target_m;

  function fromForm() {
    if (kind() === 'waypoints') {
      if (!edit.waypoints.length) return null;
      return { kind: kind(), points: edit.waypoints.map((w) => [...w]), interpolation: $('path-interpolation').value };
    }
    const center = edit.center || target();
    if (!center) return null;
    const common = { period_s: Number($('path-period').value), phase_rad: Number($('path-phase').value) || 0, center_m: [...center] };
    const size = Number($('path-size').value) / 1000;
    return kind() === 'sine' ? { kind: kind(), axis: $('path-axis').value, amplitude_m: size, ...common }
      : { kind: kind(), plane: $('path-plane').value, radius_m: size, ...common };
  }

  function render() {
    const k = kind();
    for (const node of document.querySelectorAll('[data-path-for]')) node.hidden = !node.dataset.pathFor.split(' ').includes(k);
    $('path-size-name').textContent = k === 'circle' ? 'radius' : 'amplitude';
    $('path-hint').textContent = k === 'waypoints'
      ? `clicks in the views add waypoints (${edit.waypoints.length} so far; the first is the current target)`
      : 'centred on the current target';
    const path = fromForm();
    // Sine and circle are drawn once the form is used (its centre is then fixed).
    const valid = path && (path.kind === 'waypoints' ? path.points.length >= 2
      : edit.center !== null && path.period_s > 0 && Number.isFinite(path.center_m[0]));
    views.setPathPreview(valid ? pathPolyline(path) : null);
  }

  // Clicks in the views add waypoints instead of moving the target while the kind is waypoints.
  const takesClicks = () => kind() === 'waypoints';

  function addWaypoint(point) {
    if (!edit.waypoints.length) {
      const start = target();
      if (!start) return;
      edit.waypoints.push([0, ...start]);
    }
    const step = Number($('path-step').value) > 0 ? Number($('path-step').value) : 1;
    edit.waypoints.push([edit.waypoints.at(-1)[0] + step, ...point]);
    render();
  }

  function renderActive(state) {
    const path = state.path && typeof state.path === 'object' ? state.path : null;
    const { t_s: _t, ...shape } = path || {};
    const key = path ? JSON.stringify(shape) : '';
    if (key !== activeKey) {
      activeKey = key;
      views.setActivePath(path ? pathPolyline(path) : null);
    }
    $('path-now').textContent = path ? `${path.kind} running, t = ${fixed(path.t_s, 1)} s` : 'no path';
  }

  async function run(event) {
    event.preventDefault();
    if (!control.canControl()) {
      formMsg('path-msg', control.leaseState() === 'other' ? `View only: ${store.get('holder')} has control.` : 'Not connected.', 'error');
      return;
    }
    const path = fromForm();
    if (!path) {
      formMsg('path-msg', kind() === 'waypoints' ? 'Click in the views to add waypoints first.' : 'No target to centre the path on yet.', 'error');
      return;
    }
    try {
      const reply = await link.request({ type: 'target', path });
      views.setNearest(null);
      views.setPathPreview(null);
      edit.center = null;
      edit.waypoints = [];
      render();
      formMsg('path-msg', `Path ${reply.result?.path?.kind ?? path.kind} running.`, 'ok');
    } catch (e) {
      if (e.code === 'unreachable' && Array.isArray(e.details?.nearest_m)) {
        views.setNearest(e.details.nearest_m);
        formMsg('path-msg', el('span', { 'data-code': 'unreachable' }, el('b', { text: 'Unreachable: ' }),
          `at t = ${fixed(e.details.t_s, 2)} s the path is at ${fmtPointMm(e.details.position_m)}, outside the workspace; nearest reachable point `,
          el('b', { id: 'path-nearest-text', text: fmtPointMm(e.details.nearest_m) }), ' (marked ◇).'), 'error');
      } else {
        formMsg('path-msg', `Path refused (${e.code}): ${e.message}`, 'error');
      }
    }
  }

  for (const id of kInputs) {
    $(id).addEventListener('input', () => {
      if (id === 'path-kind' || !edit.center) edit.center = target() ? [...target()] : null;
      render();
    });
  }
  $('path-form').addEventListener('focusin', () => {
    if (!edit.center && target()) {
      edit.center = [...target()];
      render();
    }
  });
  $('path-clear').addEventListener('click', () => { edit.waypoints = []; render(); });
  $('path-form').addEventListener('submit', run);
  $('path-hold').addEventListener('click', () => {
    if (target()) sendTarget([...target()]);
  });

  return { edit, render, renderActive, takesClicks, addWaypoint };
}
