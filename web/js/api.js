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

export class Api {
  constructor(token) {
    this.token = token;
    this.leaseKey = '';            // sent as X-Softarm-Lease once the server hands one out
    this.onUnauthorized = null;    // called on every 401
  }

  headers(json) {
    const h = {};
    if (this.token) h.Authorization = `Bearer ${this.token}`;
    if (this.leaseKey) h['X-Softarm-Lease'] = this.leaseKey;
    if (json) h['Content-Type'] = 'application/json';
    return h;
  }

  async request(method, path, body) {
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
    const text = await response.text();
    let data = null;
    if (text) {
      try {
        data = JSON.parse(text);
      } catch {
        data = null;
      }
    }
    if (!response.ok) {
      if (response.status === 401 && this.onUnauthorized) this.onUnauthorized();
      const error = data && data.error ? data.error : {};
      throw new ApiError(response.status, error.code || `http_${response.status}`,
        error.message || `${method} ${path}: HTTP ${response.status}`, error);
    }
    return data;
  }

  get(path) { return this.request('GET', path); }
  post(path, body = undefined) { return this.request('POST', path, body); }
  put(path, body) { return this.request('PUT', path, body); }
  del(path) { return this.request('DELETE', path); }
}
