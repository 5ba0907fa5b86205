// Moving setpoints on the dashboard: the path JSON the server takes (README, "Moving setpoints")
// evaluated as control/path.cpp evaluates it, so a path is drawn on the views before it is sent
// and the active one (state.path) while it runs.

const kAxes = { x: 0, y: 1, z: 2 };

// Fraction of a segment covered at fraction of time s (linear, or minimum-jerk 10s³−15s⁴+6s⁵).
function blend(interpolation, s) {
  return interpolation === 'min-jerk' ? s * s * s * (10 - 15 * s + 6 * s * s) : s;
}

// The path's point at time t (s from its start), [x, y, z] m.
export function pathAt(path, t) {
  if (path.kind === 'sine') {
    const p = [...path.center_m];
    p[kAxes[path.axis]] += path.amplitude_m * Math.sin((2 * Math.PI * t) / path.period_s + (path.phase_rad || 0));
    return p;
  }
  if (path.kind === 'circle') {
    const a = (2 * Math.PI * t) / path.period_s + (path.phase_rad || 0);
    const p = [...path.center_m];
    p[kAxes[path.plane[0]]] += path.radius_m * Math.cos(a);
    p[kAxes[path.plane[1]]] += path.radius_m * Math.sin(a);
    return p;
  }
  const pts = path.points;  // [[t_s, x, y, z], ...]
  if (!pts.length) return null;
  if (t <= pts[0][0]) return pts[0].slice(1);
  const last = pts[pts.length - 1];
  if (t >= last[0]) return last.slice(1);
  let i = 1;
  while (pts[i][0] <= t) ++i;
  const [t0, ...a] = pts[i - 1];
  const [t1, ...b] = pts[i];
  const f = blend(path.interpolation, (t - t0) / (t1 - t0));
  return a.map((v, k) => v + f * (b[k] - v));
}

// One period (sine, circle) or the whole path (waypoints), as points to draw.
export function pathPolyline(path, count = 240) {
  const end = path.kind === 'waypoints' ? (path.points.at(-1)?.[0] ?? 0) : path.period_s;
  const out = [];
  for (let i = 0; i <= count; ++i) out.push(pathAt(path, (end * i) / count));
  return out.filter(Boolean);
}
