// Number formatting with units (the API speaks SI: m, s, rad, N, kPa; the page shows lengths in mm),
// and the few DOM helpers every panel uses.

export function fixed(value, digits = 2) {
  if (value === null || value === undefined || !Number.isFinite(Number(value))) return '—';
  const text = Number(value).toFixed(digits);
  return text === `-${(0).toFixed(digits)}` ? (0).toFixed(digits) : text;
}

export const fmtMm = (m, digits = 2) => (Number.isFinite(m) ? fixed(m * 1000, digits) : '—');

export function fmtPointMm(p, digits = 2) {
  if (!Array.isArray(p)) return '—';
  return `(${p.map((v) => fmtMm(v, digits)).join(', ')}) mm`;
}

// Three significant digits for gains and report values, without exponent noise for ordinary sizes.
export function sig(value, digits = 4) {
  if (value === null || value === undefined || !Number.isFinite(Number(value))) return '—';
  const v = Number(value);
  if (v === 0) return '0';
  const a = Math.abs(v);
  if (a >= 1e-3 && a < 1e5) return String(Number(v.toPrecision(digits)));
  return v.toExponential(digits - 1);
}

export function clockTime(date = new Date()) {
  return date.toLocaleTimeString([], { hour12: false });
}

export function isoToLocal(text) {
  if (!text) return '—';
  const d = new Date(text);
  if (Number.isNaN(d.getTime())) return text;
  const pad = (n) => String(n).padStart(2, '0');
  return `${d.getFullYear()}-${pad(d.getMonth() + 1)}-${pad(d.getDate())} ${pad(d.getHours())}:${pad(d.getMinutes())}:${pad(d.getSeconds())}`;
}

export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (value === undefined || value === null || value === false) continue;
    if (key === 'class') node.className = value;
    else if (key === 'text') node.textContent = value;
    else if (key.startsWith('on')) node.addEventListener(key.slice(2), value);
    else node.setAttribute(key, value === true ? '' : value);
  }
  for (const child of children) {
    if (child === null || child === undefined) continue;
    node.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return node;
}

export const byId = (id) => document.getElementById(id);

// The message under a form: text, or a node (the unreachable-target message with its button).
export function formMsg(id, content, kind = '') {
  const box = byId(id);
  box.className = `msg ${kind}`;
  if (content instanceof Node) box.replaceChildren(content);
  else box.textContent = content;
}
