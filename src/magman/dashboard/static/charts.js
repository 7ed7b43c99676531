// Strip charts on canvas: a rolling time window, autoscaled y, units on both axes.
"use strict";

class StripChart {
  constructor(parent, title, unit, series, options = {}) {
    this.canvas = document.createElement("canvas");
    this.canvas.className = "chart";
    parent.appendChild(this.canvas);
    this.title = title;
    this.unit = unit;
    this.series = series;               // [{name, color, width?}]
    this.window = options.window || 10; // seconds shown
    this.fixed = options.range || null; // [min, max] or null = autoscale
    this.t = [];
    this.values = series.map(() => []);
  }
  clear() { this.t = []; this.values = this.series.map(() => []); }
  push(t, values) {
    if (this.t.length && t < this.t[this.t.length - 1]) this.clear();
    this.t.push(t);
    values.forEach((v, i) => this.values[i].push(v == null ? NaN : v));
    const cut = t - this.window;
    let drop = 0;
    while (drop < this.t.length && this.t[drop] < cut) drop++;
    if (drop > 0) { this.t.splice(0, drop); this.values.forEach(v => v.splice(0, drop)); }
  }
  draw() {
    const c = this.canvas, dpr = window.devicePixelRatio || 1;
    const w = c.clientWidth, h = c.clientHeight;
    if (!w || !h) return;
    if (c.width !== Math.round(w * dpr) || c.height !== Math.round(h * dpr)) { c.width = Math.round(w * dpr); c.height = Math.round(h * dpr); }
    const g = c.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, w, h);
    const left = 46, right = 6, top = 16, bottom = 18;
    const pw = w - left - right, ph = h - top - bottom;
    const tEnd = this.t.length ? this.t[this.t.length - 1] : this.window;
    const tStart = tEnd - this.window;
    let lo = Infinity, hi = -Infinity;
    if (this.fixed) { [lo, hi] = this.fixed; } else {
      this.values.forEach(v => v.forEach(x => { if (isFinite(x)) { if (x < lo) lo = x; if (x > hi) hi = x; } }));
      if (!isFinite(lo)) { lo = 0; hi = 1; }
      if (hi - lo < 1e-9) { lo -= 0.5; hi += 0.5; }
      const pad = 0.08 * (hi - lo); lo -= pad; hi += pad;
    }
    const X = t => left + (t - tStart) / this.window * pw;
    const Y = v => top + (hi - v) / (hi - lo) * ph;
    g.font = "11px system-ui, sans-serif";
    g.fillStyle = "#222";
    g.fillText(`${this.title} (${this.unit})`, left, 11);
    g.strokeStyle = "#ddd"; g.lineWidth = 1; g.fillStyle = "#555";
    const step = niceStep((hi - lo) / 4);
    for (let v = Math.ceil(lo / step) * step; v <= hi; v += step) {
      g.beginPath(); g.moveTo(left, Y(v)); g.lineTo(left + pw, Y(v)); g.stroke();
      g.fillText(formatTick(v, step), 2, Y(v) + 4);
    }
    for (let s = Math.ceil(tStart); s <= tEnd; s += 2) {
      g.beginPath(); g.moveTo(X(s), top); g.lineTo(X(s), top + ph); g.stroke();
      g.fillText(`${s}`, X(s) - 4, h - 5);
    }
    g.fillText("t (s)", left + pw - 24, h - 5);
    g.strokeStyle = "#999"; g.strokeRect(left, top, pw, ph);
    g.save(); g.beginPath(); g.rect(left, top, pw, ph); g.clip();
    this.series.forEach((s, i) => {
      const v = this.values[i];
      g.strokeStyle = s.color; g.lineWidth = s.width || 1.4; g.beginPath();
      let pen = false;
      for (let k = 0; k < v.length; k++) {
        if (!isFinite(v[k])) { pen = false; continue; }
        const x = X(this.t[k]), y = Y(v[k]);
        if (pen) g.lineTo(x, y); else { g.moveTo(x, y); pen = true; }
      }
      g.stroke();
    });
    g.restore();
    let lx = left + 150;
    this.series.forEach(s => { if (!s.name) return; g.fillStyle = s.color; g.fillRect(lx, 4, 8, 8); g.fillStyle = "#333"; g.fillText(s.name, lx + 11, 11); lx += 16 + g.measureText(s.name).width; });
  }
}

function niceStep(raw) {
  const p = Math.pow(10, Math.floor(Math.log10(raw || 1)));
  const m = raw / p;
  return (m < 1.5 ? 1 : m < 3.5 ? 2 : m < 7.5 ? 5 : 10) * p;
}
function formatTick(v, step) {
  const digits = Math.max(0, -Math.floor(Math.log10(step) + 1e-9));
  return v.toFixed(Math.min(digits, 4));
}
