// The MCAP export (issue 12, part 3) read by independent implementations: @mcap/core's indexed and
// stream readers (zstd through fzstd), the messages checked against the CSV export of the same
// trial and against @foxglove/schemas' own JSON schemas with ajv. A real `softarm serve` runs the
// trial; `softarm export` on the same file afterwards must give the same bytes as the download.
import { after, before, describe, it } from 'node:test';
import assert from 'node:assert/strict';
import { spawnSync } from 'node:child_process';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';

import { McapIndexedReader, McapStreamReader } from '@mcap/core';
import { decompress } from 'fzstd';
import * as foxgloveSchemas from '@foxglove/schemas/jsonschema.js';
import Ajv from 'ajv';

import { apiClient, env, newToken, requireEnv, startServer, stopServer, until } from './support.mjs';

const decompressHandlers = { zstd: (data, size) => decompress(data, new Uint8Array(Number(size))) };

function bufferReadable(bytes) {
  return {
    size: async () => BigInt(bytes.length),
    read: async (offset, size) => bytes.subarray(Number(offset), Number(offset + size)),
  };
}

// A CSV cell as the state message has it: numbers, 'nan' or empty as null.
const cellValue = (cell) => (cell === '' || cell === 'nan' ? null : Number(cell));

let tmp;
let dbPath;
let server;
let api;
let token;
let trialId;
let mcapBytes;
let csvText;
let samples;

describe('MCAP export', { timeout: 240000 }, () => {
  before(async () => {
    requireEnv();
    tmp = fs.mkdtempSync(path.join(os.tmpdir(), 'softarm-mcap-'));
    dbPath = path.join(tmp, 'trials.db');
    token = newToken();
    server = await startServer({ token, db: dbPath, timeScale: 8 });
    api = apiClient(server.base, token);
    const started = await api.call('POST', '/api/trials', { name: 'mcap', estimator: 'integral', target_m: [0.011, 0.0336, 0.0056], duration_s: 4 });
    assert.equal(started.status, 201, started.text);
    trialId = started.json.id;
    await until('the trial completed', async () => (await api.get(`/api/trials/${trialId}`)).status === 'completed', { timeoutMs: 60000 });
    samples = (await api.get(`/api/trials/${trialId}`)).samples;
    const headers = { Authorization: `Bearer ${token}` };
    const mcap = await fetch(`${server.base}/api/trials/${trialId}/trial.mcap`, { headers });
    assert.equal(mcap.status, 200);
    assert.equal(mcap.headers.get('content-type'), 'application/octet-stream');
    assert.match(mcap.headers.get('content-disposition'), new RegExp(`filename="trial-${trialId}\\.mcap"`));
    mcapBytes = new Uint8Array(await mcap.arrayBuffer());
    const csv = await fetch(`${server.base}/api/trials/${trialId}/samples.csv`, { headers });
    assert.equal(csv.status, 200);
    csvText = await csv.text();
    const missing = await fetch(`${server.base}/api/trials/${trialId + 100}/trial.mcap`, { headers });
    assert.equal(missing.status, 404, 'an unknown trial is 404, as samples.csv');
  });

  after(async () => {
    await stopServer(server);
    if (tmp) fs.rmSync(tmp, { recursive: true, force: true });
  });

  it('opens indexed: summary, statistics and chunk indexes cover every message', async () => {
    assert.ok(samples > 1000, `${samples} samples`);
    const reader = await McapIndexedReader.Initialize({ readable: bufferReadable(mcapBytes), decompressHandlers });
    assert.match(reader.header.library, /^softarm /);
    assert.ok(reader.footer.summaryStart > 0n && reader.footer.summaryOffsetStart > 0n, 'summary and summary offsets');
    assert.ok(reader.statistics, 'a Statistics record');
    const stats = reader.statistics;
    const perChannel = [...stats.channelMessageCounts.values()].reduce((a, b) => a + b, 0n);
    assert.equal(stats.messageCount, perChannel, 'message count = sum over channels');
    assert.equal(BigInt(reader.chunkIndexes.length), BigInt(stats.chunkCount));
    assert.equal(reader.channelsById.size, 5);
    const topics = new Map([...reader.channelsById.values()].map((c) => [c.topic, c]));
    assert.deepEqual([...topics.keys()].sort(), ['/softarm/events', '/softarm/scene', '/softarm/state', '/softarm/target', '/softarm/tip']);
    assert.equal(stats.channelMessageCounts.get(topics.get('/softarm/state').id), BigInt(samples), 'one state per sample');
    assert.equal(reader.metadataIndexes.length, 1);

    let all = 0n;
    for await (const m of reader.readMessages({ validateCrcs: true })) {
      all += 1n;
      const chunk = reader.chunkIndexes.find((c) => c.messageStartTime <= m.logTime && m.logTime <= c.messageEndTime);
      if (!chunk) assert.fail(`message at ${m.logTime} is in no chunk index`);
    }
    assert.equal(all, stats.messageCount, 'the indexes reach every message');
    for (const [topic, channel] of topics) {
      let n = 0n;
      for await (const m of reader.readMessages({ topics: [topic] })) {
        assert.equal(m.channelId, channel.id);
        n += 1n;
      }
      assert.equal(n, stats.channelMessageCounts.get(channel.id) ?? 0n, topic);
    }
  });

  it('reads as a stream with every CRC checked', () => {
    const reader = new McapStreamReader({ decompressHandlers, validateCrcs: true });
    reader.append(mcapBytes);
    const kinds = new Map();
    let messages = 0;
    for (let r; (r = reader.nextRecord());) {
      kinds.set(r.type, (kinds.get(r.type) ?? 0) + 1);
      if (r.type === 'Message') messages += 1;
    }
    assert.ok(reader.done(), 'read to the end (both magics, footer)');
    for (const type of ['Header', 'Schema', 'Channel', 'Message', 'MessageIndex', 'DataEnd', 'Statistics', 'ChunkIndex', 'SummaryOffset', 'Footer', 'Metadata', 'MetadataIndex'])
      assert.ok(kinds.get(type) > 0, `${type} records: ${JSON.stringify([...kinds])}`);
    assert.ok(messages > samples, `${messages} messages`);
  });

  it('has a state message equal to the CSV row of each seq', async () => {
    const lines = csvText.trimEnd().split('\n');
    const header = lines[0].split(',');
    const rows = lines.slice(1).map((l) => l.split(','));
    assert.equal(rows.length, samples);
    const col = (name) => {
      const i = header.indexOf(name);
      assert.ok(i >= 0, `column ${name}`);
      return i;
    };
    const fmas = header.filter((h) => /^theta\d_rad$/.test(h)).length;
    assert.equal(fmas, 2);
    const reader = await McapIndexedReader.Initialize({ readable: bufferReadable(mcapBytes), decompressHandlers });
    const bySeq = new Map(rows.map((r) => [Number(r[0]), r]));
    const text = new TextDecoder();
    let n = 0;
    for await (const m of reader.readMessages({ topics: ['/softarm/state'] })) {
      const s = JSON.parse(text.decode(m.data));
      const row = bySeq.get(s.seq);
      if (!row) assert.fail(`seq ${s.seq} is not in the CSV`);
      const expected = {
        seq: Number(row[col('seq')]),
        t_s: cellValue(row[col('t_s')]),
        trial_id: trialId,
        mode: row[col('mode')],
        estimator: row[col('estimator')],
        tip_m: ['x', 'y', 'z'].map((a) => cellValue(row[col(`tip_${a}_m`)])),
        target_m: ['x', 'y', 'z'].map((a) => cellValue(row[col(`target_${a}_m`)])),
        segments: Array.from({ length: fmas }, (_, j) => ({
          theta_rad: cellValue(row[col(`theta${j + 1}_rad`)]),
          phi_rad: cellValue(row[col(`phi${j + 1}_rad`)]),
          theta_hat_rad: cellValue(row[col(`theta_hat${j + 1}_rad`)]),
          phi_hat_rad: cellValue(row[col(`phi_hat${j + 1}_rad`)]),
          u: cellValue(row[col(`u${j + 1}`)]),
          delta_hat: cellValue(row[col(`delta_hat${j + 1}`)]),
          pressure_kpa: [1, 2, 3].map((k) => cellValue(row[col(`p${j + 1}${k}_kpa`)])),
        })),
        true_tip_m: ['x', 'y', 'z'].map((a) => cellValue(row[col(`true_tip_${a}_m`)])),
      };
      if (JSON.stringify(s) !== JSON.stringify(expected)) assert.deepEqual(s, expected, `seq ${s.seq}`);
      assert.equal(m.logTime, BigInt(Math.round(s.t_s * 1e9)), 'log time = plant time');
      assert.equal(m.publishTime, m.logTime);
      n += 1;
    }
    assert.equal(n, rows.length, 'one state message per CSV row');
  });

  it('validates tip, target, scene and events against @foxglove/schemas, and each schema record against its messages', async () => {
    const ajv = new Ajv({ strict: false, allErrors: true });
    const foxglove = {
      'foxglove.PoseInFrame': ajv.compile(foxgloveSchemas.PoseInFrame),
      'foxglove.SceneUpdate': ajv.compile(foxgloveSchemas.SceneUpdate),
      'foxglove.Log': ajv.compile(foxgloveSchemas.Log),
    };
    const reader = await McapIndexedReader.Initialize({ readable: bufferReadable(mcapBytes), decompressHandlers });
    const expectedSchema = {
      '/softarm/state': 'softarm.State', '/softarm/tip': 'foxglove.PoseInFrame', '/softarm/target': 'foxglove.PoseInFrame',
      '/softarm/scene': 'foxglove.SceneUpdate', '/softarm/events': 'foxglove.Log',
    };
    const ours = new Map();
    for (const channel of reader.channelsById.values()) {
      const schema = reader.schemasById.get(channel.schemaId);
      assert.equal(schema.name, expectedSchema[channel.topic], channel.topic);
      assert.equal(schema.encoding, 'jsonschema');
      assert.equal(channel.messageEncoding, 'json');
      const parsed = JSON.parse(new TextDecoder().decode(schema.data));
      assert.equal(parsed.title, schema.name);
      ours.set(channel.id, { name: schema.name, validate: ajv.compile(parsed) });
    }
    const text = new TextDecoder();
    const seen = new Map();
    let workspace = 0;
    for await (const m of reader.readMessages({ topics: ['/softarm/tip', '/softarm/target', '/softarm/scene', '/softarm/events', '/softarm/state'] })) {
      const msg = JSON.parse(text.decode(m.data));
      const schema = ours.get(m.channelId);
      seen.set(schema.name, (seen.get(schema.name) ?? 0) + 1);
      if (!schema.validate(msg)) assert.fail(`${schema.name} against its own schema record: ${ajv.errorsText(schema.validate.errors)}`);
      const official = foxglove[schema.name];
      if (official && !official(msg)) assert.fail(`${schema.name} against @foxglove/schemas: ${ajv.errorsText(official.errors)}`);
      if (schema.name === 'foxglove.SceneUpdate' && msg.entities[0].id === 'workspace') workspace += 1;
    }
    assert.equal(workspace, 1, 'the workspace once');
    const poses = seen.get('foxglove.PoseInFrame') / 2;
    assert.ok(Math.abs(poses - samples / 20) <= 2, `${poses} tip and target poses for ${samples} samples at 1 kHz: 50 Hz`);
    assert.ok(seen.get('foxglove.Log') >= 1, 'the trial\'s events');
    const sceneUpdates = seen.get('foxglove.SceneUpdate') - 1;
    assert.ok(Math.abs(sceneUpdates - samples / 20) <= 2, `${sceneUpdates} arm scenes for ${samples} samples at 1 kHz: 50 Hz`);
  });

  it('is the same file as softarm export of the same database', async () => {
    await stopServer(server);
    const out = path.join(tmp, 'cli.mcap');
    const r = spawnSync(env.bin, ['export', '--db', dbPath, '--trial', String(trialId), '--mcap', out, '--quiet'], { encoding: 'utf8' });
    assert.equal(r.status, 0, r.stderr);
    const cli = fs.readFileSync(out);
    assert.equal(cli.length, mcapBytes.length);
    assert.ok(Buffer.from(mcapBytes).equals(cli), 'byte-identical to the REST download');
  });
});
