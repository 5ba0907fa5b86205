// The WebSocket /ws (SPEC §5): hello, then state at 50 Hz and events; client requests carry an
// id and are answered by ack / error / lease with the same id. Reconnects by itself with
// exponential backoff (0.5 s doubling to 5 s, with jitter); every new connection starts with a
// hello, which the page treats as a full resync.

const kRequestTimeoutMs = 5000;
const kBackoffFirstMs = 500;
const kBackoffMaxMs = 5000;

export class Link extends EventTarget {
  constructor(urlFor) {
    super();
    this.urlFor = urlFor;          // () => ws URL (token included)
    this.ws = null;
    this.status = 'idle';          // idle | connecting | open | waiting
    this.attempt = 0;
    this.retryAt = 0;
    this.retryTimer = 0;
    this.nextId = 1;
    this.pending = new Map();      // id -> {resolve, reject, timer}
  }

  start() {
    if (this.ws || this.status === 'connecting') return;
    this.connect();
  }

  retryNow() {
    clearTimeout(this.retryTimer);
    this.retryTimer = 0;
    if (this.status !== 'open' && this.status !== 'connecting') this.connect();
  }

  connect() {
    this.setStatus('connecting');
    let ws;
    try {
      ws = new WebSocket(this.urlFor());
    } catch (e) {
      this.scheduleRetry();
      return;
    }
    this.ws = ws;
    ws.onopen = () => {
      this.attempt = 0;
      this.setStatus('open');
    };
    ws.onmessage = (event) => this.onMessage(event.data);
    ws.onclose = (event) => {
      if (this.ws !== ws) return;
      this.ws = null;
      this.failPending('the connection closed');
      this.dispatchEvent(new CustomEvent('down', { detail: { code: event.code } }));
      this.scheduleRetry();
    };
    ws.onerror = () => {};  // onclose follows and tells
  }

  scheduleRetry() {
    const base = Math.min(kBackoffMaxMs, kBackoffFirstMs * 2 ** this.attempt);
    const delay = Math.round(base * (0.85 + 0.3 * Math.random()));
    this.attempt += 1;
    this.retryAt = performance.now() + delay;
    this.setStatus('waiting');
    clearTimeout(this.retryTimer);
    this.retryTimer = setTimeout(() => {
      this.retryTimer = 0;
      this.connect();
    }, delay);
  }

  setStatus(status) {
    this.status = status;
    this.dispatchEvent(new CustomEvent('status', { detail: { status } }));
  }

  onMessage(text) {
    let message;
    try {
      message = JSON.parse(text);
    } catch {
      return;
    }
    const id = message.id;
    if (id !== undefined && id !== null && this.pending.has(id) &&
        (message.type === 'ack' || message.type === 'error' || message.type === 'lease')) {
      const entry = this.pending.get(id);
      this.pending.delete(id);
      clearTimeout(entry.timer);
      if (message.type === 'error') entry.reject(Object.assign(new Error(message.error?.message || 'refused'), {
        code: message.error?.code || 'error', details: message.error || {},
      }));
      else entry.resolve(message);
      if (message.type !== 'lease') return;  // a lease reply also updates who holds it
    }
    this.dispatchEvent(new CustomEvent(message.type, { detail: message }));
  }

  // Sends a client message and resolves with its answer (rejects with .code on error, or
  // 'timeout' after timeoutMs).
  request(message, timeoutMs = kRequestTimeoutMs) {
    return new Promise((resolve, reject) => {
      if (!this.ws || this.ws.readyState !== WebSocket.OPEN) {
        reject(Object.assign(new Error('not connected'), { code: 'network' }));
        return;
      }
      const id = `r${this.nextId++}`;
      const timer = setTimeout(() => {
        this.pending.delete(id);
        reject(Object.assign(new Error('no answer from the server'), { code: 'timeout' }));
      }, timeoutMs);
      this.pending.set(id, { resolve, reject, timer });
      this.ws.send(JSON.stringify({ ...message, id }));
    });
  }

  // Fire and forget (keep-alive pings).
  post(message) {
    if (this.ws && this.ws.readyState === WebSocket.OPEN) this.ws.send(JSON.stringify(message));
  }

  failPending(why) {
    for (const [, entry] of this.pending) {
      clearTimeout(entry.timer);
      entry.reject(Object.assign(new Error(why), { code: 'network' }));
    }
    this.pending.clear();
  }

  isOpen() { return !!this.ws && this.ws.readyState === WebSocket.OPEN; }
}
