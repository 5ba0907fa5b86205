// Backbone of the controller's model (control/kinematics.cpp): each FMA is n equal rigid links
// whose joints share its tip rotation theta equally (constant curvature), bending in the plane
// phi of its own base frame; FMA j+1 starts at FMA j's tip, in its tip frame. Base frame: the
// unbent arm points along +y, +z is up. Pure functions, no DOM: the browser tests import them.

// Rotation by theta about a(phi) = (sin phi, 0, -cos phi), the bend of one FMA (Rodrigues),
// as a row-major 3x3 array.
export function bendRotation(theta, phi) {
  const c = Math.cos(theta);
  const s = Math.sin(theta);
  const ax = Math.sin(phi);
  const az = -Math.cos(phi);
  const v = 1 - c;
  return [
    [c + v * ax * ax, -s * az, v * ax * az],
    [s * az, c, -s * ax],
    [v * ax * az, s * ax, c + v * az * az],
  ];
}

function mulMat(a, b) {
  const out = [[0, 0, 0], [0, 0, 0], [0, 0, 0]];
  for (let i = 0; i < 3; ++i)
    for (let j = 0; j < 3; ++j) out[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
  return out;
}

function mulVec(m, v) {
  return [
    m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
    m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
    m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
  ];
}

const identity = () => [[1, 0, 0], [0, 1, 0], [0, 0, 1]];

// Joint points of every FMA: [[base, p1, ..., tip] per FMA] in metres, base frame.
// segments: [{theta_rad, phi_rad}, ...]; lengthM: one FMA's length; links: n of the model.
export function backbone(segments, lengthM, links) {
  const n = Math.max(1, Math.round(links) || 1);
  const linkM = lengthM / n;
  let base = [0, 0, 0];
  let rotation = identity();
  const out = [];
  for (const segment of segments) {
    const theta = Number(segment.theta_rad) || 0;
    const phi = Number(segment.phi_rad) || 0;
    const points = [base];
    let local = [0, 0, 0];
    for (let i = 1; i <= n; ++i) {
      // Link i points along cos(i theta/n) e_y + sin(i theta/n) d(phi), d = (cos phi, 0, sin phi).
      const q = (i * theta) / n;
      local = [
        local[0] + linkM * Math.sin(q) * Math.cos(phi),
        local[1] + linkM * Math.cos(q),
        local[2] + linkM * Math.sin(q) * Math.sin(phi),
      ];
      const world = mulVec(rotation, local);
      points.push([base[0] + world[0], base[1] + world[1], base[2] + world[2]]);
    }
    out.push(points);
    base = points[points.length - 1];
    rotation = mulMat(rotation, bendRotation(theta, phi));
  }
  return out;
}

function distance(a, b) {
  return Math.hypot(a[0] - b[0], a[1] - b[1], a[2] - b[2]);
}

// The backbone to draw for a state: the model's links, or straight lines base -> tip when the
// model's tip is further than tolerance from the measured one (then the joint angles and the
// drawing would disagree with what the tracker sees, and the plain line is the honest picture).
export function drawnBackbone(state, lengthM, links, toleranceFraction = 0.25) {
  const segments = Array.isArray(state.segments) ? state.segments : [];
  const tip = state.tip_m;
  if (segments.length === 0 || !Array.isArray(tip)) return { fmas: [], consistent: false };
  const fmas = backbone(segments, lengthM, links);
  const modelTip = fmas[fmas.length - 1].at(-1);
  const consistent = distance(modelTip, tip) <= toleranceFraction * lengthM * segments.length;
  return { fmas: consistent ? fmas : [[[0, 0, 0], tip]], consistent };
}
