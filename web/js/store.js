// The dashboard's one state store: what the page knows of the server and of its own connection
// (config, the latest state, who holds the lease, ...). The state is private: it is read as a
// frozen snapshot (get()), changed only by update(patch), and every change is told to the
// subscribers of the keys it touched. No module writes into a shared object, so whatever the page
// shows follows from an update that can be found by name. Plain module: no browser globals, so
// Node's test runner imports it as it is (tests/browser/store.test.mjs).

// Plain objects and arrays frozen all the way down (a state message, the config): a snapshot that
// is handed out cannot be changed behind the store's back.
function deepFreeze(value) {
  if (value === null || typeof value !== 'object' || Object.isFrozen(value)) return value;
  const proto = Object.getPrototypeOf(value);
  if (!Array.isArray(value) && proto !== Object.prototype && proto !== null) return value;
  for (const key of Object.keys(value)) deepFreeze(value[key]);
  return Object.freeze(value);
}

export class Store {
  #state;
  #subscribers = [];
  #queue = [];                     // changes waiting for the subscribers (updates made while notifying)
  #notifying = false;

  constructor(initial = {}) {
    this.#state = deepFreeze({ ...initial });
  }

  // The current snapshot (frozen); get('key') reads one field of it.
  get(key) {
    return key === undefined ? this.#state : this.#state[key];
  }

  // Sets the fields of patch; the subscribers of the fields whose value changed are told, in the
  // order the updates were made (an update made by a subscriber is told after the one it reacts to).
  // The values are frozen in place, not copied: a state message is handed over, not shared.
  update(patch) {
    const previous = this.#state;
    const changed = Object.keys(patch).filter((key) => !Object.is(previous[key], patch[key]));
    if (changed.length === 0) return false;
    for (const key of changed) deepFreeze(patch[key]);
    this.#state = Object.freeze({ ...previous, ...patch });
    this.#queue.push({ state: this.#state, previous, changed });
    if (!this.#notifying) this.#flush();
    return true;
  }

  // listener(state, previous, changedKeys) after every update that changed one of keys (every
  // update when keys is omitted). Returns the function that unsubscribes it.
  subscribe(keys, listener) {
    if (typeof keys === 'function') [keys, listener] = [null, keys];
    const entry = { keys: keys ? new Set(keys) : null, listener };
    this.#subscribers.push(entry);
    return () => { this.#subscribers = this.#subscribers.filter((s) => s !== entry); };
  }

  #flush() {
    this.#notifying = true;
    try {
      while (this.#queue.length) {
        const { state, previous, changed } = this.#queue.shift();
        for (const { keys, listener } of [...this.#subscribers]) {
          if (!keys || changed.some((key) => keys.has(key))) listener(state, previous, changed);
        }
      }
    } finally {
      this.#notifying = false;
      this.#queue.length = 0;
    }
  }
}
