// /foxglove against an independent implementation of foxglove.websocket.v1: @foxglove/ws-protocol's
// FoxgloveClient (over the `ws` package) on a real `softarm serve`. It receives serverInfo and the
// advertisements, decodes state, tip, scene and events and checks each against the schema the
// server advertised and, for the foxglove.* ones, against @foxglove/schemas' own JSON schema (ajv);
// sets a gain and reads it back from /api/config; publishes a target and watches the tip reach it;
// and is refused (lease_held) while a /ws client holds the lease.

import { describe, it, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { createRequire } from 'node:module';
import { once } from 'node:events';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import WebSocket from 'ws';
import { requireEnv, newToken, startServer, stopServer, apiClient, until, dist } from './support.mjs';

const require = createRequire(import.meta.url);
// CommonJS packages
const { FoxgloveClient } = require('@foxglove/ws-protocol');
const Ajv = require('ajv').default;
const foxgloveSchemas = require('@foxglove/schemas/jsonschema');

const decoder = new TextDecoder();
const ajv = new Ajv({ strict: false, allErrors: true });

function validator(schema, label) {
  const validate = ajv.compile(typeof schema === 'string' ? JSON.parse(schema) : schema);
  return (value) => {
    assert.ok(validate(value), `${label}: ${ajv.errorsText(validate.errors)}\n${JSON.stringify(value).slice(0, 400)}`);
  };
}

// A FoxgloveClient that records what it is told.
async function connect(port, token, query = '') {
  const ws = new WebSocket(`ws://127.0.0.1:${port}/foxglove?token=${token}${query}`, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
  const client = new FoxgloveClient({ ws });
  const seen = { serverInfo: null, channels: [], status: [], parameterValues: [], messages: [], times: [] };
  client.on('serverInfo', (info) => { seen.serverInfo = info; });
  client.on('advertise', (channels) => { seen.channels.push(...channels); });
  client.on('status', (s) => { seen.status.push(s); });
  client.on('parameterValues', (p) => { seen.parameterValues.push(p); });
  client.on('message', (m) => {
    seen.messages.push({ subscriptionId: m.subscriptionId, timestamp: m.timestamp, json: JSON.parse(decoder.decode(m.data)) });
  });
  client.on('time', (t) => { seen.times.push(t.timestamp); });
  client.on('error', () => {});
  await once(ws, 'open');
  assert.equal(ws.protocol, 'foxglove.websocket.v1');
  return { ws, client, seen };
}

const channel = (seen, topic) => seen.channels.find((c) => c.topic === topic);
const messagesOf = (seen, sub) => seen.messages.filter((m) => m.subscriptionId === sub);

describe('Foxglove WebSocket (/foxglove) with @foxglove/ws-protocol', () => {
  let server;
  let api;
  let token;
  let dir;

  before(async () => {
    requireEnv();
    dir = fs.mkdtempSync(path.join(os.tmpdir(), 'softarm-foxglove-'));
    token = newToken();
    server = await startServer({ token, db: path.join(dir, 'foxglove.db') });
    api = apiClient(server.base, token);
  });

  after(async () => {
    await stopServer(server);
    if (dir) fs.rmSync(dir, { recursive: true, force: true });
  });

  it('sends serverInfo and advertises the five channels', async () => {
    const { client, seen } = await connect(server.port, token);
    await until('serverInfo and advertise', () => seen.serverInfo && seen.channels.length >= 5);
    const info = seen.serverInfo;
    assert.match(info.name, /^softarm \S+ \(fma-2\)$/);
    for (const c of ['clientPublish', 'parameters', 'parametersSubscribe', 'time']) assert.ok(info.capabilities.includes(c), c);
    assert.deepEqual(info.supportedEncodings, ['json']);
    assert.equal(info.metadata.preset, 'fma-2');
    assert.equal(info.metadata.plant, 'sim');
    assert.ok(info.sessionId);
    assert.deepEqual(seen.channels.map((c) => c.topic),
      ['/softarm/state', '/softarm/tip', '/softarm/target', '/softarm/scene', '/softarm/events']);
    assert.deepEqual(seen.channels.map((c) => c.schemaName),
      ['softarm.State', 'foxglove.PoseInFrame', 'foxglove.PoseInFrame', 'foxglove.SceneUpdate', 'foxglove.Log']);
    for (const c of seen.channels) {
      assert.equal(c.encoding, 'json');
      assert.equal(c.schemaEncoding, 'jsonschema');
      JSON.parse(c.schema);
    }
    // time messages: the plant time, going forward
    await until('time messages', () => seen.times.length >= 5);
    assert.ok(seen.times.at(-1) > seen.times[0]);
    client.close();
  });

  it('streams state, tip, scene and events that match their schemas', async () => {
    const { client, seen } = await connect(server.port, token);
    await until('advertise', () => seen.channels.length >= 5);
    const subs = {};
    for (const topic of ['/softarm/state', '/softarm/tip', '/softarm/scene', '/softarm/events']) subs[topic] = client.subscribe(channel(seen, topic).id);
    const checks = {
      state: validator(channel(seen, '/softarm/state').schema, 'state (advertised schema)'),
      tip: validator(channel(seen, '/softarm/tip').schema, 'tip (advertised schema)'),
      tipFoxglove: validator(foxgloveSchemas.PoseInFrame, 'tip (@foxglove/schemas PoseInFrame)'),
      scene: validator(channel(seen, '/softarm/scene').schema, 'scene (advertised schema)'),
      sceneFoxglove: validator(foxgloveSchemas.SceneUpdate, 'scene (@foxglove/schemas SceneUpdate)'),
      log: validator(channel(seen, '/softarm/events').schema, 'events (advertised schema)'),
      logFoxglove: validator(foxgloveSchemas.Log, 'events (@foxglove/schemas Log)'),
    };
    const t0 = Date.now();
    await until('50 state messages', () => messagesOf(seen, subs['/softarm/state']).length >= 50, { timeoutMs: 10000 });
    const rate = messagesOf(seen, subs['/softarm/state']).length / ((Date.now() - t0) / 1000);
    console.log(`state messages: ${rate.toFixed(1)} per second`);
    assert.ok(rate > 30, `state at ${rate.toFixed(1)} Hz`);

    const states = messagesOf(seen, subs['/softarm/state']);
    for (const m of states.slice(0, 20)) {
      checks.state(m.json);
      assert.equal(m.json.type, undefined, 'the channel carries the state\'s fields, not its "type"');
      assert.ok(Math.abs(Number(m.timestamp) - m.json.t_s * 1e9) < 2, `stamp ${m.timestamp} for t_s ${m.json.t_s}`);
    }
    for (let i = 1; i < states.length; ++i) assert.ok(states[i].timestamp > states[i - 1].timestamp, 'stamps increase');
    for (const m of messagesOf(seen, subs['/softarm/tip']).slice(0, 20)) {
      checks.tip(m.json);
      checks.tipFoxglove(m.json);
      assert.equal(m.json.frame_id, 'base');
    }
    // the scene: the workspace once (on subscribe), then the arm every tick
    const scenes = messagesOf(seen, subs['/softarm/scene']);
    const ids = scenes.map((m) => m.json.entities[0].id);
    assert.equal(ids.filter((id) => id === 'workspace').length, 1, `scene entities: ${ids.slice(0, 5)}`);
    assert.ok(ids.filter((id) => id === 'arm').length > 20);
    for (const m of scenes.slice(0, 20)) {
      checks.scene(m.json);
      checks.sceneFoxglove(m.json);
    }
    const arm = scenes.find((m) => m.json.entities[0].id === 'arm').json.entities[0];
    assert.equal(arm.lines.length, 2, 'fma-2: two backbones');
    assert.equal(arm.spheres.length, 2, 'the tip and the target');

    // an event: a gain change is logged on /softarm/events
    const config = await api.get('/api/config');
    const r = await api.call('PUT', '/api/gains', { kp: config.gains.kp });
    assert.equal(r.status, 200, r.text);
    const log = await until('a gains event', () => messagesOf(seen, subs['/softarm/events']).find((m) => m.json.message.startsWith('gains')));
    checks.log(log.json);
    checks.logFoxglove(log.json);
    client.close();
  });

  it('sets a gain parameter through the same checks as PUT /api/gains', async () => {
    const { client, seen } = await connect(server.port, token);
    await until('advertise', () => seen.channels.length >= 5);
    client.getParameters([], 'all');
    const all = await until('parameterValues', () => seen.parameterValues.find((p) => p.id === 'all'));
    assert.deepEqual(all.parameters.map((p) => p.name),
      ['gains.kp', 'gains.km', 'gains.kv', 'gains.alpha', 'gains.ki', 'estimator', 'rbfnn', 'anti_windup', 'shaping']);
    const config = await api.get('/api/config');
    const kp = all.parameters.find((p) => p.name === 'gains.kp').value;
    assert.equal(kp, config.gains.kp);
    client.subscribeParameterUpdates(['gains.kp']);

    // a stable change (the dry run says so), seen in /api/config and as an update
    let next = kp * 1.05;
    const dry = await api.get(`/api/stability?kp=${next}`);
    if (!dry.ok) next = kp;
    client.setParameters([{ name: 'gains.kp', value: next }], 'set-kp');
    const answer = await until('the set\'s answer', () => seen.parameterValues.find((p) => p.id === 'set-kp'));
    assert.deepEqual(answer.parameters.map((p) => p.name), ['gains.kp']);
    assert.equal(answer.parameters[0].value, next);
    assert.equal((await api.get('/api/config')).gains.kp, next);

    // a change from REST reaches the subscribed client
    const r = await api.call('PUT', '/api/gains', { kp });
    assert.equal(r.status, 200, r.text);
    await until('the REST change as an update', () => seen.parameterValues.find((p) => !p.id && p.parameters.some((q) => q.name === 'gains.kp' && q.value === kp)));

    // unstable (alpha far outside the interval of the conditions): refused with the 422's code
    // and summary, the gain unchanged, and the answer says so
    const alpha = config.gains.alpha;
    assert.equal((await api.get('/api/stability?alpha=100')).ok, false);
    client.setParameters([{ name: 'gains.alpha', value: 100 }], 'unstable');
    const refused = await until('a status error', () => seen.status.find((s) => s.id === 'unstable'));
    assert.equal(refused.level, 2);
    assert.match(refused.message, /^unstable_gains: gains\.alpha: .*failing: /);
    const kept = await until('the answer', () => seen.parameterValues.find((p) => p.id === 'unstable'));
    assert.equal(kept.parameters[0].value, alpha);
    assert.equal((await api.get('/api/config')).gains.alpha, alpha);
    client.close();
  });

  it('takes a published target and the tip converges to it', async () => {
    const { client, seen } = await connect(server.port, token);
    await until('advertise', () => seen.channels.length >= 5);
    const sub = client.subscribe(channel(seen, '/softarm/state').id);
    const state = await api.get('/api/state');
    // a point of the reachable workspace, 5 to 8 mm from the tip (not at the joint limits' edge)
    const points = (await api.get('/api/workspace')).points_m;
    const target = points.find((p) => dist(p, state.tip_m) > 0.005 && dist(p, state.tip_m) < 0.008);
    assert.ok(target, 'a workspace point near the tip');
    const cmd = client.advertise({ topic: '/softarm/cmd/target', encoding: 'json', schemaName: 'foxglove.Point3' });
    client.sendMessage(cmd, new TextEncoder().encode(JSON.stringify({ x: target[0], y: target[1], z: target[2] })));
    const reached = await until('the tip within 1 mm of the published target', () => {
      const last = messagesOf(seen, sub).at(-1);
      return last && dist(last.json.target_m, target) < 1e-9 && dist(last.json.tip_m, target) < 0.001 ? last : false;
    }, { timeoutMs: 30000 });
    assert.ok(reached);
    assert.equal(seen.status.filter((s) => s.level === 2).length, 0, JSON.stringify(seen.status));
    client.close();
  });

  it('is refused (lease_held) while a /ws client holds the lease', async () => {
    const holder = new WebSocket(`ws://127.0.0.1:${server.port}/ws?token=${token}`);
    const replies = [];
    holder.on('message', (d) => replies.push(JSON.parse(d.toString())));
    await once(holder, 'open');
    holder.send(JSON.stringify({ type: 'acquire', id: 1 }));
    const lease = await until('the lease', () => replies.find((m) => m.type === 'lease'));
    assert.equal(lease.granted, true);

    const { client, seen } = await connect(server.port, token);
    await until('advertise', () => seen.channels.length >= 5);
    const before = (await api.get('/api/state')).target_m;
    const cmd = client.advertise({ topic: '/softarm/cmd/target', encoding: 'json', schemaName: 'foxglove.Point3' });
    client.sendMessage(cmd, new TextEncoder().encode(JSON.stringify({ target_m: before.map((v) => v + 0.001) })));
    const refused = await until('a lease_held status', () => seen.status.find((s) => s.message.startsWith('lease_held')));
    assert.equal(refused.level, 2);
    client.setParameters([{ name: 'gains.kp', value: 1 }], 'kp-under-lease');
    const refusedSet = await until('the set refused', () => seen.status.find((s) => s.id === 'kp-under-lease'));
    assert.match(refusedSet.message, /^lease_held: /);
    assert.deepEqual((await api.get('/api/state')).target_m, before, 'nothing moved');

    // with the holder's key (?lease=) the same client may control
    const keyed = await connect(server.port, token, `&lease=${lease.key}`);
    await until('advertise', () => keyed.seen.channels.length >= 5);
    const keyedCmd = keyed.client.advertise({ topic: '/softarm/cmd/target', encoding: 'json', schemaName: 'foxglove.Point3' });
    keyed.client.sendMessage(keyedCmd, new TextEncoder().encode(JSON.stringify({ target_m: before })));
    keyed.client.getParameters(['estimator'], 'sync');  // answered after the target's Api call
    await until('the keyed client answered', () => keyed.seen.parameterValues.find((p) => p.id === 'sync'));
    assert.equal(keyed.seen.status.filter((s) => s.level === 2).length, 0, JSON.stringify(keyed.seen.status));
    keyed.client.close();
    client.close();
    holder.close();
  });
});
