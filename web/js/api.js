// The HTTP JSON API of softarm serve (README "Server"). Every request carries the token as
// Authorization: Bearer when the page knows it (from ?token= in its address, kept for the tab in
// sessionStorage); without it the softarm_token cookie that GET /?token= sets still works.

const kTokenKey = 'softarm_token';

// The token from ?token=, else the one this tab saw before.
export function pageToken() {
  const fromUrl = new URLSearchParams(location.search).get('token');
  if (fromUrl) {
    sessionStorage.setItem(kTokenKey, fromUrl);
    return fromUrl;
  }
  return sessionStorage.getItem(kTokenKey) || '';
}

export function rememberToken(token) {
  if (token) sessionStorage.setItem(kTokenKey, token);
  else sessionStorage.removeItem(kTokenKey);
}

// "http://host:port/?token=abc" or "abc" -> "abc".
export function tokenFromInput(text) {
  const value = String(text || '').trim();
  if (!value) return '';
  try {
    const url = new URL(value);
    return url.searchParams.get('token') || '';
  } catch {
    return value;
  }
}

// A refused request: status 0 is a network failure (server gone).
export class ApiError extends Error {
  constructor(status, code, message, details = {}) {
    super(message);
    this.status = status;
    this.code = code;
    this.details = details;
  }
}

// The JSON of a body, null if it is empty or not JSON.
function parseJson(text) {
  if (!text) return null;
  try {
    return JSON.parse(text);
  } catch {
    return null;
  }
}

export class Api {
  constructor(token) {
    this.token = token;
    this.leaseKey = '';            // sent as X-Softarm-Lease while this page holds the lease
    this.onUnauthorized = null;    // called on every 401
  }

  headers(json) {
    const h = {};
    if (this.token) h.Authorization = `Bearer ${this.token}`;
    if (this.leaseKey) h['X-Softarm-Lease'] = this.leaseKey;
    if (json) h['Content-Type'] = 'application/json';
    return h;
  }

  // The response of a request the server accepted; anything else throws an ApiError (and a 401
  // calls onUnauthorized).
  async fetchOk(method, path, body) {
    let response;
    try {
      response = await fetch(path, {
        method,
        headers: this.headers(body !== undefined),
        body: body !== undefined ? JSON.stringify(body) : undefined,
        cache: 'no-store',
        credentials: 'same-origin',
      });
    } catch (e) {
      throw new ApiError(0, 'network', 'the server does not answer');
    }
    if (!response.ok) {
      if (response.status === 401 && this.onUnauthorized) this.onUnauthorized();
      const error = parseJson(await response.text())?.error || {};
      throw new ApiError(response.status, error.code || `http_${response.status}`,
        error.message || `${method} ${path}: HTTP ${response.status}`, error);
    }
    return response;
  }

  async request(method, path, body) {
    const response = await this.fetchOk(method, path, body);
    return parseJson(await response.text());
  }

  // A binary answer (the PNG figures).
  async blob(path) {
    const response = await this.fetchOk('GET', path);
    return response.blob();
  }

  get(path) { return this.request('GET', path); }
  post(path, body = undefined) { return this.request('POST', path, body); }
  put(path, body) { return this.request('PUT', path, body); }
  del(path) { return this.request('DELETE', path); }
}
