// The dashboard's state store (web/js/store.js) on its own, in Node (no browser): state changes
// only through update(), which tells the subscribers of the keys it changed, in order; what get()
// hands out is frozen, so no module can change the page's state behind the store's back.

import { test } from 'node:test';
import assert from 'node:assert/strict';

import { Store } from '../../web/js/store.js';

test('update() changes the state and tells every subscriber what changed', () => {
  const store = new Store({ hello: false, holder: undefined });
  const seen = [];
  store.subscribe((state, previous, changed) => seen.push({ state, previous, changed }));
  assert.equal(store.update({ hello: true, holder: null }), true);
  assert.equal(store.get('hello'), true);
  assert.equal(store.get().holder, null);
  assert.equal(seen.length, 1);
  assert.deepEqual(seen[0].changed, ['hello', 'holder']);
  assert.equal(seen[0].previous.hello, false);
  assert.equal(seen[0].state, store.get());
});

test('an update that changes nothing tells no one', () => {
  const store = new Store({ page: 'live' });
  let calls = 0;
  store.subscribe(() => { calls += 1; });
  assert.equal(store.update({ page: 'live' }), false);
  assert.equal(calls, 0);
});

test('a subscriber of some keys hears only of those', () => {
  const store = new Store({ state: null, holder: undefined, page: 'live' });
  const heard = [];
  store.subscribe(['holder'], (s) => heard.push(s.holder));
  store.update({ page: 'trials' });
  store.update({ state: { t_s: 1 } });
  store.update({ holder: 'client-1', page: 'live' });
  assert.deepEqual(heard, ['client-1']);
});

test('unsubscribe stops the notifications', () => {
  const store = new Store({ n: 0 });
  let calls = 0;
  const unsubscribe = store.subscribe(() => { calls += 1; });
  store.update({ n: 1 });
  unsubscribe();
  store.update({ n: 2 });
  assert.equal(calls, 1);
});

test('an update made by a subscriber is told to everyone after the one it reacts to', () => {
  const store = new Store({ hello: false, holder: undefined });
  const order = [];
  store.subscribe(['hello'], (s) => {
    order.push(`a:hello=${s.hello}`);
    if (s.hello) store.update({ holder: null });
  });
  store.subscribe((s, previous, changed) => order.push(`b:${changed.join(',')}`));
  store.update({ hello: true });
  assert.deepEqual(order, ['a:hello=true', 'b:hello', 'b:holder']);
  assert.equal(store.get('holder'), null);
});

test('the snapshot is frozen all the way down: direct mutation is impossible', () => {
  const store = new Store({ state: null, config: null });
  const state = { type: 'state', t_s: 1, tip_m: [0.01, 0.02, 0.03], loop: { rate_hz: 1000 } };
  store.update({ state, config: { gains: { kp: 1 } } });
  const snapshot = store.get();
  // ES modules are strict: writing into a frozen object throws instead of failing in silence
  assert.throws(() => { snapshot.state = null; }, TypeError);
  assert.throws(() => { snapshot.extra = 1; }, TypeError);
  assert.throws(() => { snapshot.state.t_s = 2; }, TypeError);
  assert.throws(() => { snapshot.state.tip_m[0] = 0; }, TypeError);
  assert.throws(() => { snapshot.state.tip_m.push(0); }, TypeError);
  assert.throws(() => { snapshot.state.loop.rate_hz = 0; }, TypeError);
  assert.throws(() => { snapshot.config.gains.kp = 2; }, TypeError);
  assert.throws(() => { delete snapshot.config; }, TypeError);
  assert.equal(store.get('state').t_s, 1);
  assert.equal(store.get('config').gains.kp, 1);
});

test('an old snapshot stays as it was after an update', () => {
  const store = new Store({ holder: null });
  const before = store.get();
  store.update({ holder: 'client-2' });
  assert.equal(before.holder, null);
  assert.equal(store.get().holder, 'client-2');
  assert.notEqual(before, store.get());
});

test('the initial state is frozen too, and the store keeps its own copy of it', () => {
  const initial = { trialNames: {} };
  const store = new Store(initial);
  initial.extra = 1;
  assert.equal(store.get('extra'), undefined);
  assert.throws(() => { store.get('trialNames')[3] = 'x'; }, TypeError);
});
