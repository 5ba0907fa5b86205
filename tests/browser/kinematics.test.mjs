// The backbone the dashboard draws (web/js/kinematics.js) against values derived by hand from
// the model of control/kinematics.hpp: n equal links sharing theta, bending in plane phi.

import { test } from 'node:test';
import assert from 'node:assert/strict';

import { backbone, bendRotation, drawnBackbone } from '../../web/js/kinematics.js';

const L = 0.02;
const close = (actual, expected, tol = 1e-12, what = '') => {
  for (let i = 0; i < 3; ++i) assert.ok(Math.abs(actual[i] - expected[i]) <= tol, `${what} [${i}]: ${actual} vs ${expected}`);
};

// theta = pi/2, n = 3: links at 30, 60, 90 degrees from +y.
const a = (L / 3) * (0.5 + Math.sqrt(3) / 2 + 1);    // 0.0157735 m across
const b = (L / 3) * (Math.sqrt(3) / 2 + 0.5 + 0);    // 0.0091068 m along y

test('an unbent FMA points along +y, its joints evenly spaced', () => {
  const [points] = backbone([{ theta_rad: 0, phi_rad: 0.7 }], L, 4);
  assert.equal(points.length, 5);
  points.forEach((p, i) => close(p, [0, (i * L) / 4, 0], 1e-15, `joint ${i}`));
});

test('a quarter bend in plane phi = 0 goes towards +x', () => {
  const [points] = backbone([{ theta_rad: Math.PI / 2, phi_rad: 0 }], L, 3);
  close(points[1], [(L / 3) * 0.5, (L / 3) * (Math.sqrt(3) / 2), 0], 1e-15, 'first joint');
  close(points[3], [a, b, 0], 1e-15, 'tip');
});

test('phi = pi/2 bends towards +z, phi = pi towards -x', () => {
  close(backbone([{ theta_rad: Math.PI / 2, phi_rad: Math.PI / 2 }], L, 3)[0][3], [0, b, a], 1e-15, 'phi pi/2');
  close(backbone([{ theta_rad: Math.PI / 2, phi_rad: Math.PI }], L, 3)[0][3], [-a, b, 0], 1e-15, 'phi pi');
});

test('every link keeps its length whatever the bend', () => {
  const fmas = backbone([{ theta_rad: 1.1, phi_rad: -0.8 }, { theta_rad: 0.7, phi_rad: 2.4 }], L, 3);
  for (const points of fmas) {
    let length = 0;
    for (let i = 1; i < points.length; ++i) length += Math.hypot(...points[i].map((v, k) => v - points[i - 1][k]));
    assert.ok(Math.abs(length - L) < 1e-15, `length ${length}`);
  }
});

test('the bend rotation turns the FMA axis (+y) by theta towards d(phi)', () => {
  const r = bendRotation(0.4, 0.9);
  const axis = [r[0][1], r[1][1], r[2][1]];
  close(axis, [Math.sin(0.4) * Math.cos(0.9), Math.cos(0.4), Math.sin(0.4) * Math.sin(0.9)], 1e-15, 'R e_y');
});

test('the second FMA starts at the first tip, in its tip frame: an S bend ends parallel to +y', () => {
  const fmas = backbone([{ theta_rad: Math.PI / 2, phi_rad: 0 }, { theta_rad: Math.PI / 2, phi_rad: Math.PI }], L, 3);
  close(fmas[1][0], [a, b, 0], 1e-15, 'base of FMA 2');
  // FMA 2 bends back by pi/2 in the rotated frame: its tip is (a + b, b + a, 0)
  close(fmas[1][3], [a + b, a + b, 0], 1e-15, 'tip of FMA 2');
  const last = fmas[1][3].map((v, k) => v - fmas[1][2][k]);
  close(last.map((v) => v / Math.hypot(...last)), [0, 1, 0], 1e-12, 'last link along +y');
});

test('draws a straight line when the angles do not explain the measured tip', () => {
  const state = { segments: [{ theta_rad: 0, phi_rad: 0 }], tip_m: [0.015, 0.01, 0] };
  const shape = drawnBackbone(state, L, 3);
  assert.equal(shape.consistent, false);
  assert.deepEqual(shape.fmas, [[[0, 0, 0], [0.015, 0.01, 0]]]);
  const ok = drawnBackbone({ segments: [{ theta_rad: Math.PI / 2, phi_rad: 0 }], tip_m: [a + 0.001, b, 0] }, L, 3);
  assert.equal(ok.consistent, true);
  assert.equal(ok.fmas[0].length, 4);
});
